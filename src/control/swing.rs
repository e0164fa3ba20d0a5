//! Predicted swings of a spring link's rod: the steady-state response of its load to the
//! spring's rest-position wave and to the swimming links' pushes through the chain, as phasors
//! at the drive's frequency; and the same for every spring of the tail at once on the chain
//! ([`tail_swing`]: the springs free on the piston-space mass matrix, the other links moved as
//! prescribed), which a tail of several springs needs. What finforced's advisories and its
//! soft-limit refusal of a spring rest on ([`crate::daemon::advisory`]). Pure and
//! allocation-free; off the control path.

use nalgebra::{Complex, Matrix4, Vector4};

use crate::control::swim::SwimParams;
use crate::model::{LoadParams, PlantParams, N_LINKS};

type Complex64 = Complex<f64>;

/// A spring link's stiffness and rest-position wave `x0 = x0_mm + x0_amp_mm sin(2 pi f t -
/// lag)`, in the configuration's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestWave {
    /// Stiffness, N/m.
    pub ks_n_per_m: f64,
    /// Rest position's offset, mm.
    pub x0_mm: f64,
    /// Rest position's wave amplitude, mm.
    pub x0_amp_mm: f64,
    /// Rest position's wave frequency, Hz.
    pub x0_freq_hz: f64,
    /// Rest position's wave lag against `sin(2 pi f t)`, rad (a spring on the swim wave: its
    /// link's swim phase).
    pub lag_rad: f64,
}

/// How far a spring link's rod swings, mm, in steady state with the other links still: the
/// load `m x'' = -Ks (x - x0(t)) - b x'` (the spring held exactly, `b` the load's drag) driven
/// by `x0 = x0_mm + x0_amp_mm sin(2 pi f t)`, so `|x0_mm| + x0_amp_mm Ks / |Ks - m w^2 + j b w|`;
/// and the natural frequency `sqrt(Ks / m) / 2 pi`, Hz. Within about 15 % of the offline
/// simulator on `vcuuv`'s links (the chain's other joints are not rigid).
pub fn spring_swing(
    plant: &PlantParams,
    n: usize,
    ks: f64,
    x0_mm: f64,
    amp_mm: f64,
    f_hz: f64,
) -> (f64, f64) {
    let m = plant.meff(n);
    let wave = Complex64::new(ks * amp_mm * 1e-3, 0.0);
    (
        x0_mm.abs() + 1e3 * driven(wave, load_response(plant, n, ks, f_hz)).norm(),
        (ks / m).sqrt() / std::f64::consts::TAU,
    )
}

/// The displacement force `f` drives through response `r`: none without a force (an
/// unbounded response to nothing is no motion).
fn driven(f: Complex64, r: Complex64) -> Complex64 {
    if f.norm() == 0.0 {
        Complex64::new(0.0, 0.0)
    } else {
        f * r
    }
}

/// The load's displacement per newton at `f_hz` on a spring `ks`, `1 / (Ks - m w^2 + j b w)`,
/// m/N: without a spring, the free load's (its mass and drag); unbounded (infinite) where
/// nothing holds it at all (no spring, no motion).
pub fn load_response(plant: &PlantParams, n: usize, ks: f64, f_hz: f64) -> Complex64 {
    let (m, b) = (plant.meff(n), plant.links[n].load_viscous_n_s_per_m);
    let w = std::f64::consts::TAU * f_hz;
    let d = Complex64::new(ks.max(0.0) - m * w * w, b * w);
    if d.norm() == 0.0 {
        return Complex64::new(f64::INFINITY, 0.0);
    }
    d.inv()
}

/// The force the swimming position links' planned accelerations put on link `n`'s piston, as
/// a phasor against `sin(2 pi f t)` at the swim's frequency, N: row `n` of the chain with the
/// tail straight (thesis 2.4, Table 2.3; [`crate::control::coupling`]'s piston form),
/// `-sum_j M_nj theta_j'' / d_n` for `theta_j = A_j sin(2 pi f t - phi_j)`, `d_n` the crank.
/// Zero on a plant without the chain.
pub fn swim_coupling(plant: &PlantParams, swim: &SwimParams, swimming: u8, n: usize) -> Complex64 {
    let LoadParams::Chain { chain } = &plant.load else {
        return Complex64::new(0.0, 0.0);
    };
    let (m, _) = chain.dynamics(&Vector4::zeros(), &Vector4::zeros());
    let w = std::f64::consts::TAU * swim.freq_hz;
    let d = plant.links[n].crank_m;
    (0..N_LINKS)
        .filter(|&j| j != n && swimming & (1 << j) != 0)
        .map(|j| {
            let a = swim.amp_deg[j].to_radians();
            Complex64::from_polar(m[(n, j)] * w * w * a / d, -swim.phase_deg[j].to_radians())
        })
        .sum()
}

/// [`spring_swing`] beside the swim: the rest-position wave's and the swim's forces on the
/// load added as phasors when both run at one frequency (the spring's wave and the swim start
/// together, at the daemon's start), as amplitudes when they do not, mm. Against the offline
/// simulator (`finsim config`, the example with link 3 at 35-100 kN/m) the rod force it
/// implies is within 4 %.
pub fn spring_swing_beside(
    plant: &PlantParams,
    n: usize,
    l: &RestWave,
    swim: &SwimParams,
    swimming: u8,
) -> f64 {
    let ks = l.ks_n_per_m;
    let wave = Complex64::from_polar(ks * l.x0_amp_mm * 1e-3, -l.lag_rad);
    let push = swim_coupling(plant, swim, swimming, n);
    let at = |f: f64| load_response(plant, n, ks, f);
    let x_m = if (l.x0_freq_hz - swim.freq_hz).abs() < 1e-9 {
        driven(wave + push, at(l.x0_freq_hz)).norm()
    } else {
        driven(wave, at(l.x0_freq_hz)).norm() + driven(push, at(swim.freq_hz)).norm()
    };
    l.x0_mm.abs() + 1e3 * x_m
}

/// How one link moves in [`tail_swing`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// A spring, free on the chain.
    Spring(RestWave),
    /// Moved along `amp_m sin(2 pi freq_hz t - lag_rad)` whatever it takes (a swimming
    /// position link; a still or locked link has no amplitude).
    Prescribed {
        /// Amplitude, m.
        amp_m: f64,
        /// Frequency, Hz.
        freq_hz: f64,
        /// Lag, rad.
        lag_rad: f64,
    },
}

impl Motion {
    /// A link that does not move.
    pub const STILL: Self = Self::Prescribed {
        amp_m: 0.0,
        freq_hz: 0.0,
        lag_rad: 0.0,
    };

    /// Its drive at `f_hz` as a phasor against `sin(2 pi f t)`, m: a spring's rest wave or the
    /// prescribed path, zero at any other frequency.
    fn drive_at(&self, f_hz: f64) -> Complex64 {
        let (amp_m, f, lag) = match *self {
            Self::Spring(w) => (w.x0_amp_mm * 1e-3, w.x0_freq_hz, w.lag_rad),
            Self::Prescribed {
                amp_m,
                freq_hz,
                lag_rad,
            } => (amp_m, freq_hz, lag_rad),
        };
        if amp_m != 0.0 && f > 0.0 && (f - f_hz).abs() < 1e-9 {
            Complex64::from_polar(amp_m, -lag)
        } else {
            Complex64::new(0.0, 0.0)
        }
    }
}

/// Every spring's rod swing on the chain in steady state, mm (0 for the other links): the
/// springs `-Ks (x - x0(t)) - b x'` held exactly and free on the piston-space mass matrix
/// ([`PlantParams::piston_mass`], tail straight), the other links moving as prescribed, the
/// load `Mp x'' = F`. Each drive frequency is solved apart and the amplitudes added (phasors
/// within one frequency), plus each spring's offset. Infinite where nothing bounds the motion.
/// One spring beside prescribed links is [`spring_swing_beside`].
pub fn tail_swing(plant: &PlantParams, motions: &[Motion; N_LINKS]) -> [f64; N_LINKS] {
    let mp = plant.piston_mass();
    let mut out = [0.0; N_LINKS];
    let freqs = motions.map(|m| match m {
        Motion::Spring(w) => w.x0_freq_hz,
        Motion::Prescribed { freq_hz, .. } => freq_hz,
    });
    for (k, &f) in freqs.iter().enumerate() {
        // each distinct frequency once
        if f.is_nan() || f <= 0.0 || freqs[..k].iter().any(|&g| (g - f).abs() < 1e-9) {
            continue;
        }
        let x = response_at(plant, &mp, motions, f);
        for (o, (m, xn)) in out.iter_mut().zip(motions.iter().zip(x.iter())) {
            if matches!(m, Motion::Spring(_)) {
                *o += 1e3 * xn.norm();
            }
        }
    }
    for (o, m) in out.iter_mut().zip(motions) {
        if let Motion::Spring(w) = m {
            *o += w.x0_mm.abs();
        }
    }
    out
}

/// Every link's displacement phasor at `f_hz`, m: a spring's row is its equation of motion,
/// `(Ks + j w b) X_n - w^2 (Mp X)_n = Ks X0_n`, a prescribed link's row its path.
fn response_at(
    plant: &PlantParams,
    mp: &Matrix4<f64>,
    motions: &[Motion; N_LINKS],
    f_hz: f64,
) -> Vector4<Complex64> {
    let w = std::f64::consts::TAU * f_hz;
    let mut a = Matrix4::<Complex64>::zeros();
    let mut rhs = Vector4::<Complex64>::zeros();
    for (n, m) in motions.iter().enumerate() {
        match m {
            Motion::Spring(rw) => {
                for j in 0..N_LINKS {
                    a[(n, j)] = Complex64::new(-w * w * mp[(n, j)], 0.0);
                }
                let b = plant.links[n].load_viscous_n_s_per_m;
                a[(n, n)] += Complex64::new(rw.ks_n_per_m.max(0.0), w * b);
                rhs[n] = m.drive_at(f_hz) * rw.ks_n_per_m;
            }
            Motion::Prescribed { .. } => {
                a[(n, n)] = Complex64::new(1.0, 0.0);
                rhs[n] = m.drive_at(f_hz);
            }
        }
    }
    match a.try_inverse() {
        Some(inv) => inv * rhs,
        // nothing bounds some motion: every link is unbounded when anything drives the tail
        None if rhs.iter().any(|r| r.norm() != 0.0) => {
            Vector4::repeat(Complex64::new(f64::INFINITY, 0.0))
        }
        None => rhs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::presets;

    #[test]
    fn the_swing_prediction_follows_the_offline_simulator() {
        // finsim run --controller arc, the rod's half peak-to-peak from 10 s: link 3 at 1.0 /
        // 1.5 Hz 9.80 / 5.12 mm, link 2 (Ks 25239 N/m, 5 mm at 1.0 Hz) 12.82 mm, link 1 (Ks
        // 46966 N/m, 7.93 mm at 1.0 Hz) 6.58 mm, link 4 (Ks 11421 N/m, 3.26 mm at 1.5 Hz) 5.56 mm
        let p = presets::vcuuv();
        for (n, ks, amp, f, sim) in [
            (2, 20000.0, 4.14, 1.0, 9.80),
            (2, 20000.0, 4.14, 1.5, 5.12),
            (1, 25239.0, 5.0, 1.0, 12.82),
            (0, 46966.0, 7.93, 1.0, 6.58),
            (3, 11421.0, 3.26, 1.5, 5.56),
        ] {
            let (swing, _) = spring_swing(&p, n, ks, 0.0, amp, f);
            assert!(
                (swing / sim - 1.0).abs() < 0.2,
                "link {}: {swing} vs {sim}",
                n + 1
            );
        }
        // no spring, no swing; an offset adds
        assert_eq!(spring_swing(&p, 2, 0.0, 1.0, 4.0, 1.0).0, 1.0);
        let (at_rest, fn_hz) = spring_swing(&p, 2, 20000.0, 0.0, 4.0, 0.0);
        assert!((at_rest - 4.0).abs() < 1e-12, "{at_rest}");
        assert!((fn_hz - 1.22).abs() < 0.01, "{fn_hz}");
    }

    fn wave(ks: f64, amp_mm: f64, f: f64, lag: f64) -> RestWave {
        RestWave {
            ks_n_per_m: ks,
            x0_mm: 0.0,
            x0_amp_mm: amp_mm,
            x0_freq_hz: f,
            lag_rad: lag,
        }
    }

    #[test]
    fn one_spring_on_the_chain_is_the_single_link_prediction() {
        // link 3 a spring, links 1, 2, 4 swimming the example's wave: the joint solve is the
        // per-link one, push and all
        let p = presets::vcuuv();
        let swim = SwimParams {
            freq_hz: 1.0,
            amp_deg: [4.0, 6.0, 0.0, 12.0],
            phase_deg: [0.0, 45.0, 90.0, 135.0],
        };
        for ks in [20000.0, 50000.0, 100000.0] {
            let rw = wave(ks, 4.14, 1.0, 0.3);
            let m: [Motion; N_LINKS] = std::array::from_fn(|j| {
                if j == 2 {
                    Motion::Spring(rw)
                } else {
                    Motion::Prescribed {
                        amp_m: swim.amp_deg[j].to_radians() / p.links[j].ka_rad_per_m,
                        freq_hz: 1.0,
                        lag_rad: swim.phase_deg[j].to_radians(),
                    }
                }
            });
            let joint = tail_swing(&p, &m)[2];
            let single = spring_swing_beside(&p, 2, &rw, &swim, 0b1011);
            assert!(
                (joint / single - 1.0).abs() < 1e-9,
                "{ks}: {joint} vs {single}"
            );
            // others still: the still prediction
            let mut still = [Motion::STILL; N_LINKS];
            still[2] = Motion::Spring(rw);
            let alone = spring_swing(&p, 2, ks, 0.0, 4.14, 1.0).0;
            assert!((tail_swing(&p, &still)[2] / alone - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn springs_free_on_the_chain_share_their_motion() {
        // two springs side by side: each one's swing with the other free differs from the
        // swing with the other held, and a stiff enough pair follows its rest waves
        let p = presets::vcuuv();
        let mut m = [Motion::STILL; N_LINKS];
        m[2] = Motion::Spring(wave(30000.0, 4.0, 1.0, 0.0));
        m[3] = Motion::Spring(wave(7000.0, 4.9, 1.0, 0.8));
        let both = tail_swing(&p, &m);
        let mut held = m;
        held[3] = Motion::STILL;
        assert!(
            (both[2] - tail_swing(&p, &held)[2]).abs() > 1e-3,
            "{both:?}"
        );
        assert_eq!(both[0], 0.0);
        let stiff = [
            Motion::STILL,
            Motion::STILL,
            Motion::Spring(wave(1.0e9, 4.0, 1.0, 0.0)),
            Motion::Spring(wave(1.0e9, 4.9, 1.0, 0.8)),
        ];
        let s = tail_swing(&p, &stiff);
        assert!(
            (s[2] - 4.0).abs() < 1e-3 && (s[3] - 4.9).abs() < 1e-3,
            "{s:?}"
        );
    }
}
