//! Stability of the four links' loops together on the tail chain: the plant of eq. 2.16 per
//! link, linearised about rest past the valve's overlap (the flow gain
//! `Kt sqrt(Ps) / (1 - overlap)`, no flow-pressure damping at null, no Coulomb friction: the
//! least damped case), coupled through the chain's piston-space inverse mass matrix
//! (thesis 2.4, the tail straight), with each link's loop closed:
//! - a PID on the position error to the valve (position mode with `position_hz = 0`, and the
//!   identification experiment's hold), behind one period's lag and the spool's dynamics;
//! - a force loop on a linear force reference `F_ref = -k x - d v_f + ki int(-x)` (position
//!   mode over `arc`: its `kp, kd, ki`; a spring: `Ks`; force mode: nothing), the rod force
//!   following its reference behind one period's lag (`arc` previews the reference and feeds
//!   its rate forward, so its own poles act on model error, not on the reference) and the
//!   velocity through the estimator's low-pass;
//! - a closed valve (off, faulted): the cylinder locked by its oil.
//!
//! The closed loop's eigenvalues give every mode's frequency and damping; a link's gain
//! margin is the factor on its loop's gains (the others as they are) at which the least
//! damped mode first crosses into the right half-plane. Constant references and the swim's
//! feedforward do not change these. Off the real-time path (allocates).

use nalgebra::{DMatrix, Matrix4};

use super::design::spool_mode;
use super::pid::PidParams;
use crate::model::PlantParams;
use crate::model::N_LINKS;

/// One link's loop, as the analysis sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Loop {
    /// Valve closed.
    Locked,
    /// The PID to the valve.
    Valve(PidParams),
    /// A force loop on `F_ref = -k x - d v_f + ki int(-x)`.
    Force {
        /// Stiffness, N/m.
        k: f64,
        /// Damping on the filtered velocity, N s/m.
        d: f64,
        /// Integral gain, N/(m s).
        ki: f64,
        /// The velocity estimate's low-pass, Hz.
        velocity_hz: f64,
        /// Time constant of the force loop's lag, s.
        lag_s: f64,
    },
}

impl Loop {
    /// The same loop with its feedback gains times `g`.
    fn scaled(self, g: f64) -> Self {
        match self {
            Self::Locked => Self::Locked,
            Self::Valve(p) => Self::Valve(PidParams {
                kp: g * p.kp,
                ki: g * p.ki,
                kd: g * p.kd,
                ..p
            }),
            Self::Force {
                k,
                d,
                ki,
                velocity_hz,
                lag_s,
            } => Self::Force {
                k: g * k,
                d: g * d,
                ki: g * ki,
                velocity_hz,
                lag_s,
            },
        }
    }

    /// Whether there is a gain to scale.
    fn has_gain(&self) -> bool {
        match self {
            Self::Locked => false,
            Self::Valve(p) => p.kp > 0.0 || p.ki > 0.0,
            Self::Force { k, d, ki, .. } => *k > 0.0 || *d > 0.0 || *ki > 0.0,
        }
    }
}

/// A mode of the closed loop.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Mode {
    /// Frequency, Hz.
    pub hz: f64,
    /// Damping ratio (negative: growing).
    pub damping: f64,
    /// Real part, 1/s.
    pub sigma: f64,
}

/// The chain's margins.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChainMargins {
    /// The least damped mode under 50 Hz (neutral ones left out).
    pub least_damped: Mode,
    /// Whether every mode decays.
    pub stable: bool,
    /// Per link, the factor on its loop's gains at which the chain, stable as it is, first
    /// goes unstable (`None`: no gain, stable to [`GAIN_SCAN`], or the chain unstable).
    pub gain_margin: [Option<f64>; N_LINKS],
    /// Per link, the same with the other links' valves closed: below 1, the loop is
    /// unstable by itself (`None`: no gain, or stable to [`GAIN_SCAN`]).
    pub alone: [Option<f64>; N_LINKS],
}

/// Real parts within this of zero are neutral (a piston free to drift: a closed valve's
/// leakage, a force loop without stiffness), not growth, 1/s: a time constant of hours, well
/// above the eigenvalues' rounding on a matrix whose entries span 1e-10 to 1e10.
pub const NEUTRAL: f64 = 1.0e-4;

/// Factors scanned for a gain margin.
pub const GAIN_SCAN: (f64, f64) = (0.01, 100.0);

/// Margins of `loops` on `plant` at period `dt`.
pub fn margins(plant: &PlantParams, loops: &[Loop; N_LINKS], dt: f64) -> ChainMargins {
    let modes = closed_loop_modes(plant, loops, dt);
    let stable = modes.iter().all(|m| m.sigma < NEUTRAL);
    let least_damped = modes
        .iter()
        .filter(|m| m.hz < 50.0 && m.sigma.abs() >= NEUTRAL)
        .copied()
        .min_by(|a, b| a.damping.total_cmp(&b.damping))
        .unwrap_or(Mode {
            hz: 0.0,
            damping: 1.0,
            sigma: f64::NEG_INFINITY,
        });
    let with_others = std::array::from_fn(|n| {
        if stable {
            gain_margin(plant, loops, n, dt)
        } else {
            None
        }
    });
    let alone = std::array::from_fn(|n| {
        let mut l = [Loop::Locked; N_LINKS];
        l[n] = loops[n];
        gain_margin(plant, &l, n, dt)
    });
    ChainMargins {
        least_damped,
        stable,
        gain_margin: with_others,
        alone,
    }
}

/// Largest real part of the closed loop's eigenvalues, 1/s.
fn growth(plant: &PlantParams, loops: &[Loop; N_LINKS], dt: f64) -> f64 {
    closed_loop_modes(plant, loops, dt)
        .iter()
        .map(|m| m.sigma)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The factor on link `n`'s gains where the chain crosses into instability, by bisection
/// on its logarithm.
fn gain_margin(plant: &PlantParams, loops: &[Loop; N_LINKS], n: usize, dt: f64) -> Option<f64> {
    if !loops[n].has_gain() {
        return None;
    }
    let unstable = |g: f64| {
        let mut l = *loops;
        l[n] = loops[n].scaled(g);
        growth(plant, &l, dt) >= NEUTRAL
    };
    let (lo, hi) = if unstable(1.0) {
        (GAIN_SCAN.0, 1.0)
    } else if unstable(GAIN_SCAN.1) {
        (1.0, GAIN_SCAN.1)
    } else {
        return None;
    };
    if unstable(lo) {
        return Some(lo);
    }
    let (mut a, mut b) = (lo.ln(), hi.ln());
    for _ in 0..40 {
        let m = 0.5 * (a + b);
        if unstable(m.exp()) {
            b = m;
        } else {
            a = m;
        }
    }
    Some((0.5 * (a + b)).exp())
}

/// Piston accelerations per net piston force: `Ka^-1 M^-1 D` on the chain, tail straight.
fn inverse_mass(plant: &PlantParams) -> Matrix4<f64> {
    plant
        .piston_mass()
        .try_inverse()
        .unwrap_or_else(Matrix4::zeros)
}

/// The closed loop's modes.
fn closed_loop_modes(plant: &PlantParams, loops: &[Loop; N_LINKS], dt: f64) -> Vec<Mode> {
    let a = system_matrix(plant, loops, dt);
    if !a.iter().all(|v| v.is_finite()) {
        // a model that is not finite is not shown stable
        return vec![Mode {
            hz: 0.0,
            damping: -1.0,
            sigma: f64::INFINITY,
        }];
    }
    balanced(a)
        .complex_eigenvalues()
        .iter()
        .filter(|l| l.im >= 0.0)
        .map(|l| {
            let w = l.norm();
            Mode {
                hz: l.im / std::f64::consts::TAU,
                damping: if w > 0.0 { -l.re / w } else { 1.0 },
                sigma: l.re,
            }
        })
        .collect()
}

/// `a` balanced (Parlett and Reinsch): a diagonal similarity `D^-1 A D`, in powers of two so
/// that it rounds nothing, that brings each row's and column's off-diagonal norms together.
/// The states mix metres, pascals and newtons, so the raw matrix spans some twenty orders of
/// magnitude and its eigenvalues move with the rounding of its entries; balanced, they are
/// the same eigenvalues, computed to the matrix's precision.
fn balanced(mut a: DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    for _ in 0..100 {
        let mut converged = true;
        for i in 0..n {
            let (mut c, mut r) = (0.0, 0.0);
            for j in (0..n).filter(|&j| j != i) {
                c += a[(j, i)].abs();
                r += a[(i, j)].abs();
            }
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let (mut f, s) = (1.0, c + r);
            let (mut cc, mut rr) = (c, r);
            while cc < rr / 2.0 {
                cc *= 2.0;
                rr /= 2.0;
                f *= 2.0;
            }
            while cc >= rr * 2.0 {
                cc /= 2.0;
                rr *= 2.0;
                f /= 2.0;
            }
            if (cc + rr) < 0.95 * s {
                converged = false;
                for j in 0..n {
                    a[(i, j)] /= f;
                    a[(j, i)] *= f;
                }
            }
        }
        if converged {
            break;
        }
    }
    a
}

/// The linearised closed loop `y' = A y`: positions and velocities first (`x_n` at `2n`,
/// `v_n` at `2n + 1`), then each link's own states.
fn system_matrix(plant: &PlantParams, loops: &[Loop; N_LINKS], dt: f64) -> DMatrix<f64> {
    let extra = |l: &Loop| match l {
        Loop::Locked => 3,
        Loop::Valve(_) => 5,
        Loop::Force { .. } => 3,
    };
    let size = 2 * N_LINKS + loops.iter().map(extra).sum::<usize>();
    let mut a = DMatrix::zeros(size, size);
    let minv = inverse_mass(plant);
    // rows of the net force on each piston: (state, coefficient)
    let mut force: Vec<Vec<(usize, f64)>> = vec![Vec::new(); N_LINKS];
    let mut next = 2 * N_LINKS;
    for (n, l) in loops.iter().enumerate() {
        a[(2 * n, 2 * n + 1)] = 1.0;
        let link = &plant.links[n];
        force[n].push((2 * n + 1, -link.load_viscous_n_s_per_m));
        let at = next;
        next += extra(l);
        match *l {
            Loop::Locked => hydraulics(&mut a, &mut force[n], plant, n, at, None, dt),
            Loop::Valve(p) => hydraulics(&mut a, &mut force[n], plant, n, at, Some(p), dt),
            Loop::Force {
                k,
                d,
                ki,
                velocity_hz,
                lag_s,
            } => {
                // states: the rod force, filtered velocity, integral
                let w = 1.0 / lag_s;
                let (vf, int) = (at + 1, at + 2);
                a[(at, 2 * n)] = -w * k;
                a[(at, vf)] = -w * d;
                a[(at, int)] = w * ki;
                a[(at, at)] = -w;
                let wv = std::f64::consts::TAU * velocity_hz;
                a[(vf, 2 * n + 1)] = wv;
                a[(vf, vf)] = -wv;
                // without an integral gain the state stays apart (no spurious double zero)
                if ki != 0.0 {
                    a[(int, 2 * n)] = -1.0;
                }
                force[n].push((at, 1.0));
            }
        }
    }
    for i in 0..N_LINKS {
        for (j, row) in force.iter().enumerate() {
            for &(s, c) in row {
                a[(2 * i + 1, s)] += minv[(i, j)] * c;
            }
        }
    }
    a
}

/// A valve-driven link's states at `at`: load pressure, spool and its rate, the command's
/// one-period lag and (with a PID) the integral; its rod force goes to `force`.
fn hydraulics(
    a: &mut DMatrix<f64>,
    force: &mut Vec<(usize, f64)>,
    plant: &PlantParams,
    n: usize,
    at: usize,
    pid: Option<PidParams>,
    dt: f64,
) {
    let l = &plant.links[n];
    let (p, s, sd) = (at, at + 1, at + 2);
    let kc = l.valve.kt * plant.hpu.nominal_pa().sqrt() / (1.0 - l.valve.dead_zone);
    let kh = 4.0 * l.bulk_modulus_pa / l.volume_m3;
    a[(p, s)] = kh * kc;
    a[(p, 2 * n + 1)] = -kh * l.area_m2;
    a[(p, p)] = -kh * l.leakage_m3_s_per_pa;
    force.push((p, l.area_m2));
    force.push((2 * n + 1, -l.seal_viscous_n_s_per_m));
    let (wn, z) = spool_mode(l.valve.dynamics);
    let wn = std::f64::consts::TAU * wn;
    a[(s, sd)] = 1.0;
    a[(sd, s)] = -wn * wn;
    a[(sd, sd)] = -2.0 * z * wn;
    let Some(pid) = pid else { return };
    // the command reaches the spool one period late (a first-order lag of `dt`)
    let (lag, int) = (at + 3, at + 4);
    a[(sd, lag)] = wn * wn;
    a[(lag, lag)] = -1.0 / dt;
    a[(lag, 2 * n)] = -pid.kp / dt;
    a[(lag, int)] = pid.ki / dt;
    if pid.ki != 0.0 {
        a[(int, 2 * n)] = -1.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::design::position_gains;
    use crate::model::presets;
    use crate::model::LoadParams;

    fn locked() -> [Loop; N_LINKS] {
        [Loop::Locked; N_LINKS]
    }

    #[test]
    fn a_locked_tail_rings_at_its_hydraulic_modes_and_decays() {
        let m = margins(&presets::vcuuv(), &locked(), 0.0025);
        assert!(m.stable, "{m:?}");
        assert!(
            m.least_damped.hz > 1.0 && m.least_damped.damping > 0.0,
            "{m:?}"
        );
        assert_eq!(m.gain_margin, [None; N_LINKS]);
        assert_eq!(m.alone, [None; N_LINKS]);
    }

    #[test]
    fn a_single_mass_on_a_stiff_force_loop_has_the_loops_damping() {
        let mut p = presets::vcuuv();
        p.load = LoadParams::Independent {
            meff_kg: [100.0; N_LINKS],
        };
        for l in &mut p.links {
            l.load_viscous_n_s_per_m = 0.0;
        }
        let w = std::f64::consts::TAU * 2.0;
        let mut loops = locked();
        loops[0] = Loop::Force {
            k: 100.0 * w * w,
            d: 2.0 * 0.5 * 100.0 * w,
            ki: 0.0,
            velocity_hz: 1000.0,
            lag_s: 1.0e-4,
        };
        let modes = closed_loop_modes(&p, &loops, 0.0025);
        let near = modes
            .iter()
            .find(|m| (m.hz - 2.0 * (1.0f64 - 0.25).sqrt()).abs() < 0.05)
            .unwrap_or_else(|| panic!("{modes:?}"));
        assert!((near.damping - 0.5).abs() < 0.02, "{near:?}");
    }

    #[test]
    fn the_pid_at_its_crossover_is_unstable_past_the_overlap_on_the_chain() {
        let p = presets::vcuuv();
        let loops = std::array::from_fn(|n| Loop::Valve(position_gains(&p, n)));
        let m = margins(&p, &loops, 0.0025);
        assert!(!m.stable, "{m:?}");
        assert!(m.least_damped.hz > 1.5 && m.least_damped.hz < 10.0, "{m:?}");
        assert_eq!(m.gain_margin, [None; N_LINKS]);
        // links 1 and 4 by themselves too (their neighbours' valves closed); link 2 only
        // with the chain's coupling
        for n in [0, 3] {
            assert!(m.alone[n].is_some_and(|g| g < 1.0), "link {}: {m:?}", n + 1);
        }
        assert!(m.alone[1].is_some_and(|g| g > 1.0), "{m:?}");
    }

    #[test]
    fn the_modes_do_not_move_with_the_rounding_of_the_model() {
        // the states span metres to pascals: unbalanced, a last-bit change of the masses
        // moved the PID's least damped mode by 0.04 Hz and a margin alone by a factor of two
        let p = presets::vcuuv();
        let loops = std::array::from_fn(|n| Loop::Valve(position_gains(&p, n)));
        let mut q = p.clone();
        if let LoadParams::Chain { chain } = &mut q.load {
            for l in &mut chain.links {
                l.mass_kg *= 1.0 + 1.0e-13;
            }
        }
        let (a, b) = (margins(&p, &loops, 0.0025), margins(&q, &loops, 0.0025));
        let close = |x: f64, y: f64| (x / y - 1.0).abs() < 1.0e-6;
        assert!(close(a.least_damped.hz, b.least_damped.hz), "{a:?}\n{b:?}");
        for n in 0..N_LINKS {
            match (a.alone[n], b.alone[n]) {
                (Some(x), Some(y)) => assert!(close(x, y), "link {}: {x} {y}", n + 1),
                (x, y) => assert_eq!(x, y),
            }
        }
    }
}
