//! The four-link tail as a coupled planar serial chain (thesis 2.4, Tables 2.3 and 2.4).
//!
//! Link 1 pivots on the pressure hull (held fixed, as in the lab tank); each following link
//! pivots on the end of the one before. Joint angles `theta` are relative. Each link has the
//! mass, centroidal inertia, length and centroid of Table 2.3 (tail section plus free-flood
//! water), and every mass and inertia is multiplied by `added_mass_factor` (2: eq. 2.11 doubles
//! the inertia for the water moved outside the tail). The equations of motion are
//! `M(theta) theta'' + c(theta, theta') = tau`, with
//! `M = sum_k f (m_k J_k^T J_k + I_k a_k a_k^T)` and `c = sum_k f m_k J_k^T (J_k' theta')`,
//! `J_k` the Jacobian of centroid k and `a_k` the indicator of the joints that turn link k.
//! With the tail straight and every other joint held, `M_nn / f` is the inertia aft of link n
//! about its pivot, Table 2.4. Fixed-size `nalgebra` types: no allocation.

use nalgebra::{Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};

use crate::units::{KGM2_PER_LBMIN2, KG_PER_LBM, M_PER_IN};
use crate::validate::{in_range, positive, InvalidParam};

/// One rigid tail section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainLink {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Inertia about the centroid, kg m^2.
    pub inertia_kgm2: f64,
    /// Pivot-to-next-pivot length, m.
    pub length_m: f64,
    /// Pivot-to-centroid distance, m.
    pub centroid_m: f64,
}

/// The tail chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TailChain {
    /// Links 1..4, hull to caudal fin.
    #[serde(deserialize_with = "crate::validate::exact_array")]
    pub links: [ChainLink; 4],
    /// Multiplier on every mass and inertia for the outside water (2 in eq. 2.11).
    pub added_mass_factor: f64,
}

impl TailChain {
    /// Table 2.3 converted to SI, with eq. 2.11's factor of 2.
    pub fn table_2_3() -> Self {
        // (mass lbm, centroidal inertia lbm in^2, length in, centroid in), Table 2.3
        const T: [(f64, f64, f64, f64); 4] = [
            (58.6, 787.0, 11.45, 5.01),
            (18.2, 185.0, 11.20, 4.18),
            (4.32, 44.0, 10.33, 4.47),
            (1.69, 8.00, 15.50, 4.72),
        ];
        let links = T.map(|(m, i, l, c)| ChainLink {
            mass_kg: m * KG_PER_LBM,
            inertia_kgm2: i * KGM2_PER_LBMIN2,
            length_m: l * M_PER_IN,
            centroid_m: c * M_PER_IN,
        });
        Self {
            links,
            added_mass_factor: 2.0,
        }
    }

    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        for (n, l) in self.links.iter().enumerate() {
            let p = format!("links[{n}]");
            positive("mass_kg", l.mass_kg, 1.0e3).map_err(|e| e.within(&p))?;
            positive("inertia_kgm2", l.inertia_kgm2, 1.0e2).map_err(|e| e.within(&p))?;
            positive("length_m", l.length_m, 5.0).map_err(|e| e.within(&p))?;
            // on the link, between its pivot and the next
            in_range("centroid_m", l.centroid_m, 0.0, l.length_m).map_err(|e| e.within(&p))?;
        }
        in_range("added_mass_factor", self.added_mass_factor, 1.0, 5.0)
    }

    /// Centroid Jacobians (one 2-vector per joint) and velocity-product accelerations.
    #[inline]
    fn kinematics(
        &self,
        theta: &Vector4<f64>,
        omega: &Vector4<f64>,
    ) -> ([[Vector2<f64>; 4]; 4], [Vector2<f64>; 4]) {
        let mut phi = [0.0; 4];
        let mut phid = [0.0; 4];
        let (mut a, mut ad) = (0.0, 0.0);
        for k in 0..4 {
            a += theta[k];
            ad += omega[k];
            phi[k] = a;
            phid[k] = ad;
        }
        let e = phi.map(|p| Vector2::new(p.cos(), p.sin()));
        let ep = phi.map(|p| Vector2::new(-p.sin(), p.cos()));
        let mut jac = [[Vector2::zeros(); 4]; 4];
        let mut acc = [Vector2::zeros(); 4];
        for k in 0..4 {
            let lc = self.links[k].centroid_m;
            // column i of J_k: sum_{j=i}^{k-1} L_j e'(phi_j) + Lc_k e'(phi_k)
            let mut col = ep[k] * lc;
            for i in (0..=k).rev() {
                if i < k {
                    col += ep[i] * self.links[i].length_m;
                }
                jac[k][i] = col;
            }
            let mut c = -e[k] * (lc * phid[k] * phid[k]);
            for j in 0..k {
                c -= e[j] * (self.links[j].length_m * phid[j] * phid[j]);
            }
            acc[k] = c;
        }
        (jac, acc)
    }

    /// Mass matrix `M(theta)` and velocity-product torques `c(theta, theta')`.
    pub fn dynamics(
        &self,
        theta: &Vector4<f64>,
        omega: &Vector4<f64>,
    ) -> (Matrix4<f64>, Vector4<f64>) {
        let (jac, acc) = self.kinematics(theta, omega);
        let f = self.added_mass_factor;
        let mut m = Matrix4::zeros();
        let mut c = Vector4::zeros();
        for k in 0..4 {
            let (mk, ik) = (f * self.links[k].mass_kg, f * self.links[k].inertia_kgm2);
            for i in 0..=k {
                for j in 0..=k {
                    m[(i, j)] += mk * jac[k][i].dot(&jac[k][j]) + ik;
                }
                c[i] += mk * jac[k][i].dot(&acc[k]);
            }
        }
        (m, c)
    }

    /// Inertia of everything aft of joint `n` (0-based) about it, tail straight, without the
    /// added-mass factor: the quantity of Table 2.4.
    pub fn aft_inertia(&self, n: usize) -> f64 {
        let (m, _) = self.dynamics(&Vector4::zeros(), &Vector4::zeros());
        m[(n, n)] / self.added_mass_factor
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn table_2_4_inertia_aft_of_each_link() {
        // Table 2.4: "link 1: 3.67, link 2: 0.814, link 3: 0.153, link 4: 0.0134" kg m^2
        let chain = TailChain::table_2_3();
        for (n, want) in [3.67, 0.814, 0.153, 0.0134].into_iter().enumerate() {
            let got = chain.aft_inertia(n);
            assert!(
                (got / want - 1.0).abs() < 0.01,
                "link {}: {got} vs {want}",
                n + 1
            );
        }
    }

    #[test]
    fn a_centroid_off_its_link_is_refused() {
        let mut c = TailChain::table_2_3();
        assert!(c.validate().is_ok());
        c.links[3].centroid_m = 1.0;
        assert_eq!(c.validate().unwrap_err().field, "links[3].centroid_m");
    }

    #[test]
    fn straight_tail_couples_neighbours() {
        let (m, _) = TailChain::table_2_3().dynamics(&Vector4::zeros(), &Vector4::zeros());
        assert!(m[(2, 3)] > 0.0 && m[(1, 2)] > 0.0);
        assert!(m.cholesky().is_some());
    }

    proptest! {
        #[test]
        fn mass_matrix_symmetric_positive_definite(
            t in proptest::array::uniform4(-0.6f64..0.6),
        ) {
            let (m, _) = TailChain::table_2_3().dynamics(&Vector4::from(t), &Vector4::zeros());
            prop_assert!((m - m.transpose()).norm() < 1e-12);
            prop_assert!(m.cholesky().is_some());
        }

        #[test]
        fn velocity_terms_do_no_work(
            t in proptest::array::uniform4(-0.6f64..0.6),
            w in proptest::array::uniform4(-3.0f64..3.0),
        ) {
            // Kinetic energy T = w'Mw/2 is conserved with tau = 0 only if w'(Mdot/2 w - c) = 0;
            // check the equivalent identity w'c = w'Mdot w / 2 by finite differences.
            let chain = TailChain::table_2_3();
            let (th, om) = (Vector4::from(t), Vector4::from(w));
            let h = 1e-6;
            let (mp, _) = chain.dynamics(&(th + om * h), &om);
            let (mm, _) = chain.dynamics(&(th - om * h), &om);
            let mdot = (mp - mm) / (2.0 * h);
            let (_, c) = chain.dynamics(&th, &om);
            let lhs = om.dot(&c);
            let rhs = 0.5 * om.dot(&(mdot * om));
            prop_assert!((lhs - rhs).abs() < 1e-5 * (1.0 + rhs.abs()), "{} {}", lhs, rhs);
        }
    }
}
