//! The chapter-3 linear force compensator: a derivative, two lags and a gain,
//! `C(s) = (b2 s^2 + b1 s + b0) / (a2 s^2 + a1 s + a0)` on the force error in N, discretised
//! by Tustin's method at the control rate and run as a transposed direct-form-II biquad.
//!
//! Two designs: `thesis`, eq. 3.1 as transcribed, `0.03162 s / (s^2 + 3.557 s + 3.162)`; and
//! `vcuuv`, the same structure re-shaped on the `vcuuv` preset (see [`LinearParams::vcuuv`]).
//! Pure, no allocation.

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

use crate::validate::{positive, InvalidParam};

/// A continuous second-order section, coefficients in ascending powers of `s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearParams {
    /// `[b0, b1, b2]`.
    pub num: [f64; 3],
    /// `[a0, a1, a2]`.
    pub den: [f64; 3],
}

/// A discretised biquad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

/// Biquad state (transposed direct form II).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BiquadState {
    z: [f64; 2],
}

impl LinearParams {
    /// Eq. 3.1 as the transcription reads it.
    pub const THESIS: LinearParams = LinearParams {
        num: [0.0, 0.03162, 0.0],
        den: [3.162, 3.557, 1.0],
    };

    /// The same structure, `K s / ((s + p1)(s + p2))`, re-shaped on the `vcuuv` preset with
    /// `finsim loop` ([`super::design`]): eq. 3.1 has a negative gain margin there with the valve
    /// centred (its lags at 1.78 rad/s put -180 deg just past the 4 Hz hydraulic peak), so one
    /// lag moves to 30 rad/s to keep the phase above -180 deg through the peak, and the gain is
    /// set for >= 6 dB gain margin at the valve null: `0.05 s / ((s + 1)(s + 30))`.
    pub const VCUUV: LinearParams = LinearParams {
        num: [0.0, 0.05, 0.0],
        den: [30.0, 31.0, 1.0],
    };

    /// Check that the section is proper, stable and finite.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        let [a0, a1, a2] = self.den;
        if !self.num.iter().chain(&self.den).all(|c| c.is_finite()) {
            return Err(InvalidParam::new("num/den", "non-finite", "finite"));
        }
        positive("den[2]", a2, f64::MAX)?;
        // Hurwitz for a second-order polynomial: all coefficients of one sign
        positive("den[1]", a1, f64::MAX)?;
        positive("den[0]", a0, f64::MAX)
    }

    /// `C(j w)`.
    pub fn response(&self, w: f64) -> Complex<f64> {
        let s = Complex::new(0.0, w);
        let p = |c: &[f64; 3]| Complex::from(c[0]) + s * c[1] + s * s * c[2];
        p(&self.num) / p(&self.den)
    }

    /// Tustin discretisation at period `dt`.
    pub fn discretise(&self, dt: f64) -> Biquad {
        let k = 2.0 / dt;
        let t = |c: &[f64; 3]| {
            let (c0, c1, c2) = (c[0], c[1] * k, c[2] * k * k);
            [c2 + c1 + c0, 2.0 * (c0 - c2), c2 - c1 + c0]
        };
        let (n, d) = (t(&self.num), t(&self.den));
        Biquad {
            b: [n[0] / d[0], n[1] / d[0], n[2] / d[0]],
            a: [d[1] / d[0], d[2] / d[0]],
        }
    }
}

impl Biquad {
    /// One sample.
    #[inline]
    pub fn step(&self, st: &mut BiquadState, x: f64) -> f64 {
        let y = self.b[0] * x + st.z[0];
        st.z[0] = self.b[1] * x - self.a[0] * y + st.z[1];
        st.z[1] = self.b[2] * x - self.a[1] * y;
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_compensator_has_a_double_pole_at_1_78() {
        // eq 3.1: s^2 + 3.557 s + 3.162 = (s + 1.778)^2
        let [a0, a1, _] = LinearParams::THESIS.den;
        assert!((a1 / 2.0 - 1.778).abs() < 1e-3 && (a0.sqrt() - 1.778).abs() < 1e-3);
        LinearParams::THESIS.validate().unwrap();
        LinearParams::VCUUV.validate().unwrap();
    }

    #[test]
    fn discrete_response_matches_continuous_well_below_nyquist() {
        let dt = 1.0 / 400.0;
        for p in [LinearParams::THESIS, LinearParams::VCUUV] {
            let bq = p.discretise(dt);
            for w in [1.0, 5.0, 20.0] {
                let mut st = BiquadState::default();
                // drive with a sinusoid, measure the steady amplitude by correlation
                let n = (200.0 * std::f64::consts::TAU / w / dt) as usize;
                let (mut re, mut im) = (0.0, 0.0);
                for k in 0..n {
                    let t = k as f64 * dt;
                    let y = bq.step(&mut st, (w * t).sin());
                    if k >= n / 2 {
                        re += y * (w * t).sin();
                        im += y * (w * t).cos();
                    }
                }
                let got = 2.0 * (re * re + im * im).sqrt() / (n - n / 2) as f64;
                let want = p.response(w).norm();
                assert!((got / want - 1.0).abs() < 0.02, "w={w}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn rejects_unstable_sections() {
        let p = LinearParams {
            num: [0.0, 1.0, 0.0],
            den: [1.0, -1.0, 1.0],
        };
        assert_eq!(p.validate().unwrap_err().field, "den[1]");
    }
}
