//! CAN bus load from the DBC: every message's length and rate (`FinRateHz`), read from
//! `can-dbc/finforce.dbc` at build time, and the worst-case length of a classic frame with an
//! 11-bit identifier under bit stuffing (as the DBC's comment derives it).

/// One DBC message, as the build script reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageInfo {
    /// DBC name.
    pub name: &'static str,
    /// Identifier.
    pub id: u16,
    /// Data length, bytes.
    pub dlc: u8,
    /// Send rate, Hz (`FinRateHz`).
    pub rate_hz: u32,
}

include!(concat!(env!("OUT_DIR"), "/bus_table.rs"));

/// Nominal bit rate, bit/s (`Baudrate` in the DBC).
pub const BITRATE: f64 = 1.0e6;

/// Worst-case bits on the wire of a classic data frame with an 11-bit identifier and `n` data
/// bytes: `47 + 8n` (SOF, arbitration, control, data, CRC, delimiters, ACK, EOF and the 3-bit
/// intermission) plus at most `floor((34 + 8n - 1) / 4)` stuff bits over the `34 + 8n` stuffed
/// bits.
pub fn frame_bits_worst(n: u8) -> u32 {
    let n = u32::from(n);
    47 + 8 * n + (34 + 8 * n - 1) / 4
}

/// Bits per second the whole protocol puts on the bus, worst case.
pub fn bits_per_second() -> u64 {
    MESSAGES
        .iter()
        .map(|m| u64::from(frame_bits_worst(m.dlc)) * u64::from(m.rate_hz))
        .sum()
}

/// Bus load as a fraction of [`BITRATE`].
pub fn load_fraction() -> f64 {
    bits_per_second() as f64 / BITRATE
}

/// Bits of the frames of one control cycle (messages at the control rate).
pub fn bits_per_cycle(rate_hz: u32) -> u32 {
    MESSAGES
        .iter()
        .filter(|m| m.rate_hz == rate_hz)
        .map(|m| frame_bits_worst(m.dlc))
        .sum()
}

/// The control rate the DBC's per-cycle messages are declared at, Hz.
pub const DBC_CYCLE_HZ: u32 = 400;

/// Worst-case bus load, as a fraction of [`BITRATE`], when the per-cycle messages run at
/// `rate_hz` instead of the DBC's 400 Hz (the others at their own rates).
pub fn load_at(rate_hz: f64) -> f64 {
    let per_cycle = f64::from(bits_per_cycle(DBC_CYCLE_HZ));
    let others: u64 = MESSAGES
        .iter()
        .filter(|m| m.rate_hz != DBC_CYCLE_HZ)
        .map(|m| u64::from(frame_bits_worst(m.dlc)) * u64::from(m.rate_hz))
        .sum();
    (per_cycle * rate_hz + others as f64) / BITRATE
}

/// Worst-case time on the wire, us, from the start of the SYNC to the end of the last node
/// frame of a cycle: the cycle's frames less the daemon's own valve commands, which follow.
pub fn receive_window_us(valve_cmd_ids: &[u16]) -> f64 {
    let bits: u32 = MESSAGES
        .iter()
        .filter(|m| m.rate_hz == DBC_CYCLE_HZ && !valve_cmd_ids.contains(&m.id))
        .map(|m| frame_bits_worst(m.dlc))
        .sum();
    f64::from(bits) / BITRATE * 1e6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_lengths_as_the_dbc_comment_states() {
        // "n=3 85, n=4 95, n=5 105, n=6 115 bits"; a full 8-byte frame is the textbook 135
        assert_eq!(
            [3, 4, 5, 6, 8].map(frame_bits_worst),
            [85, 95, 105, 115, 135]
        );
    }

    #[test]
    fn bus_load_as_the_dbc_comment_states() {
        // "total 975 bits = 390000 bit/s; ... Total 391150 bit/s = 39.1 % of 1 Mbit/s"
        assert_eq!(bits_per_cycle(400), 975);
        assert_eq!(bits_per_second(), 391_150);
        assert!(load_fraction() <= 0.5);
        assert!((load_at(400.0) - load_fraction()).abs() < 1e-12);
        // SYNC (3 bytes) + 4 sensors + HPU + valve status before the deadline
        let w = receive_window_us(&crate::can::codec::id::VALVE_CMD);
        assert!(w > 500.0 && w < 975.0, "{w}");
    }
}
