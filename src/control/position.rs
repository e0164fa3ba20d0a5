//! Position mode as a loop over the force loop: the piston follows its
//! swim reference because the force reference the `arc` loop tracks is
//! `F_ref = -kp (x - x_ref) + kd (v_ref - v) + ki int(x_ref - x) + F_ff + F_per`, where
//! - `F_ff` is the tail's inverse dynamics along every link's reference
//!   ([`super::inverse`]): the force the motion needs, exactly and without noise, so the
//!   feedback gains stay low (a 3 Hz loop on the link's effective mass, below the chain's
//!   hydraulic modes, where higher gains went unstable);
//! - `F_per` is a periodic feedforward learned at the swim frequency and its third harmonic
//!   (adaptive feedforward cancellation, the internal-model principle for a periodic
//!   reference): each harmonic's error is demodulated and driven to zero through the inverse of
//!   the loop's own force -> position response `1 / (kp - m w^2 + j kd w)`. It removes what
//!   the force loop and the feedforward leave at those frequencies (measured on `vcuuv`: a
//!   5-6 % error at the fundamental), and the neighbours' periodic coupling on a held link.
//!
//! `F_ref` is handed to `arc` in its affine form (`-k x + c`, with `k = kp`) with a preview
//! one sample ahead. Validated parameters, separate state, no allocation.

use super::arc::RefPreview;
use super::inverse::Feedforward;
use crate::validate::{in_range, positive, InvalidParam};

/// Damping ratio of the loop on the link's effective mass.
pub const DAMPING: f64 = 0.7;
/// Integral gain as a fraction of `kp w`.
pub const INTEGRAL: f64 = 0.2;
/// Harmonics of the swim frequency the periodic feedforward learns, with the rate at which
/// each one's error decays, 1/s (the third harmonic slower: it lies past the loop's
/// bandwidth, where its model is least exact).
pub const HARMONICS: [(f64, f64); 2] = [(1.0, 1.0), (3.0, 0.5)];
/// Below this wave size, rad, the periodic feedforward neither learns nor pushes.
pub const MIN_WAVE_SIZE: f64 = 1.0e-3;
/// Bandwidths accepted, Hz (measured stable on `vcuuv` up to 3 Hz; 4 Hz went unstable with
/// all four links swimming).
pub const BANDWIDTH_HZ: (f64, f64) = (0.5, 4.0);

/// The loop's gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionParams {
    /// Stiffness to the reference, N/m.
    pub kp: f64,
    /// Damping on the velocity error, N s/m.
    pub kd: f64,
    /// Integral of the position error, N/(m s).
    pub ki: f64,
    /// The link's effective mass (the loop's model), kg.
    pub meff_kg: f64,
    /// Largest periodic feedforward per harmonic, N.
    pub limit_n: f64,
}

/// Integral and learned harmonics.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PositionState {
    integral_n: f64,
    /// Per harmonic, the complex amplitude `(re, im)` of its force per unit of wave size:
    /// `Re{s A e^{j k phase}}`, N/rad.
    periodic: [(f64, f64); HARMONICS.len()],
}

/// One sample's input.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PositionInput {
    /// Reference position, velocity and acceleration now, m, m/s, m/s^2.
    pub now: (f64, f64, f64),
    /// Reference position and velocity one sample ahead.
    pub next: (f64, f64),
    /// Measured position, m, and estimated velocity, m/s.
    pub x: f64,
    /// Estimated velocity, m/s.
    pub v: f64,
    /// The swim wave's argument for this link now, rad, and its angular frequency, rad/s.
    pub phase: (f64, f64),
    /// The swim wave's size now (`SwimWave::size`), rad: the learned periodic force is kept
    /// per unit of it, so that it ramps with the wave and is gone when the wave stops.
    pub wave_size: f64,
    /// The wave is steady (not ramping to new amplitudes): only then does the periodic
    /// feedforward learn, so that the last cycles of a ramp to zero, whose errors are not
    /// the wave's, are not stored per unit of a vanishing size.
    pub wave_steady: bool,
    /// The inverse dynamics' force.
    pub ff: Feedforward,
    /// Time since the last sample, s (more than `dt` after an overrun).
    pub elapsed: f64,
    /// Period, s.
    pub dt: f64,
}

impl PositionParams {
    /// Gains for a loop of `bandwidth_hz` on effective mass `meff_kg`, the periodic
    /// feedforward bounded by the link's `force_limit_n`.
    pub fn new(meff_kg: f64, bandwidth_hz: f64, force_limit_n: f64) -> Result<Self, InvalidParam> {
        positive("meff_kg", meff_kg, 1.0e6)?;
        in_range("position_hz", bandwidth_hz, BANDWIDTH_HZ.0, BANDWIDTH_HZ.1)?;
        positive("force_limit_n", force_limit_n, 1.0e5)?;
        let w = std::f64::consts::TAU * bandwidth_hz;
        let kp = meff_kg * w * w;
        Ok(Self {
            kp,
            kd: 2.0 * DAMPING * meff_kg * w,
            ki: INTEGRAL * kp * w,
            meff_kg,
            limit_n: force_limit_n,
        })
    }

    /// One sample: the force reference for `arc`, with its preview.
    pub fn step(&self, st: &mut PositionState, inp: &PositionInput) -> RefPreview {
        let (x0, v0, a0) = inp.now;
        let (x1, v1) = inp.next;
        let e = x0 - inp.x;
        st.integral_n += self.ki * e * inp.elapsed;
        let (d0, d1, dd) = self.periodic(st, e, inp);
        let c = self.kp * x0 + self.kd * (v0 - inp.v) + st.integral_n + inp.ff.now + d0;
        let c_next = self.kp * x1 + self.kd * (v1 - inp.v) + st.integral_n + inp.ff.next + d1;
        RefPreview {
            k: self.kp,
            c,
            k_next: self.kp,
            c_next,
            c_ddot: self.kp * a0 + inp.ff.ddot + dd,
        }
    }

    /// Learn each harmonic from the error `e` and return the periodic force now, one sample
    /// ahead, and its second derivative.
    fn periodic(&self, st: &mut PositionState, e: f64, inp: &PositionInput) -> (f64, f64, f64) {
        let (phase, w) = inp.phase;
        let size = inp.wave_size;
        // written so that a size that is not a number pushes nothing either
        if !(w > 0.0 && size >= MIN_WAVE_SIZE) {
            return (0.0, 0.0, 0.0);
        }
        let learn = if inp.wave_steady { 1.0 } else { 0.0 };
        let (mut d0, mut d1, mut dd) = (0.0, 0.0, 0.0);
        for (a, &(k, rate)) in st.periodic.iter_mut().zip(HARMONICS.iter()) {
            let (wk, ph) = (w * k, phase * k);
            // the error's complex amplitude at this harmonic (demodulated: 2 e e^{-j ph})
            let (s, c) = ph.sin_cos();
            let (er, ei) = (2.0 * e * c, -2.0 * e * s);
            // times the inverse of the loop's force -> position response
            let (pr, pi) = (self.kp - self.meff_kg * wk * wk, self.kd * wk);
            // the force learns at `rate` whatever the size; it is kept per unit of size
            let g = learn * rate * inp.elapsed / size;
            a.0 += g * (er * pr - ei * pi);
            a.1 += g * (er * pi + ei * pr);
            let mag = a.0.hypot(a.1) * size;
            if mag > self.limit_n {
                a.0 *= self.limit_n / mag;
                a.1 *= self.limit_n / mag;
            }
            let at = |ph: f64| {
                let (s, c) = ph.sin_cos();
                size * (a.0 * c - a.1 * s)
            };
            d0 += at(ph);
            d1 += at(ph + wk * inp.dt);
            dd -= wk * wk * at(ph);
        }
        (d0, d1, dd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A mass on a force loop that delivers only 80 % of its reference: the feedback alone
    /// leaves the error `0.2 F / (m (wo^2 - w^2))`, the periodic feedforward removes it.
    fn run(seconds: f64, learn: bool) -> (f64, f64) {
        let (m, b, dt) = (100.0, 500.0, 0.0025);
        let p = PositionParams::new(m, 3.0, 2000.0).unwrap();
        let mut st = PositionState::default();
        let w = std::f64::consts::TAU;
        let (amp, mut x, mut v) = (0.004, 0.0, 0.0);
        let (mut se, mut sr, mut n) = (0.0, 0.0, 0);
        let steps = (seconds / dt) as usize;
        for k in 0..steps {
            let ph = w * k as f64 * dt;
            let r = |ph: f64| (amp * ph.sin(), amp * w * ph.cos(), -amp * w * w * ph.sin());
            let (r0, r1) = (r(ph), r(ph + w * dt));
            let force = |(_, v, a): (f64, f64, f64)| m * a + b * v;
            let inp = PositionInput {
                now: r0,
                next: (r1.0, r1.1),
                x,
                v,
                phase: (ph, if learn { w } else { 0.0 }),
                wave_size: SIZE,
                wave_steady: true,
                ff: Feedforward {
                    now: force(r0),
                    next: force(r1),
                    ddot: -w * w * force(r0),
                },
                elapsed: dt,
                dt,
            };
            let pre = p.step(&mut st, &inp);
            let f = 0.8 * (-pre.k * x + pre.c);
            // semi-implicit Euler on m x'' = F - b x'
            v += dt * (f - b * v) / m;
            x += dt * v;
            if k + 400 >= steps {
                // x is now one sample on
                se += (r1.0 - x).powi(2);
                sr += r1.0 * r1.0;
                n += 1;
            }
        }
        assert!(n > 0);
        (
            100.0 * (se / sr).sqrt(),
            SIZE * st.periodic[0].0.hypot(st.periodic[0].1),
        )
    }

    /// The wave's size in these runs, rad.
    const SIZE: f64 = 0.3;

    #[test]
    fn the_periodic_feedforward_removes_what_the_force_loop_leaves_at_the_swim_frequency() {
        let (without, _) = run(20.0, false);
        let (with, learned) = run(20.0, true);
        // the feedback alone: about 0.2 / 8 of the swing
        assert!(without > 1.5 && without < 4.0, "without: {without} %");
        assert!(with < 0.2 * without, "with: {with} %, without: {without} %");
        // it learned about a fifth of the inertial force (100 kg * w^2 * 4 mm = 16 N)
        assert!(learned > 1.0 && learned < 10.0, "{learned} N");
    }

    #[test]
    fn the_learned_force_stays_within_the_links_force_limit() {
        let p = PositionParams::new(100.0, 3.0, 5.0).unwrap();
        let mut st = PositionState::default();
        let inp = PositionInput {
            now: (0.01, 0.0, 0.0),
            x: 0.0,
            phase: (0.3, 6.0),
            wave_size: SIZE,
            wave_steady: true,
            elapsed: 0.0025,
            dt: 0.0025,
            ..PositionInput::default()
        };
        for _ in 0..100_000 {
            p.step(&mut st, &inp);
        }
        for a in st.periodic {
            assert!(SIZE * a.0.hypot(a.1) <= 5.0 + 1e-9);
        }
    }

    #[test]
    fn the_learned_force_ramps_with_the_wave_and_is_gone_when_it_stops() {
        let p = PositionParams::new(100.0, 3.0, 2000.0).unwrap();
        let mut st = PositionState::default();
        let at = |size: f64, ph: f64| PositionInput {
            now: (0.01 * ph.sin(), 0.0, 0.0),
            phase: (ph, 6.0),
            wave_size: size,
            wave_steady: true,
            elapsed: 0.0025,
            dt: 0.0025,
            ..PositionInput::default()
        };
        for k in 0..4000 {
            p.step(&mut st, &at(SIZE, 6.0 * 0.0025 * k as f64));
        }
        let learned = st;
        // the same state, the wave at half its size and stopped: half the force, then none
        let c = |size: f64| p.step(&mut learned.clone(), &at(size, 1.0)).c;
        let stopped = c(0.0);
        let force = |size: f64| c(size) - stopped;
        let full = force(SIZE);
        assert!(full.abs() > 1.0, "{full}");
        assert!((force(SIZE / 2.0) / full - 0.5).abs() < 0.01, "{full}");
        assert_eq!(force(MIN_WAVE_SIZE / 2.0), 0.0);
        assert_eq!(force(f64::NAN), 0.0);
        // while the wave ramps nothing is learned
        let mut s = learned;
        let ramping = PositionInput {
            wave_steady: false,
            ..at(SIZE / 100.0, 1.0)
        };
        p.step(&mut s, &ramping);
        assert_eq!(s.periodic, learned.periodic);
    }

    #[test]
    fn a_bandwidth_outside_the_tested_range_is_refused_by_name() {
        for hz in [0.1, 4.5, f64::NAN] {
            let e = PositionParams::new(100.0, hz, 2000.0)
                .unwrap_err()
                .to_string();
            assert!(e.contains("position_hz"), "{e}");
        }
    }
}
