//! Controllers and references (thesis ch. 3 and 4, Appendix B).
//!
//! Every controller is validated immutable parameters plus mutable state and a
//! `step(&self, &mut State, input, dt)` that returns the command with its diagnostics. No I/O,
//! no clock, no allocation in `step`. Forces in N, pressures in Pa, positions in m.

pub mod arc;
pub mod chain_margin;
pub mod chain_observer;
pub mod contact;
pub mod coupling;
pub mod design;
pub mod excitation;
pub mod force;
pub mod inverse;
pub mod limits;
pub mod linalg;
pub mod linear;
pub mod model;
pub mod observer;
pub mod pid;
pub mod position;
pub mod power;
pub mod sliding;
pub mod spring;
pub mod swim;
pub mod swing;
pub mod velocity;
pub mod waveform;

use serde::Serialize;

/// One period's input to a force controller.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ForceInput {
    /// Reference force, N.
    pub f_ref: f64,
    /// Its time derivative, N/s.
    pub f_ref_dot: f64,
    /// Measured force (load cell), N.
    pub f_meas: f64,
    /// Estimated piston velocity, m/s.
    pub v: f64,
    /// What `arc` reads beyond these: the reference's preview, the position and supply
    /// readings and the command applied last sample.
    pub arc: arc::ArcInput,
}

/// A force controller's diagnostics for one period.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ForceDiag {
    /// Sliding surface `s = x3 - x3d`, Pa (force error / A for the linear controller).
    pub s: f64,
    /// Boundary-layer thickness `phi`, Pa (0 where there is none).
    pub phi: f64,
    /// Model-based part of the command `u_hat`.
    pub u_hat: f64,
    /// Switching gain `K`.
    pub k: f64,
    /// `arc`'s diagnostics, when `arc` ran.
    pub arc: Option<arc::ArcDiag>,
}
