//! finlog's side: the MCAP writer and reader of the state stream ([`mcap`]) and the Foxglove
//! live view ([`foxglove`]) behind its gate ([`foxglove_gate`]). Above the iceoryx2 services
//! ([`crate::ipc`]), which they read; never on the control thread.

pub mod foxglove;
pub mod foxglove_gate;
pub mod mcap;
