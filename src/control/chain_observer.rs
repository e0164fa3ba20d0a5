//! One load observer for the whole tail (the coupling item; the thesis's "poor when
//! neighbour links move"): a steady-state Kalman filter on the four links together,
//! `z = [x_1..4, v_1..4, d_1..4]`, fed by all four load cells and all four DVRTs.
//!
//! Its model is the chain's `M(theta) theta'' + c(theta, theta') = tau` (thesis 2.4, Table
//! 2.3, [`crate::model::chain`]) with `theta_j = Ka_j x_j` and `tau_j = d_j (F_j - b_j v_j)`:
//! the load cells measure the whole force the actuators put on the chain (seal friction and
//! end stops included), so the four measured forces give every link's acceleration,
//! `x'' = Ka^-1 M^-1 (D (F - B v) - c)`. The filter's gains are designed on the tail straight
//! (`G = Ka^-1 M0^-1 D`, time-invariant); each sample the configuration's and the
//! velocities' share (`M(theta)` at the measured angles, `c` at the estimated velocities) is
//! added as an input through `G`, so the prediction is the whole chain's. Each `d_n` is a
//! random walk acceleration-force on link `n` alone (`v_n' += d_n / m_n`, as in
//! [`super::observer`]): what the chain model does not hold (the water's forces beyond added
//! mass and drag). It replaces the per-link observers' guess, from each neighbour's own
//! observer one sample old, of the force the neighbours' accelerations put on a link.
//!
//! Exact zero-order hold, Van Loan's process noise and the discrete Riccati solution are
//! computed in [`ChainObserverParams::new`]; a step is a 12-state update, the chain's
//! `M(theta)` and `c`, and a 4x4 Cholesky solve: fixed-size, no allocation.

use nalgebra::{Matrix4, SMatrix, SVector, Vector4};

use super::linalg::expm;
use super::model::LinkModel;
use super::observer::{LoadEstimate, MAX_COAST};
use crate::model::chain::TailChain;
use crate::model::plant::LoadParams;
use crate::model::{PlantParams, N_LINKS};

/// States: position, velocity and load force of each link.
const NZ: usize = 3 * N_LINKS;
/// `NZ` plus the four force inputs (the zero-order hold's augmented matrix).
const NA: usize = NZ + N_LINKS;
/// Twice `NZ` (Van Loan's matrix).
const NV: usize = 2 * NZ;

/// The discretised observer of the four links.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainObserverParams {
    ad: SMatrix<f64, NZ, NZ>,
    bd: SMatrix<f64, NZ, N_LINKS>,
    l: SMatrix<f64, NZ, N_LINKS>,
    /// `Ka^-1 M0^-1 D`, the straight tail's force-to-acceleration map, 1/kg.
    g: Matrix4<f64>,
    g_inv: Matrix4<f64>,
    /// Each load's viscous drag, N s/m.
    b: Vector4<f64>,
    /// The load forces' accelerations, 1/kg: each link's effective mass's inverse on the
    /// diagonal (a force on link `n` alone), or `G` (external forces at the rods).
    gd: Matrix4<f64>,
    chain: TailChain,
    ka: Vector4<f64>,
    crank: Vector4<f64>,
}

/// Its state, the last force readings and the last configuration input.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChainObserverState {
    started: bool,
    z: SVector<f64, NZ>,
    fm_prev: Vector4<f64>,
    df: Vector4<f64>,
}

impl ChainObserverParams {
    /// For the plant's chain (`None` for an independent load, where nothing couples, or a
    /// chain whose mass matrix cannot be inverted), each link's `arc` model (its effective
    /// mass, drag and position noise), a random-walk intensity `qd` (N^2/s) on each link's
    /// load force and the period `t`.
    pub fn new(
        plant: &PlantParams,
        models: &[LinkModel; N_LINKS],
        qd: f64,
        t: f64,
    ) -> Option<Self> {
        Self::build(plant, models, qd, t, Loads::OnEachLink)
    }

    /// The same observer with each `d_n` a force along rod `n` that reaches the chain as
    /// the rods' forces do (through `G`): an estimate of the external forces at the rods
    /// ([`super::contact`]).
    pub fn external(
        plant: &PlantParams,
        models: &[LinkModel; N_LINKS],
        qd: f64,
        t: f64,
    ) -> Option<Self> {
        Self::build(plant, models, qd, t, Loads::AtTheRods)
    }

    fn build(
        plant: &PlantParams,
        models: &[LinkModel; N_LINKS],
        qd: f64,
        t: f64,
        loads: Loads,
    ) -> Option<Self> {
        let LoadParams::Chain { chain } = &plant.load else {
            return None;
        };
        let z4 = Vector4::zeros();
        let (m0, _) = chain.dynamics(&z4, &z4);
        let ka = Vector4::from_fn(|n, _| plant.links[n].ka_rad_per_m);
        let crank = Vector4::from_fn(|n, _| plant.links[n].crank_m);
        let b = Vector4::from_fn(|n, _| models[n].viscous_n_s_per_m);
        let m_inv = Vector4::from_fn(|n, _| 1.0 / models[n].meff_kg);
        let g = Matrix4::from_diagonal(&ka.map(|k| 1.0 / k))
            * m0.try_inverse()?
            * Matrix4::from_diagonal(&crank);
        let g_inv = g.try_inverse()?;
        let gd = match loads {
            Loads::OnEachLink => Matrix4::from_diagonal(&m_inv),
            Loads::AtTheRods => g,
        };
        let ac = continuous(&g, &b, &gd);
        let mut aug = SMatrix::<f64, NA, NA>::zeros();
        aug.fixed_view_mut::<NZ, NZ>(0, 0).copy_from(&ac);
        aug.fixed_view_mut::<N_LINKS, N_LINKS>(N_LINKS, NZ)
            .copy_from(&g);
        let e = expm(aug * t);
        let ad: SMatrix<f64, NZ, NZ> = e.fixed_view::<NZ, NZ>(0, 0).into();
        let bd: SMatrix<f64, NZ, N_LINKS> = e.fixed_view::<NZ, N_LINKS>(0, NZ).into();
        let q = van_loan(&ac, qd, t);
        let r = Matrix4::from_diagonal(&Vector4::from_fn(|n, _| {
            let md = &models[n];
            (md.position_noise_m.powi(2) + md.position_lsb_m.powi(2) / 12.0).max(1e-14)
        }));
        let l = riccati_gain(&ad, &q, &r)?;
        let params = Self {
            ad,
            bd,
            l,
            g,
            g_inv,
            b,
            gd,
            chain: *chain,
            ka,
            crank,
        };
        params.is_finite().then_some(params)
    }

    /// Every gain finite.
    fn is_finite(&self) -> bool {
        self.ad
            .iter()
            .chain(self.bd.iter())
            .chain(self.l.iter())
            .chain(self.g_inv.iter())
            .all(|v| v.is_finite())
    }

    /// One sample: the four force and position readings, `gap` periods skipped since the last
    /// call (0 on time; the force input is interpolated across them, at most [`MAX_COAST`]).
    /// The first call starts at rest on the readings; a sample with a reading that is not
    /// finite leaves the state as it was.
    #[inline]
    pub fn step(
        &self,
        st: &mut ChainObserverState,
        fm: &[f64; N_LINKS],
        xm: &[f64; N_LINKS],
        gap: u32,
    ) -> [LoadEstimate; N_LINKS] {
        let f = Vector4::from(*fm);
        let x = Vector4::from(*xm);
        let readable = f.iter().chain(x.iter()).all(|v| v.is_finite());
        if !readable {
            // a reading that is not a number is never taken in: the estimate holds
        } else if !st.started {
            let mut z = SVector::<f64, NZ>::zeros();
            z.fixed_rows_mut::<N_LINKS>(0).copy_from(&x);
            *st = ChainObserverState {
                started: true,
                z,
                fm_prev: f,
                df: Vector4::zeros(),
            };
        } else {
            let v: Vector4<f64> = st.z.fixed_rows::<N_LINKS>(N_LINKS).into();
            st.df = self.configuration_input(&((f + st.fm_prev) * 0.5), &x, &v);
            let mut z = st.z;
            let n = f64::from(gap.min(MAX_COAST) + 1);
            let force_at = |i: f64| st.fm_prev + (f - st.fm_prev) * (i / n);
            for i in 0..=gap.min(MAX_COAST) {
                let i = f64::from(i);
                z = self.ad * z + self.bd * ((force_at(i) + force_at(i + 1.0)) * 0.5 + st.df);
            }
            let innov = x - z.fixed_rows::<N_LINKS>(0);
            st.z = z + self.l * innov;
            st.fm_prev = f;
        }
        let z = &st.z;
        let v: Vector4<f64> = z.fixed_rows::<N_LINKS>(N_LINKS).into();
        let d: Vector4<f64> = z.fixed_rows::<N_LINKS>(2 * N_LINKS).into();
        let fa = if readable { f } else { st.fm_prev };
        let acc = self.g * (fa - self.b.component_mul(&v) + st.df) + self.gd * d;
        let ok = acc.iter().chain(z.iter()).all(|a| a.is_finite());
        std::array::from_fn(|n| LoadEstimate {
            x: z[n],
            v: v[n],
            d: d[n],
            acc: if ok { acc[n] } else { 0.0 },
        })
    }

    /// The force, through the straight tail's `G`, that makes the prediction the chain's at
    /// the measured angles and estimated velocities: `G^-1 (a(theta, omega) - G (F - B v))`.
    fn configuration_input(
        &self,
        fbar: &Vector4<f64>,
        xm: &Vector4<f64>,
        v: &Vector4<f64>,
    ) -> Vector4<f64> {
        let theta = self.ka.component_mul(xm);
        let omega = self.ka.component_mul(v);
        let (m, c) = self.chain.dynamics(&theta, &omega);
        let net = fbar - self.b.component_mul(v);
        let tau = self.crank.component_mul(&net);
        match m.cholesky() {
            Some(ch) => {
                let a = ch.solve(&(tau - c)).component_div(&self.ka);
                let df = self.g_inv * (a - self.g * net);
                if df.iter().all(|v| v.is_finite()) {
                    df
                } else {
                    Vector4::zeros()
                }
            }
            None => Vector4::zeros(),
        }
    }
}

/// How the load forces `d` reach the links.
#[derive(Debug, Clone, Copy)]
enum Loads {
    /// Each on its own link, through its effective mass.
    OnEachLink,
    /// Along the rods, through the chain's `G`.
    AtTheRods,
}

/// The continuous model: `x' = v`, `v' = G (F - B v) + Gd d`, `d' = w`.
fn continuous(g: &Matrix4<f64>, b: &Vector4<f64>, gd: &Matrix4<f64>) -> SMatrix<f64, NZ, NZ> {
    let mut ac = SMatrix::<f64, NZ, NZ>::zeros();
    let gb = g * Matrix4::from_diagonal(b);
    for i in 0..N_LINKS {
        ac[(i, N_LINKS + i)] = 1.0;
        for j in 0..N_LINKS {
            ac[(N_LINKS + i, N_LINKS + j)] = -gb[(i, j)];
            ac[(N_LINKS + i, 2 * N_LINKS + j)] = gd[(i, j)];
        }
    }
    ac
}

/// Van Loan's discrete process noise for a random walk of intensity `qd` on each load force.
fn van_loan(ac: &SMatrix<f64, NZ, NZ>, qd: f64, t: f64) -> SMatrix<f64, NZ, NZ> {
    let mut vl = SMatrix::<f64, NV, NV>::zeros();
    vl.fixed_view_mut::<NZ, NZ>(0, 0).copy_from(&(-ac));
    for i in 0..N_LINKS {
        vl[(2 * N_LINKS + i, NZ + 2 * N_LINKS + i)] = qd;
    }
    vl.fixed_view_mut::<NZ, NZ>(NZ, NZ)
        .copy_from(&ac.transpose());
    let ev = expm(vl * t);
    let e22t: SMatrix<f64, NZ, NZ> = ev.fixed_view::<NZ, NZ>(NZ, NZ).transpose();
    let e12: SMatrix<f64, NZ, NZ> = ev.fixed_view::<NZ, NZ>(0, NZ).into();
    let q = e22t * e12;
    0.5 * (q + q.transpose())
}

/// The steady-state Kalman gain for position measurements with noise covariance `r`.
fn riccati_gain(
    ad: &SMatrix<f64, NZ, NZ>,
    q: &SMatrix<f64, NZ, NZ>,
    r: &Matrix4<f64>,
) -> Option<SMatrix<f64, NZ, N_LINKS>> {
    let mut p = SMatrix::<f64, NZ, NZ>::identity() * 1e-6;
    let mut l = SMatrix::<f64, NZ, N_LINKS>::zeros();
    for _ in 0..20_000 {
        let pp = ad * p * ad.transpose() + q;
        let ph: SMatrix<f64, NZ, N_LINKS> = pp.fixed_view::<NZ, N_LINKS>(0, 0).into();
        let s: Matrix4<f64> = pp.fixed_view::<N_LINKS, N_LINKS>(0, 0) + r;
        let ln = ph * s.try_inverse()?;
        let pn = pp - ln * ph.transpose();
        p = 0.5 * (pn + pn.transpose());
        let done = (ln - l).norm() <= 1e-13 * ln.norm().max(1e-30);
        l = ln;
        if done {
            return Some(l);
        }
    }
    Some(l)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::design::link_model;
    use crate::control::observer::ObserverParams;
    use crate::model::presets;
    use crate::model::sensors::Rng;

    /// The velocity error's RMS per link over 10 s of the vcuuv chain driven open loop by
    /// four valve sines (each link moving its neighbours), from the chain observer and from
    /// four per-link observers without the coupling.
    fn open_loop_errors() -> ([f64; N_LINKS], [f64; N_LINKS], [f64; N_LINKS]) {
        let p = presets::vcuuv();
        let models: [LinkModel; N_LINKS] = std::array::from_fn(|n| link_model(&p, n));
        let t = 0.0025;
        let chain = ChainObserverParams::new(&p, &models, 1e3, t).unwrap();
        let single: [ObserverParams; N_LINKS] =
            std::array::from_fn(|n| ObserverParams::new(&models[n], 1e4, t));
        let mut st = ChainObserverState::default();
        let mut sst = [Default::default(); N_LINKS];
        let mut ps = p.initial_state();
        let mut rng = Rng::new(1);
        let (mut ec, mut es, mut vr) = ([0.0; N_LINKS], [0.0; N_LINKS], [0.0; N_LINKS]);
        let steps = 4000;
        for k in 0..steps {
            let tk = k as f64 * t;
            let u: [f64; N_LINKS] = std::array::from_fn(|n| {
                0.06 * (std::f64::consts::TAU * (0.7 + 0.4 * n as f64) * tk).sin()
            });
            let m = p.measure(&ps, &mut rng);
            let e = chain.step(&mut st, &m.force_n, &m.position_m, 0);
            let s: [LoadEstimate; N_LINKS] = std::array::from_fn(|n| {
                single[n].step(&mut sst[n], m.force_n[n], m.position_m[n], 0.0, 0)
            });
            if k >= 800 {
                for n in 0..N_LINKS {
                    ec[n] += (e[n].v - ps.v(n)).powi(2);
                    es[n] += (s[n].v - ps.v(n)).powi(2);
                    vr[n] += ps.v(n).powi(2);
                }
            }
            p.step(&mut ps, &u, t);
        }
        let rms = |a: [f64; N_LINKS]| a.map(|s| (s / f64::from(steps - 800)).sqrt());
        (rms(ec), rms(es), rms(vr))
    }

    #[test]
    fn follows_the_coupled_chain_better_than_four_single_observers() {
        let (chain, single, v) = open_loop_errors();
        for n in 0..N_LINKS {
            assert!(v[n] > 2e-3, "link {} barely moves: {:e}", n + 1, v[n]);
            // within a tenth of the motion, and better than a link's own observer
            assert!(
                chain[n] < 0.1 * v[n],
                "link {}: {:e} of {:e}",
                n + 1,
                chain[n],
                v[n]
            );
            assert!(
                chain[n] < single[n],
                "link {}: {:e} vs {:e}",
                n + 1,
                chain[n],
                single[n]
            );
        }
    }

    #[test]
    fn an_independent_load_has_no_chain_observer() {
        let p = presets::thesis_matlab();
        let models = std::array::from_fn(|n| link_model(&p, n));
        assert!(ChainObserverParams::new(&p, &models, 1e3, 0.0025).is_none());
    }

    #[test]
    fn predicts_through_skipped_periods_and_stays_finite() {
        let p = presets::vcuuv();
        let models = std::array::from_fn(|n| link_model(&p, n));
        let ob = ChainObserverParams::new(&p, &models, 1e3, 0.0025).unwrap();
        let mut st = ChainObserverState::default();
        let x = [1e-3, -2e-3, 0.5e-3, 3e-3];
        let f = [10.0, -5.0, 2.0, 1.0];
        for k in 0..400 {
            let e = ob.step(&mut st, &f, &x, if k % 50 == 49 { 10 } else { 0 });
            assert!(e
                .iter()
                .all(|e| e.x.is_finite() && e.v.is_finite() && e.acc.is_finite()));
        }
        // a reading that is not finite is not taken in
        let before = st;
        let e = ob.step(&mut st, &[f64::NAN; N_LINKS], &x, 0);
        assert_eq!(st, before);
        assert!(e
            .iter()
            .all(|e| e.x.is_finite() && e.v.is_finite() && e.acc.is_finite()));
    }
}
