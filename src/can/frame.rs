//! A classic CAN data frame with an 11-bit identifier, independent of any bus, and its
//! candump text form (`101#00A0FF`, the format `cansend` takes and `candump -L` prints).
//! `Copy`, fixed size, no allocation except in the text conversions.

use std::fmt;
use std::str::FromStr;

use thiserror::Error;

/// A classic data frame, standard identifier, 0-8 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

/// Why a text is not a frame of ours.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameParseError {
    /// No `#` between identifier and data.
    #[error("no '#' in {0:?}")]
    NoSeparator(String),
    /// The identifier is not 3 hex digits of at most 0x7FF.
    #[error("identifier {0:?} is not a standard (11-bit) identifier")]
    BadId(String),
    /// The data is not 0-8 hex byte pairs.
    #[error("data {0:?} is not 0-8 hex bytes")]
    BadData(String),
}

impl Frame {
    /// Largest standard identifier.
    pub const MAX_ID: u16 = 0x7FF;

    /// A frame, or `None` when `id > 0x7FF` or more than 8 bytes.
    pub fn new(id: u16, data: &[u8]) -> Option<Self> {
        if id > Self::MAX_ID || data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(Self {
            id,
            len: data.len() as u8,
            data: d,
        })
    }

    /// The 11-bit identifier.
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The payload.
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// The payload, writable (fault injection corrupts frames through this).
    pub fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data[..usize::from(self.len)]
    }

    /// Parse one line of `candump -L` output, `(1700000000.123456) vcan0 101#00A0FF`, or a bare
    /// `101#00A0FF`. Returns the receive time in seconds when the line has one.
    pub fn parse_candump_line(line: &str) -> Result<(Option<f64>, Self), FrameParseError> {
        let mut words = line.split_whitespace();
        let mut ts = None;
        let mut frame = None;
        for w in words.by_ref() {
            if let Some(t) = w.strip_prefix('(').and_then(|w| w.strip_suffix(')')) {
                ts = t.parse().ok();
            } else if w.contains('#') {
                frame = Some(w.parse()?);
            }
        }
        frame
            .map(|f| (ts, f))
            .ok_or_else(|| FrameParseError::NoSeparator(line.to_string()))
    }
}

impl fmt::Display for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

impl FromStr for Frame {
    type Err = FrameParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (id, data) = s
            .split_once('#')
            .ok_or_else(|| FrameParseError::NoSeparator(s.to_string()))?;
        let bad_id = || FrameParseError::BadId(id.to_string());
        if id.len() != 3 {
            return Err(bad_id());
        }
        let id = u16::from_str_radix(id, 16).map_err(|_| bad_id())?;
        let bad_data = || FrameParseError::BadData(data.to_string());
        if data.len() % 2 != 0 || data.len() > 16 || !data.is_ascii() {
            return Err(bad_data());
        }
        let mut bytes = [0u8; 8];
        for (i, b) in bytes.iter_mut().enumerate().take(data.len() / 2) {
            *b = u8::from_str_radix(&data[2 * i..2 * i + 2], 16).map_err(|_| bad_data())?;
        }
        Frame::new(id, &bytes[..data.len() / 2]).ok_or_else(bad_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candump_text_round_trips() {
        let f = Frame::new(0x0A1, &[0x00, 0x7F, 0xFF]).unwrap();
        assert_eq!(f.to_string(), "0A1#007FFF");
        assert_eq!("0A1#007FFF".parse::<Frame>().unwrap(), f);
        assert_eq!("0a1#007fff".parse::<Frame>().unwrap(), f);
        assert_eq!("080#".parse::<Frame>().unwrap().data(), &[] as &[u8]);
    }

    #[test]
    fn candump_log_lines() {
        let (t, f) = Frame::parse_candump_line("(1765500000.250000) vcan0 101#0102").unwrap();
        assert_eq!(t, Some(1765500000.25));
        assert_eq!(f, Frame::new(0x101, &[1, 2]).unwrap());
        assert_eq!(
            Frame::parse_candump_line("  vcan0  110#00").unwrap().0,
            None
        );
    }

    #[test]
    fn rejects_what_is_not_ours() {
        assert!(matches!(
            "12345678#00".parse::<Frame>(),
            Err(FrameParseError::BadId(_))
        ));
        assert!(matches!(
            "800#00".parse::<Frame>(),
            Err(FrameParseError::BadId(_))
        ));
        assert!(matches!(
            "101#0".parse::<Frame>(),
            Err(FrameParseError::BadData(_))
        ));
        assert!(matches!(
            "101#000102030405060708".parse::<Frame>(),
            Err(FrameParseError::BadData(_))
        ));
        assert!(matches!(
            "101".parse::<Frame>(),
            Err(FrameParseError::NoSeparator(_))
        ));
        assert!(Frame::new(0x800, &[]).is_none());
        assert!(Frame::new(0x100, &[0; 9]).is_none());
    }
}
