//! Plant physics: the VCUUV tail's electro-hydraulic actuators (Peskin 1999, ch. 2 and 4).
//!
//! Pure and allocation-free on the stepping path: validated immutable parameters
//! ([`PlantParams`]), mutable state ([`PlantState`]), and `step`. SI units throughout.

pub mod chain;
pub mod contact;
pub mod hpu;
pub mod orifice;
pub mod plant;
pub mod presets;
pub mod sensors;
pub mod valve;

pub use plant::{ActuatorParams, LoadParams, Measurement, PlantParams, PlantState, StepReport};

/// Number of tail links.
pub const N_LINKS: usize = 4;

#[cfg(test)]
mod tests;
