//! Piston velocity from differentiated position: the thesis's method (4.5, "it was estimated
//! by taking the derivative of position"), the baseline estimator.
//!
//! Backward difference of successive DVRT samples, optionally through a first-order low-pass
//! (discretised exactly for the period). The first sample, having no predecessor, gives 0.
//! Pure, no allocation.

use serde::{Deserialize, Serialize};

use crate::validate::{positive, InvalidParam};

/// Estimator parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityParams {
    /// Low-pass cutoff on the differentiated position, Hz; `None`: the raw difference.
    pub cutoff_hz: Option<f64>,
}

/// Estimator state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VelocityState {
    prev: Option<f64>,
    v: f64,
}

impl VelocityParams {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        match self.cutoff_hz {
            Some(f) => positive("cutoff_hz", f, 1.0e4),
            None => Ok(()),
        }
    }

    /// New estimate from position `x` (m) sampled `dt` after the previous one; m/s.
    pub fn step(&self, st: &mut VelocityState, x: f64, dt: f64) -> f64 {
        let raw = st.prev.map_or(0.0, |p| (x - p) / dt);
        st.prev = Some(x);
        st.v = match self.cutoff_hz {
            None => raw,
            Some(fc) => {
                let a = (-std::f64::consts::TAU * fc * dt).exp();
                a * st.v + (1.0 - a) * raw
            }
        };
        st.v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differentiates_a_ramp_exactly() {
        let p = VelocityParams { cutoff_hz: None };
        let mut st = VelocityState::default();
        assert_eq!(p.step(&mut st, 0.0, 0.01), 0.0);
        for k in 1..10 {
            let v = p.step(&mut st, 0.2 * k as f64 * 0.01, 0.01);
            assert!((v - 0.2).abs() < 1e-12);
        }
    }

    #[test]
    fn filtered_converges_on_a_ramp() {
        let p = VelocityParams {
            cutoff_hz: Some(30.0),
        };
        p.validate().unwrap();
        let mut st = VelocityState::default();
        let mut v = 0.0;
        for k in 0..400 {
            v = p.step(&mut st, 0.1 * k as f64 / 400.0, 1.0 / 400.0);
        }
        assert!((v - 0.1).abs() < 1e-9);
    }
}
