//! The output gate every valve command passes (after openpilot's panda): soft
//! position limits before the end stops (no command driving further out beyond them), the
//! force limit (no command raising |F| beyond it), valve saturation and the slew limit
//! ([`OutputLimits`]), and the tracking check (|reference - measured| beyond its limit is
//! flagged; the fault logic debounces it). A link not allowed to drive gets neutral at once,
//! without slew. Pure, no allocation.

use crate::control::limits::{LimitState, OutputLimits};

/// Gate limits of one link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Saturation, slew and force limit.
    pub limits: OutputLimits,
    /// Soft position limit, m.
    pub soft_limit_m: f64,
    /// Largest |reference - measured force|, N.
    pub tracking_limit_n: f64,
}

/// What the gate did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GateFlags {
    /// Clipped at saturation.
    pub saturated: bool,
    /// Slew-limited.
    pub slewed: bool,
    /// Zeroed by the force limit.
    pub force_limited: bool,
    /// Zeroed by the soft position limit.
    pub position_limited: bool,
    /// Reference and measured force beyond the tracking limit.
    pub tracking: bool,
    /// Neutral because the link may not drive.
    pub blocked: bool,
}

impl GateFlags {
    /// As bits, for the published state: saturated, slewed, force, position, tracking, blocked.
    pub fn bits(&self) -> u8 {
        [
            self.saturated,
            self.slewed,
            self.force_limited,
            self.position_limited,
            self.tracking,
            self.blocked,
        ]
        .iter()
        .enumerate()
        .fold(0, |b, (i, &f)| b | (u8::from(f) << i))
    }
}

/// One command through the gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateInput {
    /// The controller's command.
    pub u: f64,
    /// Measured force, N.
    pub f_meas: f64,
    /// Measured position, m.
    pub x: f64,
    /// Reference force when force controlled, N.
    pub f_ref: Option<f64>,
    /// May the link drive (no fault, no e-stop, not off)?
    pub allowed: bool,
}

impl Gate {
    /// Gate one command; `allowed == false` gives neutral.
    pub fn apply(&self, st: &mut LimitState, g: GateInput, dt: f64) -> (f64, GateFlags) {
        let GateInput {
            u,
            f_meas,
            x,
            f_ref,
            allowed,
        } = g;
        let mut flags = GateFlags {
            tracking: f_ref.is_some_and(|r| (r - f_meas).abs() > self.tracking_limit_n),
            ..GateFlags::default()
        };
        if !allowed {
            st.last_u = 0.0;
            flags.blocked = true;
            return (0.0, flags);
        }
        let mut u = if u.is_finite() { u } else { 0.0 };
        if x.abs() > self.soft_limit_m && u.signum() == x.signum() && u != 0.0 {
            u = 0.0;
            flags.position_limited = true;
        }
        let (out, l) = self.limits.apply(st, u, f_meas, dt);
        flags.saturated = l.saturated;
        flags.slewed = l.slew;
        flags.force_limited = l.force;
        (out, flags)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: Gate = Gate {
        limits: OutputLimits {
            u_max: 0.8,
            slew_per_s: Some(100.0),
            force_limit_n: Some(450.0),
        },
        soft_limit_m: 0.013,
        tracking_limit_n: 400.0,
    };
    const DT: f64 = 2.5e-3;

    fn gi(u: f64, f_meas: f64, x: f64, f_ref: Option<f64>, allowed: bool) -> GateInput {
        GateInput {
            u,
            f_meas,
            x,
            f_ref,
            allowed,
        }
    }

    #[test]
    fn soft_position_limit_stops_outward_motion_only() {
        let mut st = LimitState::default();
        let (u, f) = G.apply(&mut st, gi(0.1, 0.0, 0.014, None, true), DT);
        assert_eq!((u, f.position_limited), (0.0, true));
        let (u, f) = G.apply(&mut st, gi(-0.1, 0.0, 0.014, None, true), DT);
        assert!(u < 0.0 && !f.position_limited);
        let (u, _) = G.apply(&mut st, gi(-0.1, 0.0, -0.014, None, true), DT);
        assert_eq!(u, 0.0);
    }

    #[test]
    fn force_limit_saturation_slew() {
        let mut st = LimitState::default();
        let (u, f) = G.apply(&mut st, gi(0.5, 500.0, 0.0, None, true), DT);
        assert_eq!((u, f.force_limited), (0.0, true));
        let (u, f) = G.apply(&mut st, gi(5.0, 0.0, 0.0, None, true), DT);
        assert!(f.saturated && f.slewed && (u - 0.25).abs() < 1e-12, "{u}");
        let (u, _) = G.apply(&mut st, gi(f64::NAN, 0.0, 0.0, None, true), DT);
        assert_eq!(u, 0.0, "not finite: neutral (through the slew limit)");
    }

    #[test]
    fn blocked_is_neutral_at_once_and_tracking_is_flagged() {
        let mut st = LimitState { last_u: 0.7 };
        let (u, f) = G.apply(&mut st, gi(0.7, 0.0, 0.0, Some(500.0), false), DT);
        assert_eq!((u, f.blocked, f.tracking), (0.0, true, true));
        assert_eq!(st.last_u, 0.0);
        assert_eq!(f.bits(), 0b11_0000);
    }
}
