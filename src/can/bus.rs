//! The bus the control loop and the emulator talk through: send a frame, receive one before a
//! deadline, drain what is queued. [`super::socket::SocketBus`] is the SocketCAN implementation;
//! tests may provide others. Errors are `Copy` and carry no heap data, so the control thread can
//! handle them without allocating.

use std::fmt;
use std::io;
use std::time::{Instant, SystemTime};

use thiserror::Error;

use super::frame::Frame;

/// A network interface name (at most 15 bytes, as the kernel's `IFNAMSIZ`), stored inline.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct IfName {
    buf: [u8; 15],
    len: u8,
}

impl IfName {
    /// What a name must be, in words.
    pub const RULE: &'static str =
        "an interface name of 1-15 bytes, not '.' or '..', without '/', ':' or spaces";

    /// `None` where the kernel's `dev_valid_name` refuses the name: empty, longer than 15
    /// bytes, `.` or `..`, or containing `/`, `:` (an alias, not an interface), whitespace or
    /// NUL.
    pub fn new(name: &str) -> Option<Self> {
        let b = name.as_bytes();
        let bad = |c: &u8| matches!(*c, b'/' | b':' | 0) || c.is_ascii_whitespace();
        if b.is_empty() || b.len() > 15 || b.iter().any(bad) || name == "." || name == ".." {
            return None;
        }
        let mut buf = [0u8; 15];
        buf[..b.len()].copy_from_slice(b);
        Some(Self {
            buf,
            len: b.len() as u8,
        })
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        std::str::from_utf8(&self.buf[..usize::from(self.len)]).expect("built from a str")
    }
}

impl fmt::Display for IfName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Debug for IfName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// A received data frame and when the kernel received it (`SO_TIMESTAMPNS`), when it says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RxFrame {
    /// The frame.
    pub frame: Frame,
    /// Kernel receive time (CLOCK_REALTIME).
    pub rx_time: Option<SystemTime>,
}

/// An error frame from the controller (`linux/can/error.h`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorFrame {
    /// Error class bits (`CAN_ERR_*` of the identifier).
    pub class: u32,
    /// The error detail bytes.
    pub data: [u8; 8],
}

impl ErrorFrame {
    /// `CAN_ERR_BUSOFF`.
    pub const BUS_OFF: u32 = 0x0040;

    /// Human names of the set class bits.
    pub fn classes(&self) -> impl Iterator<Item = &'static str> + '_ {
        const NAMES: [(u32, &str); 10] = [
            (0x0001, "tx-timeout"),
            (0x0002, "lost-arbitration"),
            (0x0004, "controller"),
            (0x0008, "protocol-violation"),
            (0x0010, "transceiver"),
            (0x0020, "no-ack"),
            (0x0040, "bus-off"),
            (0x0080, "bus-error"),
            (0x0100, "restarted"),
            (0x0200, "error-counter"),
        ];
        NAMES
            .iter()
            .filter(move |(b, _)| self.class & b != 0)
            .map(|(_, n)| *n)
    }
}

impl fmt::Display for ErrorFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "CAN error frame 0x{:08X}", self.class)?;
        for (i, c) in self.classes().enumerate() {
            write!(f, "{}{c}", if i == 0 { ": " } else { ", " })?;
        }
        Ok(())
    }
}

/// What a receive returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RxEvent {
    /// A data frame with one of our identifiers.
    Frame(RxFrame),
    /// An error frame.
    Error(ErrorFrame),
}

impl RxEvent {
    /// A data frame without a kernel receive time (the in-process buses: no age check).
    pub fn untimed(frame: Frame) -> Self {
        RxEvent::Frame(RxFrame {
            frame,
            rx_time: None,
        })
    }
}

/// Why the bus failed.
#[derive(Debug, Error)]
pub enum BusError {
    /// No interface of that name.
    #[error("CAN interface {iface} does not exist (on a bench: `sudo tools/vcan-up {iface}`)")]
    NoSuchInterface {
        /// Interface.
        iface: IfName,
    },
    /// The interface exists but is not a CAN interface.
    #[error("interface {iface} is not a CAN interface")]
    NotCan {
        /// Interface.
        iface: IfName,
    },
    /// The interface is administratively down.
    #[error("CAN interface {iface} is down (`sudo ip link set {iface} up`)")]
    InterfaceDown {
        /// Interface.
        iface: IfName,
    },
    /// The interface name is not a valid name.
    #[error("invalid interface name: {}", IfName::RULE)]
    BadName,
    /// The transmit queue is full (the bus is saturated or nobody acknowledges).
    #[error("CAN interface {iface}: transmit queue full")]
    TxQueueFull {
        /// Interface.
        iface: IfName,
    },
    /// Any other OS error.
    #[error("CAN interface {iface}: {op}")]
    Io {
        /// Interface.
        iface: IfName,
        /// What was being done.
        op: &'static str,
        /// The OS error.
        source: io::Error,
    },
}

/// What kind of bus error, for counting (`Copy`, no heap data).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusErrorKind {
    /// `ENOBUFS`: the transmit queue is full (nobody acknowledges, or the bus is saturated).
    TxQueueFull,
    /// `ENETDOWN`: the interface is down.
    InterfaceDown,
    /// `ENODEV`/`ENXIO`: the interface is gone (deleted, unplugged), or the socket lost it.
    NoSuchInterface,
    /// Anything else.
    Other,
}

impl BusErrorKind {
    /// A socket with this error may need reopening (the interface went down or away, or the
    /// socket broke); a full transmit queue does not.
    pub fn breaks_the_socket(self) -> bool {
        self != Self::TxQueueFull
    }
}

impl BusError {
    /// Its kind.
    pub fn kind(&self) -> BusErrorKind {
        match self {
            Self::TxQueueFull { .. } => BusErrorKind::TxQueueFull,
            Self::InterfaceDown { .. } => BusErrorKind::InterfaceDown,
            Self::NoSuchInterface { .. } => BusErrorKind::NoSuchInterface,
            Self::NotCan { .. } | Self::BadName | Self::Io { .. } => BusErrorKind::Other,
        }
    }
}

/// A CAN bus: what the control loop and the emulator need of one.
pub trait CanBus {
    /// Queue one frame for sending.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;
    /// The next frame or error frame, or `None` once `deadline` has passed without one (or
    /// early, when a signal interrupted the wait, so the caller can look at its flags).
    fn recv(&mut self, deadline: Instant) -> Result<Option<RxEvent>, BusError>;
    /// Discard everything queued for receiving; returns how many frames were dropped.
    fn drain(&mut self) -> Result<usize, BusError>;
    /// Open the interface again (after it went down or away); a bus without a socket has
    /// nothing to reopen.
    fn reopen(&mut self) -> Result<(), BusError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interface_names() {
        assert_eq!(IfName::new("vcan0").unwrap().to_string(), "vcan0");
        assert!(IfName::new("").is_none());
        assert!(IfName::new("a-very-long-name0").is_none());
        assert!(IfName::new("../x").is_none());
        assert!(IfName::new("can 0").is_none());
        for bad in ["..", ".", "can0:1"] {
            assert!(IfName::new(bad).is_none(), "{bad}");
        }
    }

    #[test]
    fn error_frame_names_its_classes() {
        let e = ErrorFrame {
            class: 0x0040 | 0x0004,
            data: [0; 8],
        };
        assert_eq!(
            e.to_string(),
            "CAN error frame 0x00000044: controller, bus-off"
        );
    }
}
