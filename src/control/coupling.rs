//! The coupling feedforward between the four links (the thesis's "poor when neighbour links
//! move"), in two forms.
//!
//! For the spring and force modes, the whole-chain observer ([`super::chain_observer`]): one
//! Kalman filter on all four links, fed by every load cell and DVRT, whose prediction is the
//! chain's `M(theta) theta'' + c = tau` (thesis 2.4, Table 2.3, [`crate::model::chain`]).
//! Its estimate of each link's load replaces that link's own observer's.
//!
//! For position mode over `arc`, the force the neighbours' accelerations put on a link: row
//! `n` of the chain with `theta_j = Ka_j x_j` and `tau_n = F_n d_n` reads, in piston
//! coordinates, `m_n x_n'' = F_n - sum_{j != n} (M_nj Ka_j / d_n) x_j''`, each `x_j''` from
//! link `j`'s own load observer ([`super::observer`], its random-walk force absorbing the
//! coupling it feels, so that the four observers form no loop), one sample old, `M` with the
//! tail straight. Position mode does not take the chain observer: its acceleration carries
//! the neighbours' load-cell noise (their forces through `M^-1`), which the position loop's
//! stiffness turns into valve noise (measured: the 1 Hz swim of all four links went from
//! 0.2-0.7 % to 15-44 % RMS position error), and the chain's inverse dynamics of the planned
//! motion ([`super::inverse`]) is position mode's coupling already.
//!
//! Fixed-size state, no allocation.

use super::arc::ArcTuning;
use super::chain_observer::{ChainObserverParams, ChainObserverState};
use super::design::link_model;
use super::model::LinkModel;
use super::observer::{LoadEstimate, ObserverParams, ObserverState};
use crate::model::plant::LoadParams;
use crate::model::{PlantParams, N_LINKS};

/// Coupling coefficients and the four load observers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CouplingParams {
    /// `c[n][j] = M_nj Ka_j / d_n`, kg; zero on the diagonal.
    pub c: [[f64; N_LINKS]; N_LINKS],
    obs: [ObserverParams; N_LINKS],
    chain: Option<ChainObserverParams>,
}

/// Observer states and the last accelerations.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CouplingState {
    obs: [ObserverState; N_LINKS],
    acc: [f64; N_LINKS],
    chain: ChainObserverState,
}

/// One sample's coupling, per link.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CouplingOut {
    /// The force the neighbours' accelerations put on the link over the sample just past, N
    /// (position mode's).
    pub force_n: [f64; N_LINKS],
    /// The whole-chain observer's estimate of each link's load (the spring and force modes');
    /// `None` on a load without a chain.
    pub load: Option<[LoadEstimate; N_LINKS]>,
}

impl CouplingState {
    /// Each link's acceleration estimate from the last sample, m/s^2.
    pub fn acc(&self) -> [f64; N_LINKS] {
        self.acc
    }
}

impl CouplingParams {
    /// From the plant description (its chain; an independent load has no coupling), each
    /// link's `arc` model, the per-link observers' random-walk intensity `qd`, the chain
    /// observer's `chain_qd` and the period `t`.
    pub fn new(
        plant: &PlantParams,
        models: &[LinkModel; N_LINKS],
        qd: f64,
        chain_qd: f64,
        t: f64,
    ) -> Self {
        let mut c = [[0.0; N_LINKS]; N_LINKS];
        if let LoadParams::Chain { chain } = &plant.load {
            let z = nalgebra::Vector4::zeros();
            let (m, _) = chain.dynamics(&z, &z);
            for (n, row) in c.iter_mut().enumerate() {
                for (j, cj) in row.iter_mut().enumerate() {
                    if j != n {
                        *cj = m[(n, j)] * plant.links[j].ka_rad_per_m / plant.links[n].crank_m;
                    }
                }
            }
        }
        Self {
            c,
            obs: std::array::from_fn(|n| ObserverParams::new(&models[n], qd, t)),
            chain: ChainObserverParams::new(plant, models, chain_qd, t),
        }
    }

    /// The daemon's and the simulator's: each link's `arc` model read off the plant
    /// description, the observers' random walks of [`ArcTuning::DESIGN`].
    pub fn for_plant(plant: &PlantParams, t: f64) -> Self {
        let models = std::array::from_fn(|n| link_model(plant, n));
        let tune = ArcTuning::DESIGN;
        Self::new(plant, &models, tune.kalman_qd, tune.chain_qd, t)
    }

    /// One sample: every link's force and position reading in, `gap` periods skipped since the
    /// last (0 on time); per link, the coupling force over the sample just past (from the
    /// accelerations one sample old) and the chain observer's estimate.
    #[inline]
    pub fn step(
        &self,
        st: &mut CouplingState,
        force_n: &[f64; N_LINKS],
        position_m: &[f64; N_LINKS],
        gap: u32,
    ) -> CouplingOut {
        let fc: [f64; N_LINKS] =
            std::array::from_fn(|n| -(0..N_LINKS).map(|j| self.c[n][j] * st.acc[j]).sum::<f64>());
        for n in 0..N_LINKS {
            // each observer's own random-walk force absorbs its coupling: no loop between them
            let e = self.obs[n].step(&mut st.obs[n], force_n[n], position_m[n], 0.0, gap);
            st.acc[n] = if e.acc.is_finite() { e.acc } else { 0.0 };
        }
        let load = self
            .chain
            .as_ref()
            .map(|c| c.step(&mut st.chain, force_n, position_m, gap));
        CouplingOut { force_n: fc, load }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::presets;

    #[test]
    fn the_chain_couples_neighbours_and_an_independent_load_does_not() {
        let p = presets::vcuuv();
        let models = std::array::from_fn(|n| link_model(&p, n));
        let c = CouplingParams::new(&p, &models, 1e4, 1e3, 0.0025);
        for n in 0..N_LINKS {
            assert_eq!(c.c[n][n], 0.0);
        }
        // link 3 feels link 4 and link 2
        assert!(c.c[2][3].abs() > 0.0 && c.c[2][1].abs() > 0.0);
        assert!(c.chain.is_some());
        let q = presets::thesis_matlab();
        let models = std::array::from_fn(|n| link_model(&q, n));
        let c = CouplingParams::new(&q, &models, 1e4, 1e3, 0.0025);
        assert!(c.c.iter().flatten().all(|&v| v == 0.0));
        assert!(c.chain.is_none());
    }
}
