//! Appendix B's sliding-mode force controllers, `slide2` and `slide3`, exactly as written
//! (thesis 4.2-4.4; Slotine & Li's sliding control of a relative-degree-one system).
//!
//! With `x3 = pu = F/A_E`, `x3d = F_ref/A_E`, `s = x3 - x3d`:
//! `h = -A x2 / (Kt sqrt(Ps - |x3|))`, `m = B' / (Kt sqrt(Ps - |x3|))`, `u_hat = -h + m x3d'`,
//! `K = m_max ETA + |m_err x3d| + |h_err x2|`;
//! - `slide2`: `u = u_hat - K sgn(s)`;
//! - `slide3`: `u = u_hat - Kbar sat(s/phi)`, `Kbar = LAM phi 3.8e-7`, and
//!   `phi' = (K - Kbar) / 5e-7` if `K <= 12 phi 3.8e-7`, else `/ 3.8e-7`, integrated here by
//!   forward Euler at the control period (the Matlab integrated it with ode23); `phi` is kept
//!   at or above `phi_floor_pa` so `s/phi` stays defined.
//!
//! The estimates (`Kt`, `A`, `Ps`, `B'`) are the controller's, not the plant's. The radicand
//! `Ps - |x3|` is floored at 1 % of `Ps` (the equations are undefined beyond the supply).
//! Pure, no allocation.

use serde::{Deserialize, Serialize};

use super::model::Estimates;
use super::{ForceDiag, ForceInput};
use crate::validate::{positive, InvalidParam};

/// Appendix B's switching-gain bounds and boundary-layer constants.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlidingParams {
    /// The controller's plant estimates.
    pub est: Estimates,
    /// `m_max` (5.42e-7).
    pub m_max: f64,
    /// `m_err` (1.42e-7).
    pub m_err: f64,
    /// `h_err` (1.11).
    pub h_err: f64,
    /// `ETA` (0.1).
    pub eta: f64,
    /// `None`: `slide2` (pure switching); `Some`: `slide3`.
    pub boundary: Option<BoundaryLayer>,
}

/// `slide3`'s boundary layer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoundaryLayer {
    /// `LAM = 2 pi 5` rad/s.
    pub lambda: f64,
    /// The `3.8e-7` of `Kbar = LAM phi 3.8e-7`.
    pub beta: f64,
    /// The `5e-7` divisor used while `K <= 12 phi beta`.
    pub slow: f64,
    /// The `12`.
    pub ratio: f64,
    /// Lower bound on `phi`, Pa.
    pub phi_floor_pa: f64,
}

/// Sliding controller state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SlidingState {
    /// Boundary-layer thickness, Pa.
    pub phi: f64,
}

impl BoundaryLayer {
    /// Appendix B's constants.
    pub const APPENDIX_B: BoundaryLayer = BoundaryLayer {
        lambda: std::f64::consts::TAU * 5.0,
        beta: 3.8e-7,
        slow: 5e-7,
        ratio: 12.0,
        phi_floor_pa: 1.0,
    };

    /// Appendix B's initial `phi0 = kd0 / LAM / 3.8e-7`,
    /// `kd0 = 5e-7*0.1 + 1.42e-7 + Ks*0.2/A` (0.2 being `show3.m`'s initial velocity `v0`).
    pub fn initial_phi(&self, ks: f64, area: f64, v0: f64) -> f64 {
        let kd0 = 5e-7 * 0.1 + 1.42e-7 + ks * v0 / area;
        (kd0 / self.lambda / self.beta).max(self.phi_floor_pa)
    }
}

impl SlidingParams {
    /// Appendix B's bounds around the given estimates; `slide3` when `boundary`.
    pub fn appendix_b(est: Estimates, boundary: bool) -> Self {
        Self {
            est,
            m_max: 5.42e-7,
            m_err: 1.42e-7,
            h_err: 1.11,
            eta: 0.1,
            boundary: boundary.then_some(BoundaryLayer::APPENDIX_B),
        }
    }

    /// Check every field, including that Euler on `phi` is stable at `dt`.
    pub fn validate(&self, dt: f64) -> Result<(), InvalidParam> {
        self.est.validate().map_err(|e| e.within("est"))?;
        positive("m_max", self.m_max, 1.0)?;
        positive("m_err", self.m_err, 1.0)?;
        positive("h_err", self.h_err, 100.0)?;
        positive("eta", self.eta, 1.0e9)?;
        if let Some(b) = &self.boundary {
            positive(
                "boundary.lambda",
                b.lambda,
                0.9 * b.slow.min(b.beta) / (b.beta * dt),
            )?;
            positive("boundary.beta", b.beta, 1.0)?;
            positive("boundary.slow", b.slow, 1.0)?;
            positive("boundary.ratio", b.ratio, 1.0e3)?;
            positive("boundary.phi_floor_pa", b.phi_floor_pa, 1.0e6)?;
        }
        Ok(())
    }

    /// One period: command `u` (before output limits) and diagnostics.
    pub fn step(&self, st: &mut SlidingState, inp: &ForceInput, dt: f64) -> (f64, ForceDiag) {
        let e = &self.est;
        let x3 = inp.f_meas / e.area_m2;
        let x3d = inp.f_ref / e.area_m2;
        let x3d_dot = inp.f_ref_dot / e.area_m2;
        let s = x3 - x3d;
        let root = e.kt * (e.ps_pa - x3.abs()).max(0.01 * e.ps_pa).sqrt();
        let h = -e.area_m2 * inp.v / root;
        let m = e.beta_prime() / root;
        let u_hat = -h + m * x3d_dot;
        let k = self.m_max * self.eta + (self.m_err * x3d).abs() + (self.h_err * inp.v).abs();
        let mut diag = ForceDiag {
            s,
            phi: 0.0,
            u_hat,
            k,
            ..ForceDiag::default()
        };
        let u = match &self.boundary {
            None => u_hat - k * s.signum(),
            Some(b) => {
                let phi = st.phi.max(b.phi_floor_pa);
                let kbar = b.lambda * phi * b.beta;
                let u = u_hat - kbar * (s / phi).clamp(-1.0, 1.0);
                let div = if k <= b.ratio * phi * b.beta {
                    b.slow
                } else {
                    b.beta
                };
                st.phi = (phi + dt * (k - kbar) / div).max(b.phi_floor_pa);
                diag.phi = phi;
                u
            }
        };
        (u, diag)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn est() -> Estimates {
        Estimates {
            area_m2: 1.11e-4,
            kt: 9.6e-9,
            ps_pa: 8.27e6,
            volume_m3: 0.02,
            bulk_modulus_pa: 6.89e8,
        }
    }

    #[test]
    fn slide2_matches_the_matlab_expression() {
        let c = SlidingParams::appendix_b(est(), false);
        c.validate(0.0025).unwrap();
        // a hand evaluation of slide2.m at x = [0.01, 0.2, -2.0e5], Ks = 3000
        let (ks, a, kt, ps, bp) = (3000.0, 1.11e-4, 9.6e-9, 8.27e6_f64, 0.02 / (4.0 * 6.89e8));
        let (x1, x2, x3) = (0.01, 0.2, -2.0e5_f64);
        let (x3d, x3dd) = (-(ks / a) * x1, -(ks / a) * x2);
        let r = kt * (ps - x3.abs()).sqrt();
        let uhat = a * x2 / r + bp / r * x3dd;
        let k = 5.42e-7 * 0.1 + (1.42e-7 * x3d).abs() + (1.11 * x2).abs();
        let want = uhat - k * (x3 - x3d).signum();
        let inp = ForceInput {
            f_ref: -ks * x1,
            f_ref_dot: -ks * x2,
            f_meas: a * x3,
            v: x2,
            ..ForceInput::default()
        };
        let (u, d) = c.step(&mut SlidingState::default(), &inp, 0.0025);
        assert!((u - want).abs() < 1e-12 * want.abs(), "{u} {want}");
        assert!((d.s - (x3 - x3d)).abs() < 1e-6);
    }

    #[test]
    fn slide3_is_linear_inside_the_layer_and_phi_tracks_k() {
        let c = SlidingParams::appendix_b(est(), true);
        let b = c.boundary.unwrap();
        let mut st = SlidingState { phi: 1.0e5 };
        let inp = ForceInput {
            f_ref: 1.11e-4 * 1.0e5,
            f_ref_dot: 0.0,
            f_meas: 1.11e-4 * (1.0e5 + 100.0),
            v: 0.0,
            ..ForceInput::default()
        };
        let (u, _) = c.step(&mut st, &inp, 0.0025);
        assert!((u + b.lambda * b.beta * 100.0).abs() < 1e-9, "{u}");
        for _ in 0..4000 {
            c.step(&mut st, &inp, 0.0025);
        }
        // phi' = 0 when K = LAM phi beta
        let k = 5.42e-8 + 1.42e-7 * 1.0e5;
        assert!(
            (st.phi - k / (b.lambda * b.beta)).abs() < 1e-6 * st.phi,
            "{}",
            st.phi
        );
    }

    #[test]
    fn appendix_b_phi0() {
        // show3.m: kd0 = 5e-7*0.1 + 1.42e-7 + Ks*0.2/A; phi0 = kd0/LAM/3.8e-7
        let b = BoundaryLayer::APPENDIX_B;
        let kd0 = 5e-7 * 0.1 + 1.42e-7 + 3000.0 * 0.2 / 1.11e-4;
        let want = kd0 / (std::f64::consts::TAU * 5.0) / 3.8e-7;
        assert_eq!(b.initial_phi(3000.0, 1.11e-4, 0.2), want);
    }
}
