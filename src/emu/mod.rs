//! The plant emulator behind `finsim can`: the vehicle's CAN nodes around the simulated tail
//! ([`emulator`]), its fault injection ([`fault`]) and the loop that serves a bus ([`serve`]).
pub mod emulator;
pub mod injection;
pub mod local;
pub mod replay_bus;
pub mod serve;

pub use emulator::{EmuConfig, EmuStats, Emulator, Watchdog};
pub use injection::FaultSpec;
pub use local::LocalBus;
pub use replay_bus::ReplayBus;
