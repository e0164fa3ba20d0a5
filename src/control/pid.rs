//! Position control for links that are not force controlled: PID with a filtered derivative,
//! reference-velocity feed-forward and conditional-integration anti-windup (the integrator
//! holds while the output is saturated in the direction of the error). Parameters are
//! validated and separate from the state, as in quartiq's idsp. Pure, no allocation.

use serde::{Deserialize, Serialize};

use crate::validate::{non_negative, positive, InvalidParam};

/// PID gains, per metre of piston position error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidParams {
    /// Proportional gain, 1/m.
    pub kp: f64,
    /// Integral gain, 1/(m s).
    pub ki: f64,
    /// Derivative gain, s/m.
    pub kd: f64,
    /// Derivative low-pass cutoff, Hz.
    pub d_cutoff_hz: f64,
    /// Feed-forward on the reference velocity, s/m (1 / no-load piston speed at u = 1).
    pub kff: f64,
    /// Output limit (valve fraction).
    pub u_limit: f64,
}

/// PID state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PidState {
    integral: f64,
    prev_e: Option<f64>,
    d: f64,
}

impl PidParams {
    /// Gains for a hydraulic position loop whose piston moves at `v_max` m/s at full opening:
    /// the valve-cylinder is then an integrator of gain `v_max`, and `kp = wc / v_max` puts the
    /// crossover at `wc` rad/s.
    pub fn for_integrator(v_max: f64, wc: f64) -> Self {
        Self {
            kp: wc / v_max,
            ki: 0.5 * wc * wc / v_max / 4.0,
            kd: 0.0,
            d_cutoff_hz: 50.0,
            kff: 1.0 / v_max,
            u_limit: 1.0,
        }
    }

    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        non_negative("kp", self.kp, 1.0e6)?;
        non_negative("ki", self.ki, 1.0e8)?;
        non_negative("kd", self.kd, 1.0e4)?;
        positive("d_cutoff_hz", self.d_cutoff_hz, 1.0e4)?;
        non_negative("kff", self.kff, 1.0e3)?;
        positive("u_limit", self.u_limit, 1.0)
    }

    /// Command for reference `x_ref` (velocity `v_ref`) and measured `x`.
    pub fn step(&self, st: &mut PidState, x_ref: f64, v_ref: f64, x: f64, dt: f64) -> f64 {
        let e = x_ref - x;
        let raw_d = st.prev_e.map_or(0.0, |p| (e - p) / dt);
        st.prev_e = Some(e);
        let a = (-std::f64::consts::TAU * self.d_cutoff_hz * dt).exp();
        st.d = a * st.d + (1.0 - a) * raw_d;
        let unsat = self.kff * v_ref + self.kp * e + self.ki * st.integral + self.kd * st.d;
        let u = unsat.clamp(-self.u_limit, self.u_limit);
        let winding = unsat != u && unsat.signum() == e.signum();
        if !winding {
            st.integral += e * dt;
        }
        u
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closes_an_integrator_loop_without_steady_error() {
        let p = PidParams::for_integrator(0.25, 15.0);
        p.validate().unwrap();
        let mut st = PidState::default();
        let (mut x, dt) = (0.0, 0.0025);
        for _ in 0..4000 {
            let u = p.step(&mut st, 0.004, 0.0, x, dt);
            x += 0.25 * u * dt - 1e-4 * dt; // a small constant disturbance
        }
        assert!((x - 0.004).abs() < 1e-6, "{x}");
    }

    #[test]
    fn anti_windup_limits_overshoot_after_saturation() {
        let p = PidParams::for_integrator(0.25, 15.0);
        let mut st = PidState::default();
        let (mut x, mut peak, dt) = (0.0f64, 0.0f64, 0.0025);
        for _ in 0..4000 {
            let u = p.step(&mut st, 0.1, 0.0, x, dt);
            x += 0.25 * u * dt;
            peak = peak.max(x);
        }
        assert!(peak < 0.1 * 1.1, "{peak}");
    }
}
