//! Tracking figures of an offline run, taken after the settle time: the quantities the thesis
//! reports (RMS and peak force error, peak load pressure, the input `u` and its chatter).

use serde::Serialize;

use crate::control::power::{PeriodMean, PowerSample};

/// One control period of the force-controlled link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sample {
    /// Time, s.
    pub t: f64,
    /// Reference force, N.
    pub f_ref: f64,
    /// True rod force, N.
    pub force_n: f64,
    /// Load-cell reading, N.
    pub force_meas_n: f64,
    /// Load pressure, Pa.
    pub pu_pa: f64,
    /// Piston extension, m.
    pub x_m: f64,
    /// Estimated velocity, m/s.
    pub v_est_m_s: f64,
    /// Valve command after limits.
    pub u: f64,
    /// Saturated this period.
    pub saturated: bool,
    /// Sliding surface (or force error / A), Pa.
    pub s_pa: f64,
    /// Boundary layer, Pa.
    pub phi_pa: f64,
    /// Supply pressure, Pa.
    pub supply_pa: f64,
    /// Neighbour piston extension, m (0 without one).
    pub neighbor_x_m: f64,
    /// `arc`'s adapted factors on `th1`, `th2` (0 for the other controllers).
    pub rho: [f64; 2],
    /// Power and energy (the daemon's live figures, `control::power`).
    pub power: PowerSample,
}

/// Figures after the settle time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Metrics {
    /// RMS force error / RMS reference x 100.
    pub rms_error_pct: f64,
    /// Max force error / max reference x 100.
    pub max_error_pct: f64,
    /// Max force error as load pressure, Pa.
    pub max_abs_error_pa: f64,
    /// RMS force error, N.
    pub rms_error_n: f64,
    /// RMS reference, N.
    pub rms_ref_n: f64,
    /// Max |pu|, Pa.
    pub peak_pressure_pa: f64,
    /// Signed load pressure at that peak, Pa.
    pub peak_pressure_signed_pa: f64,
    /// Max |F|, N.
    pub peak_force_n: f64,
    /// Max |u|.
    pub u_max: f64,
    /// Smallest u.
    pub u_lo: f64,
    /// Largest u.
    pub u_hi: f64,
    /// Largest |u_k - u_(k-1)|.
    pub u_max_step: f64,
    /// RMS of u_k - u_(k-1).
    pub u_rms_step: f64,
    /// Fraction of periods at the valve limit.
    pub saturation_fraction: f64,
    /// No divergence, no end-stop hit.
    pub stable: bool,
    /// Simulated time / wall time.
    pub realtime_factor: f64,
    /// Periods the figures cover.
    pub samples: usize,
    /// Smallest u over the whole run, settle included (the thesis's u plots start at t = 0).
    pub full_u_lo: f64,
    /// Largest u over the whole run.
    pub full_u_hi: f64,
    /// Max |pu| over the whole run, Pa.
    pub full_peak_pressure_pa: f64,
    /// The reference's periods completed after the settle time (the power figures' count).
    pub power_periods: u64,
    /// Mean over those periods: mechanical power into the fin, W.
    pub mean_mech_w: f64,
    /// Net mechanical work per period, J.
    pub work_per_cycle_j: f64,
    /// Energy returned to the fin per period, J.
    pub returned_per_cycle_j: f64,
    /// Hydraulic power drawn, W.
    pub mean_hydraulic_w: f64,
    /// Net mechanical work out over hydraulic energy in (0 when the fin did net work).
    pub efficiency: f64,
}

/// RMS of reference minus *measured* (load-cell) force after `settle_s`, N: the one tracking
/// figure a loop across CAN can compute, where the true rod force is not on the bus.
pub fn rms_measured_error(samples: &[Sample], settle_s: f64) -> f64 {
    let (sum, n) = samples
        .iter()
        .filter(|x| x.t >= settle_s)
        .fold((0.0, 0usize), |(s, n), x| {
            let e = x.f_ref - x.force_meas_n;
            (s + e * e, n + 1)
        });
    if n == 0 {
        0.0
    } else {
        (sum / n as f64).sqrt()
    }
}

impl Metrics {
    /// Figures over `samples` from `settle_s` on; `area` converts force error to pressure.
    pub fn compute(samples: &[Sample], settle_s: f64, area: f64, u_limit: f64) -> Self {
        let first = samples.partition_point(|s| s.t < settle_s);
        let w = &samples[first..];
        let mut m = Metrics {
            u_lo: f64::INFINITY,
            u_hi: f64::NEG_INFINITY,
            samples: w.len(),
            stable: true,
            ..Metrics::default()
        };
        for s in samples {
            m.full_u_lo = m.full_u_lo.min(s.u);
            m.full_u_hi = m.full_u_hi.max(s.u);
            m.full_peak_pressure_pa = m.full_peak_pressure_pa.max(s.pu_pa.abs());
        }
        if w.is_empty() {
            return m;
        }
        let (mut se, mut sr, mut max_e, mut max_r, mut sat) = (0.0, 0.0, 0.0f64, 0.0f64, 0);
        let mut du2 = 0.0;
        for (i, s) in w.iter().enumerate() {
            let e = s.force_n - s.f_ref;
            se += e * e;
            sr += s.f_ref * s.f_ref;
            max_e = max_e.max(e.abs());
            max_r = max_r.max(s.f_ref.abs());
            if s.pu_pa.abs() > m.peak_pressure_pa {
                m.peak_pressure_pa = s.pu_pa.abs();
                m.peak_pressure_signed_pa = s.pu_pa;
            }
            m.peak_force_n = m.peak_force_n.max(s.force_n.abs());
            m.u_max = m.u_max.max(s.u.abs());
            m.u_lo = m.u_lo.min(s.u);
            m.u_hi = m.u_hi.max(s.u);
            if i > 0 || first > 0 {
                let prev = samples[first + i - 1].u;
                m.u_max_step = m.u_max_step.max((s.u - prev).abs());
                du2 += (s.u - prev).powi(2);
            }
            if s.saturated || s.u.abs() >= u_limit {
                sat += 1;
            }
        }
        let n = w.len() as f64;
        m.u_rms_step = (du2 / n).sqrt();
        m.rms_error_n = (se / n).sqrt();
        m.rms_ref_n = (sr / n).sqrt();
        m.rms_error_pct = 100.0 * m.rms_error_n / m.rms_ref_n.max(1e-12);
        m.max_error_pct = 100.0 * max_e / max_r.max(1e-12);
        m.max_abs_error_pa = max_e / area;
        m.saturation_fraction = sat as f64 / n;
        m.period_power(w);
        m
    }

    /// The power figures, averaged over the periods that ended inside `w` (each counted once,
    /// at the sample that reports it).
    fn period_power(&mut self, w: &[Sample]) {
        let mut last = w.first().map_or(0, |s| s.power.periods);
        let mut mean = PeriodMean::default();
        for s in w {
            if s.power.periods != last {
                last = s.power.periods;
                mean.add(&s.power);
            }
        }
        self.power_periods = mean.periods;
        self.mean_mech_w = mean.mech_w();
        self.work_per_cycle_j = mean.work_per_cycle_j();
        self.returned_per_cycle_j = mean.returned_per_cycle_j();
        self.mean_hydraulic_w = mean.hydraulic_w();
        self.efficiency = mean.efficiency();
    }

    /// Every figure is a number.
    pub fn finite(&self) -> bool {
        [
            self.rms_error_pct,
            self.max_abs_error_pa,
            self.peak_pressure_pa,
            self.u_max,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, f_ref: f64, f: f64, u: f64) -> Sample {
        Sample {
            t,
            f_ref,
            force_n: f,
            force_meas_n: f,
            pu_pa: f / 1e-4,
            x_m: 0.0,
            v_est_m_s: 0.0,
            u,
            saturated: false,
            s_pa: 0.0,
            phi_pa: 0.0,
            supply_pa: 0.0,
            neighbor_x_m: 0.0,
            rho: [0.0; 2],
            power: PowerSample::default(),
        }
    }

    #[test]
    fn figures_of_a_known_trace() {
        let s = [
            sample(0.0, 0.0, 50.0, 0.9),
            sample(1.0, 10.0, 11.0, 0.1),
            sample(2.0, -10.0, -11.0, -0.3),
        ];
        let m = Metrics::compute(&s, 0.5, 1e-4, 1.0);
        assert_eq!(m.samples, 2);
        assert!((m.rms_error_pct - 10.0).abs() < 1e-9);
        assert!((m.max_abs_error_pa - 1.0e4).abs() < 1e-6);
        assert!(
            (m.u_max_step - 0.8).abs() < 1e-12,
            "includes the step into the window"
        );
        assert_eq!((m.u_lo, m.u_hi, m.peak_force_n), (-0.3, 0.1, 11.0));
    }
}
