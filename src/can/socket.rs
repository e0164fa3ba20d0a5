//! [`CanBus`] over a SocketCAN raw socket (`socketcan` crate): kernel filters for the
//! protocol's identifiers only, error frames delivered, kernel receive timestamps
//! (`SO_TIMESTAMPNS`), receive deadlines through `SO_RCVTIMEO` (microsecond resolution, unlike
//! `poll`'s milliseconds), and the interface's existence and state read from sysfs so that
//! "no such interface" and "interface down" are reported as such.

use std::fs;
use std::io;
use std::time::{Duration, Instant};

use embedded_can::{Id, StandardId};
use socketcan::{
    CanDataFrame, CanFilter, CanFrame, CanSocket, EmbeddedFrame, ShouldRetry, Socket, SocketOptions,
};

use super::bus::{BusError, CanBus, ErrorFrame, IfName, RxEvent, RxFrame};
use super::frame::Frame;

/// `ARPHRD_CAN`, the link type of CAN interfaces in `/sys/class/net/*/type`.
const ARPHRD_CAN: u32 = 280;
/// Filter mask matching a standard data frame exactly: the 11 bits, the EFF and RTR flags.
const SFF_EXACT: u32 = 0x7FF | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG;

/// A SocketCAN raw socket bound to one interface.
pub struct SocketBus {
    sock: CanSocket,
    iface: IfName,
    ids: Vec<u16>,
}

/// Is the interface there, a CAN interface, and up?
pub fn check_interface(iface: IfName) -> Result<(), BusError> {
    let dir = format!("/sys/class/net/{iface}");
    let read = |f: &str| fs::read_to_string(format!("{dir}/{f}")).ok();
    let Some(kind) = read("type") else {
        return Err(BusError::NoSuchInterface { iface });
    };
    if kind.trim().parse::<u32>().ok() != Some(ARPHRD_CAN) {
        return Err(BusError::NotCan { iface });
    }
    let flags = read("flags")
        .and_then(|f| u32::from_str_radix(f.trim().trim_start_matches("0x"), 16).ok())
        .unwrap_or(0);
    if flags & libc::IFF_UP as u32 == 0 {
        return Err(BusError::InterfaceDown { iface });
    }
    Ok(())
}

impl SocketBus {
    /// Open `iface`, receiving only data frames with the identifiers `ids` and error frames.
    pub fn open(iface: &str, ids: &[u16]) -> Result<Self, BusError> {
        let iface = IfName::new(iface).ok_or(BusError::BadName)?;
        let sock = Self::socket(iface, ids)?;
        Ok(Self {
            sock,
            iface,
            ids: ids.to_vec(),
        })
    }

    fn socket(iface: IfName, ids: &[u16]) -> Result<CanSocket, BusError> {
        check_interface(iface)?;
        let io = |op| move |source| BusError::Io { iface, op, source };
        let sock = CanSocket::open(iface.as_str()).map_err(io("open"))?;
        let filters: Vec<CanFilter> = ids
            .iter()
            .map(|&id| CanFilter::new(u32::from(id), SFF_EXACT))
            .collect();
        sock.set_filters(&filters).map_err(io("set filters"))?;
        sock.set_error_filter_accept_all()
            .map_err(io("set error filter"))?;
        sock.set_recv_timestamp(true)
            .map_err(io("enable receive timestamps"))?;
        sock.set_write_timeout(Duration::from_millis(5))
            .map_err(io("set write timeout"))?;
        Ok(sock)
    }

    /// The interface.
    pub fn iface(&self) -> IfName {
        self.iface
    }

    fn classify(&self, op: &'static str, e: io::Error) -> BusError {
        match e.raw_os_error() {
            Some(libc::ENETDOWN) => BusError::InterfaceDown { iface: self.iface },
            Some(libc::ENODEV) | Some(libc::ENXIO) => {
                BusError::NoSuchInterface { iface: self.iface }
            }
            Some(libc::ENOBUFS) => BusError::TxQueueFull { iface: self.iface },
            _ => BusError::Io {
                iface: self.iface,
                op,
                source: e,
            },
        }
    }

    fn convert(frame: CanFrame, rx_time: Option<std::time::SystemTime>) -> Option<RxEvent> {
        match frame {
            CanFrame::Data(d) => match d.id() {
                Id::Standard(id) => Frame::new(id.as_raw(), d.data())
                    .map(|frame| RxEvent::Frame(RxFrame { frame, rx_time })),
                Id::Extended(_) => None,
            },
            CanFrame::Remote(_) => None,
            CanFrame::Error(e) => {
                let mut data = [0u8; 8];
                let n = e.data().len().min(8);
                data[..n].copy_from_slice(&e.data()[..n]);
                Some(RxEvent::Error(ErrorFrame {
                    class: e.error_bits(),
                    data,
                }))
            }
        }
    }
}

impl CanBus for SocketBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let id = StandardId::new(frame.id()).expect("Frame ids are standard");
        let f = CanDataFrame::new(id, frame.data()).expect("Frame data is at most 8 bytes");
        self.sock
            .write_frame(&CanFrame::Data(f))
            .map_err(|e| self.classify("send", e))
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<RxEvent>, BusError> {
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            // SO_RCVTIMEO of zero would mean "forever": never ask for less than 1 us
            let left = (deadline - now).max(Duration::from_micros(1));
            self.sock
                .set_read_timeout(left)
                .map_err(|e| self.classify("set read timeout", e))?;
            match self.sock.read_frame_with_timestamp() {
                Ok((f, t)) => {
                    if let Some(ev) = Self::convert(f, Some(t)) {
                        return Ok(Some(ev));
                    }
                }
                // a signal (SIGTERM, SIGHUP): let the caller look at its flags now
                Err(e) if e.kind() == io::ErrorKind::Interrupted => return Ok(None),
                Err(e) if e.should_retry() => continue,
                Err(e) => return Err(self.classify("receive", e)),
            }
        }
    }

    /// A new socket on the interface (by name: a re-created interface has a new index); the
    /// old one is closed once the new one is open. Allocates: for a broken bus, not per cycle.
    fn reopen(&mut self) -> Result<(), BusError> {
        self.sock = Self::socket(self.iface, &self.ids)?;
        Ok(())
    }

    fn drain(&mut self) -> Result<usize, BusError> {
        self.sock
            .set_nonblocking(true)
            .map_err(|e| self.classify("set non-blocking", e))?;
        let mut n = 0;
        let res = loop {
            match self.sock.read_frame() {
                Ok(_) => n += 1,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break Ok(n),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => break Err(self.classify("drain", e)),
            }
        };
        self.sock
            .set_nonblocking(false)
            .map_err(|e| self.classify("set blocking", e))?;
        res
    }
}
