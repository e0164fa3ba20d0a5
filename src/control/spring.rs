//! The virtual spring reference, `F_ref = -Ks (x - x0(t))` (eq. 3.2 with the sign of Appendix
//! B's `x3d = -(Ks/A) x1`), `x0(t) = x0 + amp sin(phase)`, `phase' = 2 pi f`; or, for a spring
//! on the swim wave ([`RestPoint::Swim`]), `x0(t) = x0 + xs(t)` with `xs` the link's swim
//! reference as rod position ([`RestDrive`], handed in each period), so that springs on every
//! link form the travelling wave.
//!
//! Bumpless retuning: when `Ks` or `x0` change, the reference blends linearly from the spring
//! in force (itself blended, when a change comes during a blend) to the new one over
//! `ramp_s`, and the sinusoid's phase is kept continuous across a frequency change, so
//! neither a new `Ks` with the piston away from `x0` nor a new `x0`, nor a second change
//! before the first has finished, steps the force. Pure, no allocation.

use serde::{Deserialize, Serialize};

use super::arc::RefPreview;
use crate::validate::{in_range, non_negative, InvalidParam};

/// What a spring's rest point follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RestPoint {
    /// Its own: `x0 + amp sin(2 pi f t)` (a constant with no amplitude).
    #[default]
    Own,
    /// Its link's swim reference through the linkage, plus `x0`.
    Swim,
}

impl RestPoint {
    /// Every rest point, in code order.
    pub const ALL: [Self; 2] = [Self::Own, Self::Swim];

    /// Its configuration name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Own => "own",
            Self::Swim => "swim",
        }
    }

    /// Its code on the command wire.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The rest point of a code.
    pub fn from_code(c: u8) -> Option<Self> {
        Self::ALL.get(usize::from(c)).copied()
    }
}

/// The rod motion a spring's rest point rides on: its link's swim reference through the
/// linkage now (position m, velocity m/s, acceleration m/s^2) and one period ahead (m). Zero
/// for a spring with a rest point of its own.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RestDrive {
    /// Position now, m.
    pub x: f64,
    /// Velocity now, m/s.
    pub v: f64,
    /// Acceleration now, m/s^2.
    pub a: f64,
    /// Position one period ahead, m.
    pub x_next: f64,
}

/// Spring settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpringParams {
    /// Spring constant `Ks`, N/m.
    pub ks_n_per_m: f64,
    /// Rest position offset `x0`, m.
    pub x0_m: f64,
    /// Sinusoid amplitude on `x0`, m.
    pub amp_m: f64,
    /// Sinusoid frequency, Hz.
    pub freq_hz: f64,
    /// What the rest point follows (with [`RestPoint::Swim`], `amp_m` and `freq_hz` are 0).
    #[serde(default)]
    pub rest: RestPoint,
}

impl SpringParams {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        non_negative("ks_n_per_m", self.ks_n_per_m, 1.0e7)?;
        in_range("x0_m", self.x0_m, -0.1, 0.1)?;
        non_negative("amp_m", self.amp_m, 0.1)?;
        non_negative("freq_hz", self.freq_hz, 20.0)?;
        if self.rest == RestPoint::Swim && (self.amp_m != 0.0 || self.freq_hz != 0.0) {
            return Err(InvalidParam::new(
                "amp_m",
                self.amp_m,
                "0 (and freq_hz 0) with a rest point on the swim wave",
            ));
        }
        Ok(())
    }
}

/// A spring as the affine force law it gives, `F = -k x + kx0 + kamp sin(phase)`, so that two
/// of them (and a blend of blends) mix exactly.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Affine {
    k: f64,
    kx0: f64,
    kamp: f64,
    /// `kamp w`, and `kamp w^2`, for the derivatives.
    kamp_w: f64,
    kamp_w2: f64,
    /// The swim drive's coefficient: `k` on the swim wave, else 0.
    kswim: f64,
}

impl Affine {
    fn of(p: &SpringParams) -> Self {
        let w = std::f64::consts::TAU * p.freq_hz;
        let kamp = p.ks_n_per_m * p.amp_m;
        Self {
            k: p.ks_n_per_m,
            kx0: p.ks_n_per_m * p.x0_m,
            kamp,
            kamp_w: kamp * w,
            kamp_w2: kamp * w * w,
            kswim: match p.rest {
                RestPoint::Swim => p.ks_n_per_m,
                RestPoint::Own => 0.0,
            },
        }
    }

    /// `(1 - a) self + a other`.
    fn mix(&self, other: &Self, a: f64) -> Self {
        let m = |x: f64, y: f64| (1.0 - a) * x + a * y;
        Self {
            k: m(self.k, other.k),
            kx0: m(self.kx0, other.kx0),
            kamp: m(self.kamp, other.kamp),
            kamp_w: m(self.kamp_w, other.kamp_w),
            kamp_w2: m(self.kamp_w2, other.kamp_w2),
            kswim: m(self.kswim, other.kswim),
        }
    }

    /// `(k, c, c'')` of `F = -k x + c` at `phase`, the swim drive at `(xs, as)`.
    fn affine(&self, phase: f64, xs: f64, a_s: f64) -> (f64, f64, f64) {
        let s = phase.sin();
        let (c, c_ddot) = (self.kx0 + self.kamp * s, -self.kamp_w2 * s);
        if self.kswim == 0.0 {
            return (self.k, c, c_ddot);
        }
        (self.k, c + self.kswim * xs, c_ddot + self.kswim * a_s)
    }

    /// Force and its rate at position `x`, velocity `v`, the swim drive `d`.
    fn eval(&self, phase: f64, x: f64, v: f64, d: &RestDrive) -> (f64, f64) {
        let (s, c) = phase.sin_cos();
        let (f, f_dot) = (
            -self.k * x + self.kx0 + self.kamp * s,
            -self.k * v + self.kamp_w * c,
        );
        if self.kswim == 0.0 {
            return (f, f_dot);
        }
        (f + self.kswim * d.x, f_dot + self.kswim * d.v)
    }
}

/// A spring reference with its blending state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualSpring {
    /// Current target.
    pub params: SpringParams,
    /// Blend time on a change, s.
    pub ramp_s: f64,
    from: Option<Affine>,
    blend: f64,
    phase: f64,
}

impl VirtualSpring {
    /// The rest position's sinusoid phase in [0, 2 pi), when it moves (amplitude and frequency
    /// above zero): the period of its power figures (`control::power`).
    pub fn phase(&self) -> Option<f64> {
        (self.params.amp_m > 0.0 && self.params.freq_hz > 0.0).then_some(self.phase)
    }

    /// A spring that starts at `params` with no blend.
    pub fn new(params: SpringParams, ramp_s: f64) -> Self {
        Self {
            params,
            ramp_s,
            from: None,
            blend: 1.0,
            phase: 0.0,
        }
    }

    /// The law in force at blend `a` (towards the target).
    fn law(&self, a: f64) -> Affine {
        let target = Affine::of(&self.params);
        match &self.from {
            Some(old) if a < 1.0 => old.mix(&target, a),
            _ => target,
        }
    }

    /// Change the target; the reference blends from what it is now (mid-blend included).
    pub fn retarget(&mut self, params: SpringParams) {
        if params != self.params {
            self.from = Some(self.law(self.blend));
            self.params = params;
            self.blend = 0.0;
        }
    }

    /// The reference this period and the next as affine functions of the position (for
    /// `arc`'s one-sample preview), the swim drive `d`; call before [`VirtualSpring::step`].
    pub fn preview(&self, dt: f64, d: &RestDrive) -> RefPreview {
        let at = |phase: f64, blend: f64, xs: f64| self.law(blend).affine(phase, xs, d.a);
        let (k, c, c_ddot) = at(self.phase, self.blend, d.x);
        let next_phase = self.phase + std::f64::consts::TAU * self.params.freq_hz * dt;
        let next_blend = if self.blend < 1.0 && self.ramp_s > 0.0 {
            (self.blend + dt / self.ramp_s).min(1.0)
        } else {
            1.0
        };
        let (k_next, c_next, _) = at(next_phase, next_blend, d.x_next);
        RefPreview {
            k,
            c,
            k_next,
            c_next,
            c_ddot,
        }
    }

    /// Reference force and its derivative at piston position `x`, velocity `v`, the swim
    /// drive `d`; then advance the sinusoid's phase and the blend by `dt`.
    pub fn step(&mut self, x: f64, v: f64, dt: f64, d: &RestDrive) -> (f64, f64) {
        let out = self.law(self.blend).eval(self.phase, x, v, d);
        self.phase =
            (self.phase + std::f64::consts::TAU * self.params.freq_hz * dt) % std::f64::consts::TAU;
        if self.blend < 1.0 {
            self.blend = if self.ramp_s > 0.0 {
                (self.blend + dt / self.ramp_s).min(1.0)
            } else {
                1.0
            };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spring(ks: f64, x0: f64) -> SpringParams {
        SpringParams {
            ks_n_per_m: ks,
            x0_m: x0,
            amp_m: 0.0,
            freq_hz: 0.0,
            rest: RestPoint::Own,
        }
    }

    #[test]
    fn sign_follows_appendix_b() {
        // Appendix B: "x3_d = -(Ks/A)*x(1)": extension gives a negative force
        let mut s = VirtualSpring::new(spring(3000.0, 0.0), 0.0);
        assert_eq!(
            s.step(0.01, 0.2, 0.0025, &RestDrive::default()),
            (-30.0, -600.0)
        );
    }

    #[test]
    fn retuning_is_bumpless() {
        let mut s = VirtualSpring::new(spring(20_000.0, 0.0), 0.25);
        let dt = 0.0025;
        let mut last = s.step(0.004, 0.0, dt, &RestDrive::default()).0;
        s.retarget(spring(5_000.0, 0.002));
        let mut max_jump = 0.0f64;
        for _ in 0..200 {
            let f = s.step(0.004, 0.0, dt, &RestDrive::default()).0;
            max_jump = max_jump.max((f - last).abs());
            last = f;
        }
        // 80 N -> 10 N over 100 periods: under 1 N per period, and it got there
        assert!(max_jump < 1.0, "{max_jump}");
        assert!((last + 5_000.0 * 0.002).abs() < 1e-9, "{last}");
    }

    #[test]
    fn a_second_change_during_a_blend_starts_from_the_blended_spring() {
        let dt = 0.0025;
        let x = 0.004;
        for at in [1usize, 25, 50, 99] {
            let mut s = VirtualSpring::new(spring(20_000.0, 0.0), 0.25);
            let mut last = s.step(x, 0.0, dt, &RestDrive::default()).0;
            s.retarget(spring(5_000.0, 0.002));
            let mut max_jump = 0.0f64;
            for k in 0..300 {
                if k == at {
                    // -80 N blending to -10 N; now to +60 N
                    s.retarget(spring(30_000.0, 0.006));
                }
                let f = s.step(x, 0.0, dt, &RestDrive::default()).0;
                max_jump = max_jump.max((f - last).abs());
                last = f;
            }
            // each blend moves at most 140 N over 100 periods
            assert!(
                max_jump < 1.5,
                "second change after {at} periods: {max_jump} N step"
            );
            assert!((last - 60.0).abs() < 1e-9, "{last}");
        }
    }

    /// The rod position, velocity and acceleration of `xs = a sin(w t)`, and one period on.
    fn drive(a: f64, w: f64, t: f64, dt: f64) -> RestDrive {
        let (s, c) = (w * t).sin_cos();
        RestDrive {
            x: a * s,
            v: a * w * c,
            a: -a * w * w * s,
            x_next: a * (w * (t + dt)).sin(),
        }
    }

    #[test]
    fn a_spring_on_the_swim_wave_pulls_towards_the_wave() {
        let p = SpringParams {
            ks_n_per_m: 20_000.0,
            x0_m: 0.001,
            amp_m: 0.0,
            freq_hz: 0.0,
            rest: RestPoint::Swim,
        };
        p.validate().unwrap();
        let mut s = VirtualSpring::new(p, 0.25);
        let (dt, w) = (0.0025, std::f64::consts::TAU);
        let d = drive(0.004, w, 0.1, dt);
        let pre = s.preview(dt, &d);
        let (f, f_dot) = s.step(0.002, 0.01, dt, &d);
        assert!((f - -20_000.0 * (0.002 - 0.001 - d.x)).abs() < 1e-9, "{f}");
        assert!((f_dot - -20_000.0 * (0.01 - d.v)).abs() < 1e-9, "{f_dot}");
        assert!((pre.c - 20_000.0 * (0.001 + d.x)).abs() < 1e-9);
        assert!((pre.c_next - 20_000.0 * (0.001 + d.x_next)).abs() < 1e-9);
        assert!((pre.c_ddot - 20_000.0 * d.a).abs() < 1e-9);
        // and its own wave's keys must be zero
        let own_wave = SpringParams { amp_m: 0.002, ..p };
        assert_eq!(own_wave.validate().unwrap_err().field, "amp_m");
    }

    #[test]
    fn a_change_between_its_own_rest_point_and_the_swim_wave_is_bumpless() {
        let own = SpringParams {
            ks_n_per_m: 20_000.0,
            x0_m: 0.0,
            amp_m: 0.0,
            freq_hz: 0.0,
            rest: RestPoint::Own,
        };
        let swim = SpringParams {
            ks_n_per_m: 40_000.0,
            rest: RestPoint::Swim,
            ..own
        };
        let (dt, w) = (0.0025, std::f64::consts::TAU);
        for (from, to) in [(own, swim), (swim, own)] {
            let mut s = VirtualSpring::new(from, 0.25);
            let x = |k: usize| 0.003 * (0.7 * k as f64 * dt).sin();
            let mut last = s.step(x(0), 0.0, dt, &drive(0.005, w, 0.0, dt)).0;
            let mut worst = 0.0f64;
            for k in 1..800 {
                if k == 211 {
                    s.retarget(to);
                }
                let f = s.step(x(k), 0.0, dt, &drive(0.005, w, k as f64 * dt, dt)).0;
                worst = worst.max((f - last).abs());
                last = f;
            }
            // the wave moves the force by at most 2 pi f Ks A dt = 3.1 N a period
            assert!(worst < 3.5, "{from:?} -> {to:?}: {worst} N step");
        }
    }

    #[test]
    fn sinusoid_phase_is_continuous_across_frequency_change() {
        let p = SpringParams {
            ks_n_per_m: 1000.0,
            x0_m: 0.0,
            amp_m: 0.004,
            freq_hz: 1.0,
            rest: RestPoint::Own,
        };
        let mut s = VirtualSpring::new(p, 0.0);
        let mut last = s.step(0.0, 0.0, 0.0025, &RestDrive::default()).0;
        for k in 0..800 {
            if k == 100 {
                s.retarget(SpringParams { freq_hz: 0.5, ..p });
            }
            let f = s.step(0.0, 0.0, 0.0025, &RestDrive::default()).0;
            assert!((f - last).abs() < 0.1, "step {k}");
            last = f;
        }
    }
}
