//! What a controller believes about its link, kept apart from the plant's truth
//! ([`crate::model`]): the hydraulic [`Estimates`] every force controller uses, the
//! configuration's [`LinkEstimates`] (the same and what an identification measured beyond
//! them), and [`LinkModel`], the load, friction, valve and sensors `arc` and the observers
//! model. Validated values, no behaviour.

use serde::{Deserialize, Serialize};

use crate::validate::{in_range, non_negative, positive, InvalidParam};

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
/// ([`Identified`]; `finsim fit` writes all of it), which replaces the plant description's
/// value in `arc`'s model. One flat table; unknown keys are errors ([`crate::flat`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LinkEstimates {
    /// The hydraulic estimates.
    #[serde(flatten)]
    pub hydraulics: Estimates,
    /// What an identification measured beyond them.
    #[serde(flatten)]
    pub identified: Identified,
}

impl<'de> Deserialize<'de> for LinkEstimates {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        crate::flat::split(d).map(|(identified, hydraulics)| Self {
            hydraulics,
            identified,
        })
    }
}

/// What an identification measured beyond the hydraulic [`Estimates`]; each replaces the
/// plant description's value in `arc`'s model, and a key left out keeps it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identified {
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
            hydraulics: e,
            identified: Identified::default(),
        }
    }

    /// `base` (read off the plant description) with what these estimates give in its place.
    pub fn model(&self, base: LinkModel) -> LinkModel {
        let i = &self.identified;
        LinkModel {
            dead_zone: i.dead_zone.unwrap_or(base.dead_zone),
            spool_hz: i.spool_hz.unwrap_or(base.spool_hz),
            spool_damping: i.spool_damping.unwrap_or(base.spool_damping),
            coulomb_n: i.coulomb_n.unwrap_or(base.coulomb_n),
            ..base
        }
    }

    /// Check every field (the ranges `arc`'s model accepts).
    pub fn validate(&self) -> Result<(), InvalidParam> {
        self.hydraulics.validate()?;
        self.identified.validate()
    }
}

impl Identified {
    /// Check every field given (the ranges `arc`'s model accepts).
    pub fn validate(&self) -> Result<(), InvalidParam> {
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

/// What every force controller believes about its link beyond [`Estimates`]: the load, friction, valve and sensors
/// (data-sheet or identified values; [`crate::control::design::link_model`] reads them off a
/// plant description).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkModel {
    /// Effective load mass seen by the piston, kg.
    pub meff_kg: f64,
    /// Viscous drag on the load, N s/m.
    pub viscous_n_s_per_m: f64,
    /// Coulomb seal friction, N (starting value of its adaptation).
    pub coulomb_n: f64,
    /// The Coulomb friction law's velocity scale `vs` in `coulomb_n tanh(v / vs)`, m/s (the
    /// plant description's [`crate::model::plant::COULOMB_V_SCALE_M_S`], the fit's law).
    pub coulomb_v_scale_m_s: f64,
    /// Viscous seal friction between the pressure and the load cell, N s/m (the force rate
    /// the load cell sees is the pressure's less this times the rod's acceleration).
    pub seal_viscous_n_s_per_m: f64,
    /// Spool overlap, fraction of full stroke.
    pub dead_zone: f64,
    /// Spool bandwidth, Hz (second order).
    pub spool_hz: f64,
    /// Spool damping ratio.
    pub spool_damping: f64,
    /// Load-cell noise, N rms.
    pub force_noise_n: f64,
    /// Position-sensor noise, m rms.
    pub position_noise_m: f64,
    /// Position-sensor resolution, m.
    pub position_lsb_m: f64,
}

impl LinkModel {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("meff_kg", self.meff_kg, 1.0e5)?;
        non_negative("viscous_n_s_per_m", self.viscous_n_s_per_m, 1.0e6)?;
        non_negative("coulomb_n", self.coulomb_n, 1.0e4)?;
        positive("coulomb_v_scale_m_s", self.coulomb_v_scale_m_s, 1.0)?;
        non_negative("seal_viscous_n_s_per_m", self.seal_viscous_n_s_per_m, 1.0e5)?;
        in_range("dead_zone", self.dead_zone, 0.0, 0.3)?;
        positive("spool_hz", self.spool_hz, 2000.0)?;
        in_range("spool_damping", self.spool_damping, 0.1, 2.0)?;
        non_negative("force_noise_n", self.force_noise_n, 1.0e3)?;
        non_negative("position_noise_m", self.position_noise_m, 1.0e-2)?;
        non_negative("position_lsb_m", self.position_lsb_m, 1.0e-2)
    }
}
