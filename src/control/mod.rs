//! Controllers and references (thesis ch. 3 and 4, Appendix B).
//!
//! Every controller is validated immutable parameters plus mutable state and a
//! `step(&self, &mut State, input, dt)` that returns the command with its diagnostics. No I/O,
//! no clock, no allocation in `step`. Forces in N, pressures in Pa, positions in m.

pub mod arc;
pub mod chain_observer;
pub mod coupling;
pub mod design;
pub mod excitation;
pub mod force;
pub mod inverse;
pub mod limits;
pub mod linear;
pub mod observer;
pub mod pid;
pub mod position;
pub mod power;
pub mod sliding;
pub mod spring;
pub mod swim;
pub mod velocity;
pub mod waveform;

use serde::{Deserialize, Serialize};

use crate::validate::{in_range, non_negative, positive, InvalidParam};
use arc::ArcModel;

/// What a controller believes about its link's plant (data-sheet values, or Appendix B's
/// estimates). Kept apart from the plant's truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Estimates {
    /// Piston area `A_E`, m^2.
    pub area_m2: f64,
    /// Valve flow constant `KtE`, m^3/s/sqrt(Pa).
    pub kt: f64,
    /// Supply pressure `PsE`, Pa.
    pub ps_pa: f64,
    /// Fluid volume `Vt`, m^3.
    pub volume_m3: f64,
    /// Effective bulk modulus `Be`, Pa.
    pub bulk_modulus_pa: f64,
}

impl Estimates {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("area_m2", self.area_m2, 0.1)?;
        positive("kt", self.kt, 1.0e-3)?;
        positive("ps_pa", self.ps_pa, 35.0e6)?;
        positive("volume_m3", self.volume_m3, 1.0)?;
        positive("bulk_modulus_pa", self.bulk_modulus_pa, 1.0e10)
    }

    /// `B' = Vt / (4 Be)` (eq. 4.6).
    pub fn beta_prime(&self) -> f64 {
        self.volume_m3 / (4.0 * self.bulk_modulus_pa)
    }
}

/// A link's `estimates = { ... }` in the configuration: the hydraulics every force controller
/// uses ([`Estimates`]) and, optionally, what an identification measured beyond them
/// (`finsim fit` writes all of it), which replaces the plant description's value in `arc`'s
/// model. Unknown keys are errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkEstimates {
    /// Piston area `A_E`, m^2.
    pub area_m2: f64,
    /// Valve flow constant `KtE`, m^3/s/sqrt(Pa).
    pub kt: f64,
    /// Supply pressure `PsE`, Pa.
    pub ps_pa: f64,
    /// Fluid volume `Vt`, m^3.
    pub volume_m3: f64,
    /// Effective bulk modulus `Be`, Pa.
    pub bulk_modulus_pa: f64,
    /// Spool overlap, fraction of full stroke.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dead_zone: Option<f64>,
    /// Spool bandwidth (second order), Hz.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spool_hz: Option<f64>,
    /// Spool damping ratio.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spool_damping: Option<f64>,
    /// Coulomb seal friction, N.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coulomb_n: Option<f64>,
}

impl LinkEstimates {
    /// The hydraulics only, everything else from the plant description.
    pub fn hydraulic(e: Estimates) -> Self {
        Self {
            area_m2: e.area_m2,
            kt: e.kt,
            ps_pa: e.ps_pa,
            volume_m3: e.volume_m3,
            bulk_modulus_pa: e.bulk_modulus_pa,
            dead_zone: None,
            spool_hz: None,
            spool_damping: None,
            coulomb_n: None,
        }
    }

    /// The hydraulic estimates.
    pub fn hydraulics(&self) -> Estimates {
        Estimates {
            area_m2: self.area_m2,
            kt: self.kt,
            ps_pa: self.ps_pa,
            volume_m3: self.volume_m3,
            bulk_modulus_pa: self.bulk_modulus_pa,
        }
    }

    /// `base` (read off the plant description) with what these estimates give in its place.
    pub fn model(&self, base: ArcModel) -> ArcModel {
        ArcModel {
            dead_zone: self.dead_zone.unwrap_or(base.dead_zone),
            spool_hz: self.spool_hz.unwrap_or(base.spool_hz),
            spool_damping: self.spool_damping.unwrap_or(base.spool_damping),
            coulomb_n: self.coulomb_n.unwrap_or(base.coulomb_n),
            ..base
        }
    }

    /// Check every field (the ranges `arc`'s model accepts).
    pub fn validate(&self) -> Result<(), InvalidParam> {
        self.hydraulics().validate()?;
        let opt =
            |name: &str, v: Option<f64>, check: &dyn Fn(&str, f64) -> Result<(), InvalidParam>| {
                v.map_or(Ok(()), |v| check(name, v))
            };
        opt("dead_zone", self.dead_zone, &|n, v| {
            in_range(n, v, 0.0, 0.3)
        })?;
        opt("spool_hz", self.spool_hz, &|n, v| positive(n, v, 2000.0))?;
        opt("spool_damping", self.spool_damping, &|n, v| {
            in_range(n, v, 0.1, 2.0)
        })?;
        opt("coulomb_n", self.coulomb_n, &|n, v| {
            non_negative(n, v, 1.0e4)
        })
    }
}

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
    /// `arc`'s diagnostics (zero for the others).
    pub arc: arc::ArcDiag,
}
