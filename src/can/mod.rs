//! The CAN side of finforce (`can-dbc/finforce.dbc`): the generated message structs, the
//! SI conversion layer with its CRC and counter checks, the bus trait and its SocketCAN
//! implementation, and the bus-load figure computed from the DBC.
pub mod busload;
pub mod codec;
pub mod crc;
pub mod frame;
pub mod messages;

pub use codec::{decode, encode, Msg, Rx, RxError};
pub use frame::Frame;
pub mod bus;
#[cfg(test)]
pub mod fake;
pub mod socket;

pub use bus::{BusError, CanBus, RxEvent, RxFrame};
pub use socket::SocketBus;
