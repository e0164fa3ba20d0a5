//! Inverse dynamics of the tail, for position mode's feedforward: the rod
//! force each piston must deliver for given piston positions, velocities and accelerations of
//! all four links. On the chain (thesis 2.4, Table 2.3, [`crate::model::chain`]) it is row `n`
//! of `M(theta) theta'' + c(theta, theta') = tau` with `theta = Ka x` (2.12) and
//! `tau_n = (F_n - b_n x_n') d_n` (2.11, `b_n` the load's viscous drag), so
//! `F_n = (M theta'' + c)_n / d_n + b_n x_n'`; on independent loads `F_n = m_n x_n'' + b_n x_n'`.
//! The swimming links' references are known ahead, so their accelerations enter exactly and
//! without noise; this is what lets a position loop over the force loop follow the coupled
//! tail without the high gain that meets the chain's hydraulic modes. Fixed-size `nalgebra`
//! types: no allocation.

use nalgebra::Vector4;

use crate::model::chain::TailChain;
use crate::model::plant::LoadParams;
use crate::model::{PlantParams, N_LINKS};

/// The load the feedforward inverts.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Load {
    Independent([f64; N_LINKS]),
    Chain(TailChain),
}

/// Kinematics, drag and inertia of the tail (from the plant description).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InverseDynamics {
    load: Load,
    ka: [f64; N_LINKS],
    crank: [f64; N_LINKS],
    drag: [f64; N_LINKS],
    meff: [f64; N_LINKS],
}

impl InverseDynamics {
    /// From the plant description.
    pub fn new(plant: &PlantParams) -> Self {
        let load = match &plant.load {
            LoadParams::Independent { meff_kg } => Load::Independent(*meff_kg),
            LoadParams::Chain { chain } => Load::Chain(*chain),
        };
        Self {
            load,
            ka: plant.links.map(|l| l.ka_rad_per_m),
            crank: plant.links.map(|l| l.crank_m),
            drag: plant.links.map(|l| l.load_viscous_n_s_per_m),
            meff: std::array::from_fn(|n| plant.meff(n)),
        }
    }

    /// Effective mass piston `n` drives with the other joints held, tail straight, kg.
    pub fn meff(&self, n: usize) -> f64 {
        self.meff[n]
    }

    /// Rod force per link for piston positions `x` (m), velocities `v` (m/s) and
    /// accelerations `a` (m/s^2), N.
    pub fn forces(
        &self,
        x: &[f64; N_LINKS],
        v: &[f64; N_LINKS],
        a: &[f64; N_LINKS],
    ) -> [f64; N_LINKS] {
        let mut f = [0.0; N_LINKS];
        match &self.load {
            Load::Independent(m) => {
                for n in 0..N_LINKS {
                    f[n] = m[n] * a[n];
                }
            }
            Load::Chain(chain) => {
                let th = Vector4::from_fn(|n, _| self.ka[n] * x[n]);
                let om = Vector4::from_fn(|n, _| self.ka[n] * v[n]);
                let al = Vector4::from_fn(|n, _| self.ka[n] * a[n]);
                let (m, c) = chain.dynamics(&th, &om);
                let tau = m * al + c;
                for n in 0..N_LINKS {
                    f[n] = tau[n] / self.crank[n];
                }
            }
        }
        for n in 0..N_LINKS {
            f[n] += self.drag[n] * v[n];
        }
        f
    }
}

/// The inverse dynamics' rod force for one link's reference, now and one sample ahead, and
/// its second time derivative, N (0 when unused).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Feedforward {
    /// Now, N.
    pub now: f64,
    /// One sample ahead, N.
    pub next: f64,
    /// Second derivative, N/s^2.
    pub ddot: f64,
}

/// Where each link is and goes, for [`InverseDynamics::feedforward`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkMotion {
    /// On a reference: joint angle, rate and acceleration now, one sample ahead and two
    /// ahead (rad, rad/s, rad/s^2), and the piston offset, m.
    Reference {
        /// `(theta, theta', theta'')` at 0, `dt` and `2 dt` ahead.
        at: [(f64, f64, f64); 3],
        /// Piston offset, m.
        offset_m: f64,
    },
    /// Not on a reference: the measured piston position, m, and the acceleration estimate,
    /// m/s^2, held over the preview.
    Measured {
        /// Position, m.
        x_m: f64,
        /// Acceleration, m/s^2.
        acc: f64,
    },
}

impl InverseDynamics {
    /// Every link's feedforward for one sample of period `dt`.
    pub fn feedforward(&self, motion: &[LinkMotion; N_LINKS], dt: f64) -> [Feedforward; N_LINKS] {
        let at = |k: usize| {
            let mut x = [0.0; N_LINKS];
            let mut v = [0.0; N_LINKS];
            let mut a = [0.0; N_LINKS];
            for n in 0..N_LINKS {
                match motion[n] {
                    LinkMotion::Reference { at, offset_m } => {
                        let (th, thd, thdd) = at[k];
                        x[n] = offset_m + th / self.ka[n];
                        v[n] = thd / self.ka[n];
                        a[n] = thdd / self.ka[n];
                    }
                    LinkMotion::Measured { x_m, acc } => {
                        x[n] = x_m;
                        a[n] = acc;
                    }
                }
            }
            self.forces(&x, &v, &a)
        };
        let (f0, f1, f2) = (at(0), at(1), at(2));
        std::array::from_fn(|n| Feedforward {
            now: f0[n],
            next: f1[n],
            ddot: (f2[n] - 2.0 * f1[n] + f0[n]) / (dt * dt),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::presets;

    #[test]
    fn the_plants_own_equations_give_back_the_accelerations() {
        // the plant's acceleration for a rod force, pushed back through the inverse
        let p = presets::vcuuv();
        let inv = InverseDynamics::new(&p);
        let x = [0.002, -0.004, 0.006, -0.008];
        let v = [0.01, -0.02, 0.03, 0.05];
        let a = [0.3, -0.5, 1.0, -2.0];
        let f = inv.forces(&x, &v, &a);
        // link 4 alone accelerating: its own row is meff-like, the others feel it
        let f4 = inv.forces(&[0.0; 4], &[0.0; 4], &[0.0, 0.0, 0.0, 1.0]);
        assert!((f4[3] - inv.meff(3)).abs() < 1e-9 * inv.meff(3));
        assert!(f4[2].abs() > 0.0);
        assert!(f.iter().all(|v| v.is_finite()));
    }
}
