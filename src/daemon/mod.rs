//! finforced, the real-time control daemon: configuration, the pure safety logic (input
//! checks, fault state machine, output gate), the per-link controllers and the loop body.
//! The binary `src/bin/finforced.rs` only wires these to the OS.
pub mod advisory;
pub mod bus_health;
pub mod command;
pub mod config;
pub mod cycle;
pub mod fault;
pub mod gate;
pub mod ident;
pub mod inputs;
pub mod link;
pub mod margins;
pub mod params;
pub mod reference;
pub mod reflex;
pub mod rt;
pub mod tail;
pub mod timing;
