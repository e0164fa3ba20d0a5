//! Output limits on every valve command: saturation, slew limit, and a force limit that stops
//! the valve from opening further in the direction that raises `|F|` once `|F|` exceeds it
//! (the thesis's largest expected load on link 3 is 450 N). Pure, no allocation.

use serde::{Deserialize, Serialize};

use crate::validate::{positive, InvalidParam};

/// Output limit settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputLimits {
    /// Valve saturation, `|u| <= u_max`.
    pub u_max: f64,
    /// Largest rate of change of `u`, 1/s; `None`: unlimited.
    pub slew_per_s: Option<f64>,
    /// Force limit, N; `None`: none.
    pub force_limit_n: Option<f64>,
}

/// Which limit acted this period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct LimitFlags {
    /// Saturated.
    pub saturated: bool,
    /// Slew limited.
    pub slew: bool,
    /// Force limited.
    pub force: bool,
}

/// Limiter state: the last command sent.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LimitState {
    /// Last limited command.
    pub last_u: f64,
}

impl OutputLimits {
    /// Saturation at 1, nothing else (Appendix B).
    pub const NONE: OutputLimits = OutputLimits {
        u_max: 1.0,
        slew_per_s: None,
        force_limit_n: None,
    };

    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("u_max", self.u_max, 1.0)?;
        if let Some(s) = self.slew_per_s {
            positive("slew_per_s", s, 1.0e6)?;
        }
        if let Some(f) = self.force_limit_n {
            positive("force_limit_n", f, 1.0e5)?;
        }
        Ok(())
    }

    /// Limit `u` given the measured force; remembers the result for the slew limit.
    #[inline]
    pub fn apply(&self, st: &mut LimitState, u: f64, f_meas: f64, dt: f64) -> (f64, LimitFlags) {
        let mut flags = LimitFlags::default();
        let mut out = if u.is_finite() { u } else { 0.0 };
        if let Some(fl) = self.force_limit_n {
            if f_meas.abs() > fl && out.signum() == f_meas.signum() {
                out = 0.0;
                flags.force = true;
            }
        }
        if out.abs() > self.u_max {
            out = out.clamp(-self.u_max, self.u_max);
            flags.saturated = true;
        }
        if let Some(rate) = self.slew_per_s {
            let d = rate * dt;
            let lim = out.clamp(st.last_u - d, st.last_u + d);
            flags.slew = lim != out;
            out = lim;
        }
        st.last_u = out;
        (out, flags)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_limit_acts() {
        let l = OutputLimits {
            u_max: 0.8,
            slew_per_s: Some(100.0),
            force_limit_n: Some(450.0),
        };
        l.validate().unwrap();
        let mut st = LimitState::default();
        let (u, f) = l.apply(&mut st, 2.0, 0.0, 0.0025);
        assert_eq!(u, 0.25);
        assert!(f.saturated && f.slew);
        let (u, f) = l.apply(&mut st, 0.3, 500.0, 0.0025);
        assert!(f.force && u == 0.0);
        let (u, f) = l.apply(&mut st, -0.1, 500.0, 0.0025);
        assert!(!f.force && (u + 0.1).abs() < 1e-12);
        assert_eq!(l.apply(&mut st, f64::NAN, 0.0, 0.0025).0, 0.0);
    }
}
