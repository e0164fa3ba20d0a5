//! Servovalve orifice flow, thesis eq. 2.1-2.4 and 4.1-4.2.
//!
//! `q = Kt u sqrt(Ps - sgn(u) pu)` (4.1, the full form) or `q = Kt u sqrt(Ps - |pu|)` (4.2, the
//! damping/inertial-load simplification that Appendix B integrates). The square root is
//! regularised near a zero pressure drop as `d / (d^2 + p_reg^2)^(1/4)`: equal to
//! `sgn(d) sqrt(|d|)` to within `p_reg^2 / (4 d^2)` away from zero, smooth and odd through it,
//! so the integrator never takes the root of a negative number and flow reverses physically
//! when the load pressure exceeds the supply. Pure, no allocation.

use serde::{Deserialize, Serialize};

/// Which orifice equation the plant integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OrificeLaw {
    /// Eq. 4.2, `sqrt(Ps - |pu|)`: what Appendix B's `slide2.m`/`slide3.m` integrate.
    Symmetric,
    /// Eq. 4.1, `sqrt(Ps - sgn(u) pu)`: the full form, valid for any load.
    Full,
}

/// Regularised signed square root: `sgn(d) sqrt(|d|)` for `|d| >> p_reg`, linear through zero.
#[inline]
pub fn signed_sqrt_reg(d: f64, p_reg: f64) -> f64 {
    d / (d * d + p_reg * p_reg).sqrt().sqrt()
}

/// Volume flow into the cylinder (m^3/s) for a valve opening `u` in [-1, 1].
///
/// `kt` in m^3/s/sqrt(Pa), `ps` supply and `pu` load pressure in Pa.
#[inline]
pub fn flow(law: OrificeLaw, kt: f64, u: f64, ps: f64, pu: f64, p_reg: f64) -> f64 {
    let drop = match law {
        OrificeLaw::Symmetric => ps - pu.abs(),
        OrificeLaw::Full => ps - u.signum() * pu,
    };
    kt * u * signed_sqrt_reg(drop, p_reg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const KT: f64 = 9.6e-9;
    const PS: f64 = 8.27e6;
    const REG: f64 = 1.0e4;

    #[test]
    fn zero_opening_zero_flow() {
        for law in [OrificeLaw::Symmetric, OrificeLaw::Full] {
            assert_eq!(flow(law, KT, 0.0, PS, 3.0e6, REG), 0.0);
        }
    }

    #[test]
    fn matches_unregularised_root_away_from_zero() {
        // q = Kt u sqrt(Ps - pu) for u > 0 (eq 4.1)
        let q = flow(OrificeLaw::Full, KT, 0.5, PS, 2.0e6, REG);
        let exact = KT * 0.5 * (PS - 2.0e6f64).sqrt();
        assert!((q / exact - 1.0).abs() < 1e-6);
    }

    #[test]
    fn reverses_when_load_exceeds_supply() {
        let q = flow(OrificeLaw::Full, KT, 0.5, PS, PS + 1.0e6, REG);
        assert!(q < 0.0);
    }

    proptest! {
        #[test]
        fn full_law_is_odd_in_u_and_pu(u in -1.0f64..1.0, pu in -2.0e7f64..2.0e7) {
            let a = flow(OrificeLaw::Full, KT, u, PS, pu, REG);
            let b = flow(OrificeLaw::Full, KT, -u, PS, -pu, REG);
            prop_assert!((a + b).abs() <= 1e-12 * a.abs().max(1e-20));
        }

        #[test]
        fn symmetric_law_is_odd_in_u(u in -1.0f64..1.0, pu in -2.0e7f64..2.0e7) {
            let a = flow(OrificeLaw::Symmetric, KT, u, PS, pu, REG);
            let b = flow(OrificeLaw::Symmetric, KT, -u, PS, pu, REG);
            prop_assert!((a + b).abs() <= 1e-12 * a.abs().max(1e-20));
        }

        #[test]
        fn flow_is_finite_and_monotone_in_u(u in 0.0f64..0.99, pu in -2.0e7f64..2.0e7) {
            let a = flow(OrificeLaw::Full, KT, u, PS, pu, REG);
            let b = flow(OrificeLaw::Full, KT, u + 0.01, PS, pu, REG);
            prop_assert!(a.is_finite() && b.is_finite());
            if pu < PS - 10.0 * REG { prop_assert!(b > a); }
        }
    }
}
