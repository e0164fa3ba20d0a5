//! A link's force controller: one of the linear compensator, `slide2`, `slide3` or `arc`
//! (`super::arc`), behind one `step`. Pure, no allocation.

use serde::{Deserialize, Serialize};

use super::arc::{ArcParams, ArcState, ArcTuning};
use super::linear::{Biquad, BiquadState, LinearParams};
use super::model::Estimates;
use super::model::LinkModel;
use super::sliding::{SlidingParams, SlidingState};
use super::{ForceDiag, ForceInput};
use crate::validate::InvalidParam;

/// The selectable force controllers (`--controller`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// Eq. 3.1 as transcribed.
    Linear,
    /// Chapter 3's structure, re-shaped on the `vcuuv` preset.
    LinearVcuuv,
    /// Appendix B `slide2`.
    Slide2,
    /// Appendix B `slide3`.
    Slide3,
    /// Adaptive robust control (docs/design/control.md).
    Arc,
}

impl ControllerKind {
    /// Every kind, in `--controller` spelling.
    pub const ALL: [(&'static str, ControllerKind); 5] = [
        ("linear", ControllerKind::Linear),
        ("linear-vcuuv", ControllerKind::LinearVcuuv),
        ("slide2", ControllerKind::Slide2),
        ("slide3", ControllerKind::Slide3),
        ("arc", ControllerKind::Arc),
    ];

    /// Parse the `--controller` spelling.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.iter().find(|(n, _)| *n == s).map(|(_, k)| *k)
    }

    /// The `--controller` spelling.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(_, k)| *k == self)
            .map(|(n, _)| *n)
            .unwrap_or("?")
    }
}

/// A force controller, validated and discretised for its period.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(clippy::large_enum_variant)] // fixed-size and Copy on purpose: no heap on a reload
pub enum ForceController {
    /// Linear compensator on the force error.
    Linear {
        /// Continuous design.
        params: LinearParams,
        /// Its discretisation.
        biquad: Biquad,
        /// Piston area estimate for the diagnostics, m^2.
        area_m2: f64,
    },
    /// Sliding controller.
    Sliding(SlidingParams),
    /// Adaptive robust controller.
    Arc(ArcParams),
}

/// Force controller state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ForceState {
    /// Linear compensator state.
    pub linear: BiquadState,
    /// Sliding controller state.
    pub sliding: SlidingState,
    /// `arc` state.
    pub arc: ArcState,
}

impl ForceController {
    /// A linear controller at period `dt`.
    pub fn linear(params: LinearParams, area_m2: f64, dt: f64) -> Result<Self, InvalidParam> {
        params.validate()?;
        Ok(Self::Linear {
            params,
            biquad: params.discretise(dt),
            area_m2,
        })
    }

    /// A sliding controller at period `dt`.
    pub fn sliding(params: SlidingParams, dt: f64) -> Result<Self, InvalidParam> {
        params.validate(dt)?;
        Ok(Self::Sliding(params))
    }

    /// The controller `kind` designed on `est` (and, for `arc`, `model`) at period `dt`, with
    /// its initial state for a spring of `ks` N/m on a piston moving at `v0` (slide3's
    /// boundary layer starts there).
    pub fn build(
        kind: ControllerKind,
        est: &Estimates,
        model: &LinkModel,
        dt: f64,
        ks: f64,
        v0: f64,
    ) -> Result<(Self, ForceState), InvalidParam> {
        Self::build_tuned(kind, est, model, ArcTuning::DESIGN, dt, ks, v0)
    }

    /// [`ForceController::build`] with `arc`'s tuning given (the ablation's).
    pub fn build_tuned(
        kind: ControllerKind,
        est: &Estimates,
        model: &LinkModel,
        tune: ArcTuning,
        dt: f64,
        ks: f64,
        v0: f64,
    ) -> Result<(Self, ForceState), InvalidParam> {
        let mut st = ForceState::default();
        let c = match kind {
            ControllerKind::Linear => Self::linear(LinearParams::THESIS, est.area_m2, dt)?,
            ControllerKind::LinearVcuuv => Self::linear(LinearParams::VCUUV, est.area_m2, dt)?,
            ControllerKind::Slide2 => Self::sliding(SlidingParams::appendix_b(*est, false), dt)?,
            ControllerKind::Slide3 => {
                let p = SlidingParams::appendix_b(*est, true);
                let b = p.boundary.expect("slide3 has a boundary layer");
                st.sliding = SlidingState {
                    phi: b.initial_phi(ks, est.area_m2, v0),
                };
                Self::sliding(p, dt)?
            }
            ControllerKind::Arc => {
                let p = ArcParams::new(est, model, tune, dt)?;
                st.arc = p.init();
                Self::Arc(p)
            }
        };
        Ok((c, st))
    }

    /// One period: command before output limits, and diagnostics.
    #[inline]
    pub fn step(&self, st: &mut ForceState, inp: &ForceInput, dt: f64) -> (f64, ForceDiag) {
        match self {
            Self::Linear {
                biquad, area_m2, ..
            } => {
                let e = inp.f_ref - inp.f_meas;
                let u = biquad.step(&mut st.linear, e);
                let diag = ForceDiag {
                    s: -e / area_m2,
                    ..ForceDiag::default()
                };
                (u, diag)
            }
            Self::Sliding(p) => p.step(&mut st.sliding, inp, dt),
            Self::Arc(p) => {
                let (u, arc) = p.step(&mut st.arc, &inp.arc);
                let diag = ForceDiag {
                    u_hat: arc.u_ff,
                    arc: Some(arc),
                    ..ForceDiag::default()
                };
                (u, diag)
            }
        }
    }
}
