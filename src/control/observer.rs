//! The load observer of one link (docs/design/control.md, step 1): a steady-state
//! Kalman filter on `z = [x, v, d]` with `x' = v`, `v' = (F + Fc - b v + d) / m`, `d' = w`
//! (`d` the lumped unmodelled force on the load as a random walk, `Fc` the force the
//! neighbours' accelerations put on it, [`super::coupling`]), input the mean measured force
//! over the sample, measurement the position reading. Exact zero-order hold, Van Loan's process
//! noise and the discrete Riccati solution are computed in [`ObserverParams::new`]; the step
//! is a handful of flops, no allocation. Replaces the thesis's differentiated position.
//!
//! After an overrun (`gap` periods skipped) the filter predicts through the
//! skipped periods (at most [`MAX_COAST`]), the force input interpolated between the two
//! readings, and corrects once: the estimate follows the real elapsed time with the gains
//! designed for the period.

use nalgebra::{Matrix3, SMatrix, Vector3};

use super::linalg::expm;
use super::model::LinkModel;

/// Skipped periods the observer predicts through; a longer stall has faulted the link (the
/// valve driver's watchdog trips at 8), and the correction takes it from there.
pub const MAX_COAST: u32 = 40;

/// The observer of one link, discretised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverParams {
    ad: Matrix3<f64>,
    bd: Vector3<f64>,
    l: Vector3<f64>,
    m: f64,
    b: f64,
    /// The steady-state standard deviation of the velocity estimate's error, m/s (the
    /// Riccati solution's, after the correction): what the position sensor's noise and the
    /// load force's random walk leave in `v`.
    v_sd: f64,
}

/// Its state `[x, v, d]`, and the last force reading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ObserverState {
    started: bool,
    z: [f64; 3],
    fm_prev: f64,
}

/// One sample's estimate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoadEstimate {
    /// Position, m.
    pub x: f64,
    /// Velocity, m/s.
    pub v: f64,
    /// Lumped load force, N.
    pub d: f64,
    /// Acceleration `(F + Fc - b v + d) / m`, m/s^2.
    pub acc: f64,
}

impl ObserverParams {
    /// For a load `model` with a random-walk intensity `qd` (N^2/s) at period `t`.
    pub fn new(model: &LinkModel, qd: f64, t: f64) -> Self {
        let (mass, b) = (model.meff_kg, model.viscous_n_s_per_m);
        let ac = Matrix3::new(0.0, 1.0, 0.0, 0.0, -b / mass, 1.0 / mass, 0.0, 0.0, 0.0);
        let mut aug = SMatrix::<f64, 4, 4>::zeros();
        aug.fixed_view_mut::<3, 3>(0, 0).copy_from(&ac);
        aug[(1, 3)] = 1.0 / mass;
        let e = expm(aug * t);
        let ad: Matrix3<f64> = e.fixed_view::<3, 3>(0, 0).into();
        let bd: Vector3<f64> = e.fixed_view::<3, 1>(0, 3).into();
        let mut vl = SMatrix::<f64, 6, 6>::zeros();
        vl.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-ac));
        vl[(2, 5)] = qd;
        vl.fixed_view_mut::<3, 3>(3, 3).copy_from(&ac.transpose());
        let ev = expm(vl * t);
        let e22t: Matrix3<f64> = ev.fixed_view::<3, 3>(3, 3).transpose();
        let e12: Matrix3<f64> = ev.fixed_view::<3, 3>(0, 3).into();
        let q = e22t * e12;
        let q = 0.5 * (q + q.transpose());
        let r = (model.position_noise_m.powi(2) + model.position_lsb_m.powi(2) / 12.0).max(1e-14);
        let mut p = Matrix3::<f64>::identity() * 1e-6;
        let mut l = Vector3::zeros();
        for _ in 0..20_000 {
            let pp = ad * p * ad.transpose() + q;
            let ln = pp.column(0) / (pp[(0, 0)] + r);
            let pn = pp - ln * pp.row(0);
            p = 0.5 * (pn + pn.transpose());
            let done = (ln - l).norm() <= 1e-13 * ln.norm().max(1e-30);
            l = ln;
            if done {
                break;
            }
        }
        Self {
            ad,
            bd,
            l,
            m: mass,
            b,
            v_sd: p[(1, 1)].max(0.0).sqrt(),
        }
    }

    /// The steady-state standard deviation of the velocity estimate's error, m/s.
    pub fn velocity_sd(&self) -> f64 {
        self.v_sd
    }

    /// Every gain finite.
    pub fn is_finite(&self) -> bool {
        self.l.iter().chain(self.ad.iter()).all(|v| v.is_finite()) && self.v_sd.is_finite()
    }

    /// One sample: force reading `fm`, position reading `xm`, the coupling force `fc` over the
    /// last sample, `gap` periods skipped since the last call (0 on time). The first call starts
    /// at `x = xm`, `v = d = 0`.
    #[inline]
    pub fn step(
        &self,
        st: &mut ObserverState,
        fm: f64,
        xm: f64,
        fc: f64,
        gap: u32,
    ) -> LoadEstimate {
        if !st.started {
            *st = ObserverState {
                started: true,
                z: [xm, 0.0, 0.0],
                fm_prev: fm,
            };
        } else {
            let mut z = Vector3::from(st.z);
            let n = f64::from(gap.min(MAX_COAST) + 1);
            let force_at = |i: f64| st.fm_prev + (fm - st.fm_prev) * i / n;
            for i in 0..=gap.min(MAX_COAST) {
                let i = f64::from(i);
                z = self.ad * z + self.bd * (0.5 * (force_at(i) + force_at(i + 1.0)) + fc);
            }
            let zn = z + self.l * (xm - z[0]);
            st.z = [zn[0], zn[1], zn[2]];
            st.fm_prev = fm;
        }
        let [x, v, d] = st.z;
        LoadEstimate {
            x,
            v,
            d,
            acc: (fm + fc - self.b * v + d) / self.m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 342 kg load with 1000 N s/m of damping.
    fn load() -> LinkModel {
        LinkModel {
            meff_kg: 342.0,
            viscous_n_s_per_m: 1000.0,
            coulomb_n: 0.0,
            coulomb_v_scale_m_s: 1e-3,
            seal_viscous_n_s_per_m: 0.0,
            dead_zone: 0.0,
            spool_hz: 60.0,
            spool_damping: 0.7,
            force_noise_n: 0.0,
            position_noise_m: 5e-6,
            position_lsb_m: 2e-6,
        }
    }

    #[test]
    fn tracks_a_sinusoid_without_lag() {
        let model = load();
        let t = 0.0025;
        let p = ObserverParams::new(&model, 1e4, t);
        assert!(p.is_finite());
        let mut st = ObserverState::default();
        let w = std::f64::consts::TAU * 1.5;
        let mut worst = 0.0f64;
        for k in 0..4000 {
            let tk = k as f64 * t;
            let x = 0.004 * (w * tk).sin();
            let a = -w * w * x;
            let v = 0.004 * w * (w * tk).cos();
            // the force that moves the mass: m a + b v
            let f = 342.0 * a + 1000.0 * v;
            let e = p.step(&mut st, f, x, 0.0, 0);
            if k > 400 {
                worst = worst.max((e.v - v).abs());
            }
        }
        assert!(worst < 2e-4, "{worst}");
    }

    #[test]
    fn predicts_through_skipped_periods() {
        let model = load();
        let t = 0.0025;
        let p = ObserverParams::new(&model, 1e4, t);
        let w = std::f64::consts::TAU * 1.5;
        let truth = |k: u64| {
            let tk = k as f64 * t;
            let x = 0.004 * (w * tk).sin();
            let v = 0.004 * w * (w * tk).cos();
            (342.0 * -w * w * x + 1000.0 * v, x, v)
        };
        for gap in [1u32, 3, 10] {
            let mut st = ObserverState::default();
            let (mut k, mut worst, mut worst_naive) = (0u64, 0.0f64, 0.0f64);
            let mut naive = ObserverState::default();
            while k < 4000 {
                // every 100th sample comes `gap` periods late
                let skip = if k % 100 == 99 { gap } else { 0 };
                k += u64::from(skip);
                let (f, x, v) = truth(k);
                let e = p.step(&mut st, f, x, 0.0, skip);
                let e_naive = p.step(&mut naive, f, x, 0.0, 0);
                if k > 400 {
                    worst = worst.max((e.v - v).abs());
                    worst_naive = worst_naive.max((e_naive.v - v).abs());
                }
                k += 1;
            }
            assert!(worst < 4e-4, "gap {gap}: {worst}");
            // treating the late sample as on time is what this replaces
            assert!(
                worst_naive > 5.0 * worst,
                "gap {gap}: {worst_naive} vs {worst}"
            );
        }
    }
}
