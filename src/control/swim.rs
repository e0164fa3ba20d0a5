//! The travelling-wave swimming reference, `theta_n(t) = A_n sin(2 pi f t - phi_n)` (Barrett's
//! travelling sinusoid, thesis 1.2), converted to piston position by `x = theta / Ka`.
//! Pure, no allocation.

use serde::{Deserialize, Serialize};

use super::super::model::N_LINKS;
use crate::validate::{in_range, non_negative, InvalidParam};

/// Swim settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwimParams {
    /// Tail-beat frequency, Hz.
    pub freq_hz: f64,
    /// Joint amplitude per link, degrees.
    #[serde(deserialize_with = "crate::validate::exact_array")]
    pub amp_deg: [f64; N_LINKS],
    /// Phase lag per link, degrees.
    #[serde(deserialize_with = "crate::validate::exact_array")]
    pub phase_deg: [f64; N_LINKS],
}

impl SwimParams {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        non_negative("freq_hz", self.freq_hz, 5.0)?;
        for n in 0..N_LINKS {
            in_range(&format!("amp_deg[{n}]"), self.amp_deg[n], 0.0, 45.0)?;
            in_range(&format!("phase_deg[{n}]"), self.phase_deg[n], -360.0, 360.0)?;
        }
        Ok(())
    }

    /// Joint angle and rate of link `n` at time `t`, rad and rad/s.
    pub fn angle(&self, n: usize, t: f64) -> (f64, f64) {
        let w = std::f64::consts::TAU * self.freq_hz;
        let arg = w * t - self.phase_deg[n].to_radians();
        let a = self.amp_deg[n].to_radians();
        (a * arg.sin(), a * w * arg.cos())
    }
}

/// The running wave: its phase accumulated cycle by cycle (so a new frequency continues from
/// the phase reached, never jumps), and a new amplitude or phase lag blended in over a ramp
/// (per link, the two sinusoids at the common phase added as phasors, so a change during a
/// ramp starts from the blended wave). Fixed size, no allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwimWave {
    params: SwimParams,
    /// Per link (amplitude rad, lag rad) it ramps from.
    from: [(f64, f64); N_LINKS],
    blend: f64,
    ramp_s: f64,
    /// Wave phase, rad (`2 pi f t` while the frequency is constant).
    phase: f64,
}

fn polar(p: &SwimParams, n: usize) -> (f64, f64) {
    (p.amp_deg[n].to_radians(), p.phase_deg[n].to_radians())
}

impl SwimWave {
    /// At phase 0 with `params`; changes ramp over `ramp_s`.
    pub fn new(params: SwimParams, ramp_s: f64) -> Self {
        Self {
            params,
            from: std::array::from_fn(|n| polar(&params, n)),
            blend: 1.0,
            ramp_s,
            phase: 0.0,
        }
    }

    /// The settings it moves to.
    pub fn params(&self) -> &SwimParams {
        &self.params
    }

    /// Whether the wave has finished ramping to its parameters.
    pub fn steady(&self) -> bool {
        self.blend >= 1.0
    }

    /// The wave's size now: the sum of every link's joint amplitude as it ramps, rad (0 when
    /// nothing swims). What each link feels of the wave through the chain scales with it.
    pub fn size(&self) -> f64 {
        if self.steady() {
            // no blend to resolve: the amplitudes as configured, without the trigonometry
            return (0..N_LINKS).map(|n| polar(&self.params, n).0).sum();
        }
        (0..N_LINKS).map(|n| self.current(n).0).sum()
    }

    /// Link `n`'s (amplitude, lag) now: the blend of where it came from and where it goes.
    fn current(&self, n: usize) -> (f64, f64) {
        let (a1, p1) = self.from[n];
        let (a2, p2) = polar(&self.params, n);
        let b = self.blend;
        // (1-b) a1 sin(psi - p1) + b a2 sin(psi - p2) = c sin(psi - pc)
        let x = (1.0 - b) * a1 * p1.cos() + b * a2 * p2.cos();
        let y = (1.0 - b) * a1 * p1.sin() + b * a2 * p2.sin();
        (x.hypot(y), y.atan2(x))
    }

    /// Move to `params` bumplessly: the phase goes on, amplitudes and lags ramp from the
    /// wave as it is now.
    pub fn retarget(&mut self, params: SwimParams) {
        if params == self.params {
            return;
        }
        self.from = std::array::from_fn(|n| self.current(n));
        self.params = params;
        self.blend = if self.ramp_s > 0.0 { 0.0 } else { 1.0 };
    }

    /// Joint angle and rate of link `n` now, rad and rad/s.
    pub fn angle(&self, n: usize) -> (f64, f64) {
        let (a, lag) = self.current(n);
        let w = std::f64::consts::TAU * self.params.freq_hz;
        let arg = self.phase - lag;
        (a * arg.sin(), a * w * arg.cos())
    }

    /// Joint angle, rate and acceleration of link `n` `ahead_s` from now, with the wave's
    /// amplitudes and lags as they are now, rad, rad/s and rad/s^2.
    pub fn angle_ahead(&self, n: usize, ahead_s: f64) -> (f64, f64, f64) {
        let (a, lag) = self.current(n);
        let w = std::f64::consts::TAU * self.params.freq_hz;
        let arg = self.phase + w * ahead_s - lag;
        let (s, c) = arg.sin_cos();
        (a * s, a * w * c, -a * w * w * s)
    }

    /// The amplitude of link `n`'s joint rate now, rad/s (0 while it holds).
    pub fn rate_amplitude(&self, n: usize) -> f64 {
        self.current(n).0 * std::f64::consts::TAU * self.params.freq_hz
    }

    /// Link `n`'s wave argument now (its angle is `amplitude * sin(argument)`), rad, and the
    /// wave's angular frequency, rad/s.
    pub fn argument(&self, n: usize) -> (f64, f64) {
        let (_, lag) = self.current(n);
        (
            self.phase - lag,
            std::f64::consts::TAU * self.params.freq_hz,
        )
    }

    /// Link `n`'s wave phase in [0, 2 pi), when it swims (amplitude and frequency above zero).
    pub fn phase(&self, n: usize) -> Option<f64> {
        let (amp, _) = self.current(n);
        (amp > 0.0 && self.params.freq_hz > 0.0)
            .then(|| self.argument(n).0.rem_euclid(std::f64::consts::TAU))
    }

    /// One period on.
    pub fn advance(&mut self, dt: f64) {
        self.phase =
            (self.phase + std::f64::consts::TAU * self.params.freq_hz * dt) % std::f64::consts::TAU;
        if self.blend < 1.0 {
            self.blend = (self.blend + dt / self.ramp_s).min(1.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn travelling_wave_lags_down_the_tail() {
        let s = SwimParams {
            freq_hz: 1.0,
            amp_deg: [5.0, 8.0, 12.0, 30.0],
            phase_deg: [0.0, 30.0, 60.0, 90.0],
        };
        s.validate().unwrap();
        // link 4 peaks a quarter period after link 1
        assert!((s.angle(0, 0.25).0 - 5f64.to_radians()).abs() < 1e-12);
        assert!((s.angle(3, 0.5).0 - 30f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn the_size_is_the_amplitudes_steady_and_their_blend_while_ramping() {
        let p = |amp: [f64; N_LINKS]| SwimParams {
            freq_hz: 1.0,
            amp_deg: amp,
            phase_deg: [0.0, 45.0, 90.0, 135.0],
        };
        let mut w = SwimWave::new(p([4.0, 6.0, 8.0, 12.0]), 0.25);
        assert!(w.steady());
        assert!((w.size() - 30.0f64.to_radians()).abs() < 1e-12);
        w.retarget(p([0.0; N_LINKS]));
        assert!(!w.steady());
        let blended: f64 = (0..N_LINKS).map(|n| w.current(n).0).sum();
        assert_eq!(w.size(), blended);
        for _ in 0..200 {
            w.advance(0.0025);
        }
        assert!(w.steady() && w.size() == 0.0);
    }

    #[test]
    fn a_change_of_frequency_amplitude_or_lag_never_jumps_the_wave() {
        let a = SwimParams {
            freq_hz: 1.0,
            amp_deg: [4.0, 6.0, 8.0, 12.0],
            phase_deg: [0.0, 45.0, 90.0, 135.0],
        };
        let mut b = a;
        b.freq_hz = 2.0;
        b.amp_deg = [8.0, 3.0, 0.0, 20.0];
        b.phase_deg = [90.0, 0.0, 45.0, -90.0];
        let mut c = a;
        c.freq_hz = 0.5;
        let dt = 0.0025;
        let mut w = SwimWave::new(a, 0.25);
        let mut last = [0.0; 4];
        let mut worst = 0.0f64;
        for k in 0..2000 {
            if k == 437 {
                w.retarget(b);
            }
            if k == 500 {
                // during the ramp
                w.retarget(c);
            }
            for (n, l) in last.iter_mut().enumerate() {
                let th = w.angle(n).0;
                if k > 0 {
                    worst = worst.max((th - *l).abs());
                }
                *l = th;
            }
            w.advance(dt);
        }
        // a steady wave of 20 deg at 2 Hz steps up to 0.0055 rad per cycle
        assert!(worst < 0.006, "largest step {worst} rad");
        assert_eq!(w.params(), &c);
        // at 1 Hz and 0.25 s ramps a jump of the phase to 2 Hz's would step 0.1 rad
        let s = SwimWave::new(a, 0.25);
        assert_eq!(s.angle(0), (0.0, a.angle(0, 0.0).1));
    }
}
