//! Single-stage servovalve: command saturation, spool dynamics and dead zone (thesis 2.2).
//!
//! The command `u` is the fraction of the orifice open, saturated to [-1, 1]. The spool follows
//! it with first- or second-order dynamics of a configurable bandwidth (or ideally, as Appendix
//! B assumes), and an overlapped spool passes no flow while `|spool| < dead_zone`; beyond it
//! the opening rises linearly to 1 at full stroke. Pure, no allocation.

use serde::{Deserialize, Serialize};

use crate::validate::{in_range, positive, InvalidParam};

/// How the spool follows its command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum SpoolDynamics {
    /// The spool is where it is told to be (Appendix B).
    Ideal,
    /// `tau s' = u - s`, `tau = 1 / (2 pi bandwidth_hz)`.
    FirstOrder {
        /// -3 dB bandwidth.
        bandwidth_hz: f64,
    },
    /// `s'' = w^2 (u - s) - 2 zeta w s'`, `w = 2 pi bandwidth_hz`.
    SecondOrder {
        /// Natural frequency.
        bandwidth_hz: f64,
        /// Damping ratio.
        damping: f64,
    },
}

/// One servovalve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValveParams {
    /// Flow constant `Kt` of eq. 2.3, m^3/s/sqrt(Pa).
    pub kt: f64,
    /// Spool overlap as a fraction of full stroke, in [0, 0.5).
    pub dead_zone: f64,
    /// Spool dynamics.
    pub dynamics: SpoolDynamics,
}

impl ValveParams {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("kt", self.kt, 1.0e-3)?;
        in_range("dead_zone", self.dead_zone, 0.0, 0.49)?;
        match self.dynamics {
            SpoolDynamics::Ideal => Ok(()),
            SpoolDynamics::FirstOrder { bandwidth_hz } => {
                positive("dynamics.bandwidth_hz", bandwidth_hz, 2000.0)
            }
            SpoolDynamics::SecondOrder {
                bandwidth_hz,
                damping,
            } => {
                positive("dynamics.bandwidth_hz", bandwidth_hz, 2000.0)?;
                in_range("dynamics.damping", damping, 0.05, 5.0)
            }
        }
    }

    /// Orifice opening in [-1, 1] for a spool position.
    #[inline]
    pub fn opening(&self, spool: f64) -> f64 {
        let s = spool.clamp(-1.0, 1.0);
        let m = s.abs();
        if m <= self.dead_zone {
            0.0
        } else {
            s.signum() * (m - self.dead_zone) / (1.0 - self.dead_zone)
        }
    }

    /// Spool velocity and acceleration `(s', v')` for state `(s, v)` under a command `u`.
    /// For [`SpoolDynamics::Ideal`] the spool is set directly and this returns zeros.
    #[inline]
    pub fn spool_rates(&self, u: f64, s: f64, v: f64) -> (f64, f64) {
        let u = u.clamp(-1.0, 1.0);
        match self.dynamics {
            SpoolDynamics::Ideal => (0.0, 0.0),
            SpoolDynamics::FirstOrder { bandwidth_hz } => {
                ((u - s) * std::f64::consts::TAU * bandwidth_hz, 0.0)
            }
            SpoolDynamics::SecondOrder {
                bandwidth_hz,
                damping,
            } => {
                let w = std::f64::consts::TAU * bandwidth_hz;
                (v, w * w * (u - s) - 2.0 * damping * w * v)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn valve(dz: f64) -> ValveParams {
        ValveParams {
            kt: 1e-8,
            dead_zone: dz,
            dynamics: SpoolDynamics::Ideal,
        }
    }

    #[test]
    fn dead_zone_and_saturation() {
        let v = valve(0.05);
        assert_eq!(v.opening(0.04), 0.0);
        assert_eq!(v.opening(-0.05), 0.0);
        assert!((v.opening(1.0) - 1.0).abs() < 1e-12);
        assert!((v.opening(-3.0) + 1.0).abs() < 1e-12);
        assert!(v.opening(0.1) > 0.0 && v.opening(0.1) < 0.1);
    }

    #[test]
    fn first_order_settles_to_saturated_command() {
        let v = ValveParams {
            dynamics: SpoolDynamics::FirstOrder {
                bandwidth_hz: 100.0,
            },
            ..valve(0.0)
        };
        let mut s = 0.0;
        for _ in 0..10_000 {
            s += v.spool_rates(2.0, s, 0.0).0 * 1e-5;
        }
        assert!((s - 1.0).abs() < 1e-3);
    }

    #[test]
    fn rejects_bad_values() {
        assert_eq!(valve(0.6).validate().unwrap_err().field, "dead_zone");
        let v = ValveParams {
            dynamics: SpoolDynamics::SecondOrder {
                bandwidth_hz: -1.0,
                damping: 0.7,
            },
            ..valve(0.0)
        };
        assert_eq!(v.validate().unwrap_err().field, "dynamics.bandwidth_hz");
    }
}
