//! finforce: force control of the VCUUV robotic tuna's electro-hydraulic tail.
//!
//! Built on J. T. Peskin, *Force Control of Electro-Hydraulic Actuators in an Underwater
//! Fish-Like Vehicle*, MIT M.Eng thesis, 1999. Layers, from the inside out:
//! - [`model`]: the plant's physics (pure, SI, allocation-free stepping);
//! - [`control`]: references and force/position controllers (pure, `step` per period);
//! - [`sim`]: the offline closed loop, its scenarios and metrics.
//!
//! The binaries (`finsim`, later `finforced`, `finlog`, `finctl`) are thin wiring over these.

// Physics and control index arrays by link number on purpose: `u[n]`, `links[n]`.
#![allow(clippy::needless_range_loop)]

pub mod can;
pub mod contract;
pub mod control;
pub mod daemon;
pub mod emu;
pub mod files;
pub mod ipc;
pub mod model;
pub mod sim;
pub mod units;
pub mod validate;
