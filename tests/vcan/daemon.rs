//! finforced on vcan0 against `finsim can`.
