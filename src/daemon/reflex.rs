//! The contact reflex: what each link does once a contact is found (`[contact]`,
//! [`super::config::ContactConfig`]), as link parameters built with the rest of [`Params`]
//! (off the control thread) and taken in place of the configured ones while the contact is
//! latched: `give` a soft spring around where the rod is, its force within the contact limit;
//! `hold` a stiff spring there; `neutral` the valve neutral. Every change goes through the
//! link's own retune, so it is bumpless (the spring's law blends, a new mode fades in from the
//! last command), and so is the return to the configured mode. A link configured off stays
//! off: a reflex never energises a valve that was not driving.
//!
//! [`Params`]: super::params::Params

use super::config::{ContactConfig, LinkConfig, Others, Reflex, SafetyConfig};
use super::link::LinkParams;
use crate::contract::LinkMode;
use crate::control::force::ControllerKind;
use crate::control::spring::RestPoint;

/// One link's reflexes, built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReflexLinks {
    /// The soft spring.
    pub give: LinkParams,
    /// The stiff spring.
    pub hold: LinkParams,
    /// The configured parameters with the valve neutral.
    pub neutral: LinkParams,
}

/// A link's configuration turned into a spring on `arc` of `ks` around a rest point set at
/// run time, within `force_limit_n`.
pub fn spring_config(l: &LinkConfig, ks: f64, force_limit_n: f64) -> LinkConfig {
    LinkConfig {
        mode: LinkMode::Spring,
        controller: ControllerKind::Arc,
        ks_n_per_m: ks,
        x0_mm: 0.0,
        x0_amp_mm: 0.0,
        x0_freq_hz: 0.0,
        x0: RestPoint::Own,
        force_limit_n,
        ident: None,
        // it holds the rod where it is: no swing to predict
        allow_past_soft_limit: true,
        ..*l
    }
}

/// The give and hold springs' configurations for link `n`.
pub fn configs(c: &ContactConfig, s: &SafetyConfig, l: &LinkConfig, n: usize) -> [LinkConfig; 2] {
    [
        spring_config(l, c.give_ks_n_per_m[n], c.give_force_n[n]),
        spring_config(l, s.ks_max_n_per_m, l.force_limit_n),
    ]
}

impl ReflexLinks {
    /// Link `n`'s parameters for a reflex, its rest point at `x_m` (where the rod is now);
    /// `None` for `report` (nothing changes).
    pub fn acting(&self, reflex: Reflex, x_m: f64) -> Option<LinkParams> {
        let mut p = match reflex {
            Reflex::Give => self.give,
            Reflex::Hold => self.hold,
            Reflex::Neutral => return Some(self.neutral),
            Reflex::Report => return None,
        };
        p.spring.x0_m = x_m.clamp(-0.1, 0.1);
        Some(p)
    }

    /// What a link not in contact does: hold where it is, or nothing.
    pub fn beside(&self, others: Others, x_m: f64) -> Option<LinkParams> {
        match others {
            Others::Hold => self.acting(Reflex::Hold, x_m),
            Others::Swim => None,
        }
    }
}

/// The neutral link: the configured parameters, mode off.
pub fn neutral(p: &LinkParams) -> LinkParams {
    LinkParams {
        mode: LinkMode::Off,
        ..*p
    }
}
