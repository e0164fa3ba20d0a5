//! The example configuration as the tests vary it (shared by the in-process and vcan tests).

/// `systemd/finforced.toml`, the annotated example.
pub const EXAMPLE: &str = include_str!("../../systemd/finforced.toml");

/// The example with the neighbours held still, as the offline scenarios (`finsim run`) hold
/// them: by the position PID, with the coupling feedforward on.
pub fn still() -> String {
    EXAMPLE
        .replace(
            "amp_deg = [4.0, 6.0, 0.0, 12.0]",
            "amp_deg = [0.0, 0.0, 0.0, 0.0]",
        )
        .replace("position_hz = 3.0", "position_hz = 0.0")
        .replace(
            "coupling_feedforward = false",
            "coupling_feedforward = true",
        )
}
