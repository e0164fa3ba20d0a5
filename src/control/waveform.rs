//! Force mode's reference: a constant offset plus a sine or a square wave (steps), `F(t) =
//! offset + amp w(2 pi f t)`, handed to the force controller as its value, rate and one-sample
//! preview ([`RefPreview`], `k = 0`). A square wave's edges are steps: the preview sees each
//! one a sample ahead, its rate is 0 between them. Pure, no allocation.

use serde::{Deserialize, Serialize};

use super::arc::RefPreview;
use crate::validate::{in_range, InvalidParam};

/// The wave's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaveShape {
    /// `sin(phase)`.
    #[default]
    Sine,
    /// +1 over the first half period, -1 over the second: steps of `2 amp`.
    Square,
}

impl WaveShape {
    /// Both, in code order (the published `force_wave` code is the index).
    pub const ALL: [Self; 2] = [Self::Sine, Self::Square];

    /// Its configuration name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sine => "sine",
            Self::Square => "square",
        }
    }

    /// Its published code.
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// A force reference (check it with [`ForceWave::validate`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceWave {
    /// Constant part, N.
    pub offset_n: f64,
    /// Amplitude, N (0: constant).
    pub amp_n: f64,
    /// Frequency, Hz.
    pub freq_hz: f64,
    /// Shape.
    #[serde(default)]
    pub shape: WaveShape,
}

/// Highest force-wave frequency, Hz.
pub const MAX_FREQ_HZ: f64 = 20.0;

impl ForceWave {
    /// A constant force.
    pub fn constant(offset_n: f64) -> Self {
        Self {
            offset_n,
            ..Self::default()
        }
    }

    /// Check every field against the force limit `limit_n`; names are the configuration's.
    pub fn validate(&self, limit_n: f64) -> Result<(), InvalidParam> {
        in_range("force_n", self.offset_n, -limit_n, limit_n)?;
        in_range("force_amp_n", self.amp_n, 0.0, limit_n)?;
        in_range("force_freq_hz", self.freq_hz, 0.0, MAX_FREQ_HZ)?;
        if self.offset_n.abs() + self.amp_n > limit_n {
            return Err(InvalidParam::new(
                "force_amp_n",
                self.amp_n,
                format!(
                    "at most {} N with force_n = {}: |force_n| + force_amp_n must stay inside \
                     force_limit_n = {limit_n}",
                    limit_n - self.offset_n.abs(),
                    self.offset_n
                ),
            ));
        }
        if self.amp_n > 0.0 && self.freq_hz == 0.0 {
            return Err(InvalidParam::new(
                "force_freq_hz",
                self.freq_hz,
                "above 0 when force_amp_n is set".to_string(),
            ));
        }
        Ok(())
    }

    fn at(&self, t: f64) -> (f64, f64, f64) {
        let w = std::f64::consts::TAU * self.freq_hz;
        let (s, c) = (w * t).sin_cos();
        match self.shape {
            WaveShape::Sine => (
                self.offset_n + self.amp_n * s,
                self.amp_n * w * c,
                -self.amp_n * w * w * s,
            ),
            WaveShape::Square => {
                let half = (2.0 * self.freq_hz * t).floor() as i64;
                let sign = if half.rem_euclid(2) == 0 { 1.0 } else { -1.0 };
                (self.offset_n + self.amp_n * sign, 0.0, 0.0)
            }
        }
    }

    /// The reference and its rate at time `t`, N and N/s.
    pub fn value(&self, t: f64) -> (f64, f64) {
        let (f, fd, _) = self.at(t);
        (f, fd)
    }

    /// The wave's phase at `t` in [0, 2 pi), when it is a wave (amplitude and frequency above
    /// zero).
    pub fn phase(&self, t: f64) -> Option<f64> {
        (self.amp_n > 0.0 && self.freq_hz > 0.0)
            .then(|| (std::f64::consts::TAU * self.freq_hz * t).rem_euclid(std::f64::consts::TAU))
    }

    /// The reference at `t` and one sample `dt` ahead, for the force controller.
    pub fn preview(&self, t: f64, dt: f64) -> RefPreview {
        let (c, _, c_ddot) = self.at(t);
        RefPreview {
            k: 0.0,
            c,
            k_next: 0.0,
            c_next: self.at(t + dt).0,
            c_ddot,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_square_wave_steps_every_half_period() {
        let w = ForceWave {
            offset_n: 10.0,
            amp_n: 50.0,
            freq_hz: 1.0,
            shape: WaveShape::Square,
        };
        w.validate(100.0).unwrap();
        assert_eq!(w.value(0.1).0, 60.0);
        assert_eq!(w.value(0.6).0, -40.0);
        assert_eq!(w.value(1.1).0, 60.0);
        let p = w.preview(0.4975, 0.0025);
        assert_eq!((p.c, p.c_next), (60.0, -40.0));
    }

    #[test]
    fn a_sine_has_its_rate_and_curvature() {
        let w = ForceWave {
            offset_n: 0.0,
            amp_n: 20.0,
            freq_hz: 5.0,
            shape: WaveShape::Sine,
        };
        let h = 1e-5;
        for t in [0.0, 0.013, 0.07] {
            let fd = (w.value(t + h).0 - w.value(t - h).0) / (2.0 * h);
            assert!((fd - w.value(t).1).abs() < 1e-4 * (1.0 + fd.abs()));
            let fdd = (w.value(t + h).1 - w.value(t - h).1) / (2.0 * h);
            assert!((fdd - w.preview(t, 0.0025).c_ddot).abs() < 1e-3 * (1.0 + fdd.abs()));
        }
    }

    #[test]
    fn the_swing_stays_inside_the_force_limit() {
        let mut w = ForceWave {
            offset_n: 300.0,
            amp_n: 200.0,
            freq_hz: 1.0,
            shape: WaveShape::Sine,
        };
        let e = w.validate(450.0).unwrap_err();
        assert_eq!(e.field, "force_amp_n");
        assert!(e.allowed.contains("at most 150 N"), "{e}");
        w.amp_n = 100.0;
        w.freq_hz = 0.0;
        assert_eq!(w.validate(450.0).unwrap_err().field, "force_freq_hz");
        w.freq_hz = f64::NAN;
        assert_eq!(w.validate(450.0).unwrap_err().field, "force_freq_hz");
    }
}
