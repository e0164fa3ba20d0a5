//! A link's identification experiment (`ident` mode): the valve command is a
//! position hold (the link's position loop on the rod position the experiment started at)
//! plus a bounded excitation ([`crate::control::excitation`]); at the end the link returns to
//! the mode in `then`, bumplessly.
//!
//! The excitation's gain adapts to the room the rod has. The rod's swing about the hold point
//! (its distance from it and its speed over the excitation's lowest frequency now, so a swing
//! is seen at its zero crossing, a quarter cycle before its peak), divided by the gain it ran
//! at, estimates the swing of the full excitation (a peak that decays over [`RELEASE_S`]); the
//! gain is cut, over [`ATTACK_S`], so that estimate stays within [`ROOM_FRACTION`] of the room
//! (`max_excursion_mm`, or the distance from the hold point to 1 mm inside the nearer soft
//! limit, whichever is smaller). A plant with a
//! larger valve or a softer oil column than the defaults were chosen on gets a smaller
//! excitation where its response is largest (the chirp's low frequencies) instead of an
//! aborted experiment; the fit reads the valve command sent, so the cut costs only signal.
//!
//! Safety, besides the output gate every mode has (soft position limit, force limit,
//! saturation, slew): the experiment never lets the rod wander. When the rod leaves
//! `max_excursion_mm` around the hold point, or comes within [`LIMIT_MARGIN_M`] of the soft
//! position limit, the excitation fades out over [`FADE_OUT_S`] with the hold still closed,
//! and the experiment ends as aborted. A fault or the e-stop (the link no longer allowed to
//! drive) ends it at once, neutral, as aborted. Pure state machine, no allocation.

use serde::{Deserialize, Serialize};

use crate::contract::IdentStatus;
use crate::contract::LinkMode;
use crate::control::excitation::{Excitation, ExcitationConfig};
use crate::validate::{positive, InvalidParam};

/// The excitation fades out over this when the rod goes too far, s.
pub const FADE_OUT_S: f64 = 0.1;
/// The experiment stops when the rod comes this close to the soft position limit, m.
pub const LIMIT_MARGIN_M: f64 = 1.0e-3;
/// The excitation is scaled so the rod's excursion stays within this share of its room.
pub const ROOM_FRACTION: f64 = 0.6;
/// The gain is cut with this time constant, s.
pub const ATTACK_S: f64 = 0.02;
/// The estimated full-gain excursion decays (and the gain recovers) with this time constant, s.
pub const RELEASE_S: f64 = 3.0;
/// The gain the excursion is divided by is never taken below this (the rod's own noise and
/// the hold's error are not the excitation's).
const GAIN_FLOOR: f64 = 0.05;
/// The swing's speed is read over at least this frequency, Hz.
const SWING_MIN_HZ: f64 = 0.1;

/// `[link.ident]`: what `ident` mode runs. One flat table: the excitation's keys beside the
/// experiment's own; unknown keys are errors ([`crate::flat`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IdentConfig {
    /// The excitation.
    #[serde(flatten)]
    pub excitation: ExcitationConfig,
    /// Largest rod excursion from the hold point before the experiment stops, mm.
    pub max_excursion_mm: f64,
    /// The mode the link runs once the experiment is over (`finctl ident`: the mode it ran
    /// before).
    pub then: LinkMode,
}

/// The experiment's own keys of `[link.ident]`, as read before they join the excitation's.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct OwnKeys {
    #[serde(default = "d_excursion")]
    max_excursion_mm: f64,
    #[serde(default = "d_then")]
    then: LinkMode,
}

impl<'de> Deserialize<'de> for IdentConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        crate::flat::split(d).map(|(own, excitation): (OwnKeys, _)| Self {
            excitation,
            max_excursion_mm: own.max_excursion_mm,
            then: own.then,
        })
    }
}

fn d_excursion() -> f64 {
    10.0
}
fn d_then() -> LinkMode {
    LinkMode::Off
}

impl Default for IdentConfig {
    fn default() -> Self {
        Self::from_excitation(ExcitationConfig::default())
    }
}

impl IdentConfig {
    /// An experiment with this excitation and the default excursion and `then`.
    pub fn from_excitation(excitation: ExcitationConfig) -> Self {
        Self {
            excitation,
            max_excursion_mm: d_excursion(),
            then: d_then(),
        }
    }

    /// Check every field against the valve saturation and the soft position limit.
    pub fn validate(&self, u_max: f64, soft_limit_mm: f64) -> Result<(), InvalidParam> {
        self.excitation.validate(u_max)?;
        positive("max_excursion_mm", self.max_excursion_mm, soft_limit_mm)?;
        if self.then == LinkMode::Ident {
            return Err(InvalidParam::new(
                "then",
                "ident",
                "off, position, force or spring",
            ));
        }
        Ok(())
    }
}

/// A built experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentParams {
    /// As configured.
    pub cfg: IdentConfig,
    /// The excitation.
    pub exc: Excitation,
    /// Soft position limit of the output gate, m.
    pub soft_limit_m: f64,
}

impl IdentParams {
    /// Build from a configuration.
    pub fn new(cfg: IdentConfig, u_max: f64, soft_limit_mm: f64) -> Result<Self, InvalidParam> {
        cfg.validate(u_max, soft_limit_mm)?;
        Ok(Self {
            cfg,
            exc: Excitation::new(cfg.excitation, u_max)?,
            soft_limit_m: soft_limit_mm * 1e-3,
        })
    }
}

/// A running (or finished) experiment.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IdentRun {
    /// Where it is.
    pub status: IdentStatus,
    /// The generation that started it.
    pub generation: u64,
    /// Time into it, s.
    pub elapsed_s: f64,
    /// The rod position held, m (taken in its first cycle).
    pub hold_m: Option<f64>,
    /// The excitation's gain, 1 until it fades out.
    fade: f64,
    /// The excitation's gain from the room the rod has (1: the full excitation).
    pub gain: f64,
    /// The estimated swing of the full excitation, m.
    full_excursion_m: f64,
    /// Why it is fading out.
    stopping: Option<IdentStatus>,
    /// The excitation in the last command.
    pub excitation: f64,
}

/// One cycle of an experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentStep {
    /// The position to hold, m.
    pub hold_m: f64,
    /// The valve command to add to the hold's.
    pub excitation: f64,
    /// Over this cycle, with this status.
    pub ended: Option<IdentStatus>,
}

impl IdentRun {
    /// A new experiment, to start at the link's next driving cycle.
    pub fn armed(generation: u64) -> Self {
        Self {
            status: IdentStatus::Running,
            generation,
            fade: 1.0,
            gain: 1.0,
            ..Self::default()
        }
    }

    /// End it now (a fault, the e-stop, the operator).
    pub fn abort(&mut self, why: IdentStatus) {
        if self.status == IdentStatus::Running {
            self.status = why;
            self.excitation = 0.0;
        }
    }

    /// One cycle at rod position `x`, m, and velocity `v`, m/s.
    pub fn step(&mut self, p: &IdentParams, x: f64, v: f64, dt: f64) -> IdentStep {
        let hold = *self.hold_m.get_or_insert(x);
        let off_hold = (x - hold).abs() > p.cfg.max_excursion_mm * 1e-3;
        let near_limit = x.abs() > p.soft_limit_m - LIMIT_MARGIN_M;
        if self.stopping.is_none() && (off_hold || near_limit) {
            self.stopping = Some(IdentStatus::AbortedPosition);
        }
        if self.stopping.is_some() {
            self.fade = (self.fade - dt / FADE_OUT_S).max(0.0);
        }
        // the swing the rod is on: its distance from the hold and its speed over the
        // excitation's lowest frequency now
        let w = std::f64::consts::TAU * p.exc.lowest_hz(self.elapsed_s).max(SWING_MIN_HZ);
        let swing = (x - hold).hypot(v / w);
        self.adapt(swing, room(p, hold), dt);
        self.excitation = self.fade * self.gain * p.exc.value(self.elapsed_s);
        self.elapsed_s += dt;
        let ended = match self.stopping {
            Some(why) if self.fade <= 1e-9 => Some(why),
            None if self.elapsed_s >= p.cfg.excitation.duration_s => Some(IdentStatus::Done),
            _ => None,
        };
        if let Some(s) = ended {
            self.status = s;
        }
        IdentStep {
            hold_m: hold,
            excitation: self.excitation,
            ended,
        }
    }

    /// Scale the excitation to the room: `swing` is the amplitude of the rod's swing about
    /// the hold point now, `room` how far it may go (the nearer side), m.
    fn adapt(&mut self, swing: f64, room: f64, dt: f64) {
        if !swing.is_finite() {
            // a position or velocity that is not a number: nothing more is sent
            self.gain = 0.0;
            self.full_excursion_m = f64::INFINITY;
            return;
        }
        // divided by the gain now, not the larger one the swing was driven at: the estimate
        // errs large while the gain falls, so the cut overshoots (less signal, never less room)
        let full = swing / self.gain.max(GAIN_FLOOR);
        self.full_excursion_m = full.max(self.full_excursion_m * (1.0 - dt / RELEASE_S));
        let want = if self.full_excursion_m > 0.0 {
            (ROOM_FRACTION * room.max(0.0) / self.full_excursion_m).min(1.0)
        } else {
            1.0
        };
        self.gain += if want < self.gain {
            (want - self.gain) * (dt / ATTACK_S).min(1.0)
        } else {
            want - self.gain
        };
    }
}

/// How far the rod may go from `hold` before the experiment stops, on the nearer side, m.
fn room(p: &IdentParams, hold: f64) -> f64 {
    (p.cfg.max_excursion_mm * 1e-3).min(p.soft_limit_m - LIMIT_MARGIN_M - hold.abs())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> IdentParams {
        let cfg = IdentConfig {
            excitation: ExcitationConfig {
                duration_s: 4.0,
                ..ExcitationConfig::default()
            },
            then: LinkMode::Spring,
            ..IdentConfig::default()
        };
        IdentParams::new(cfg, 1.0, 13.0).unwrap()
    }

    #[test]
    fn an_experiment_runs_its_duration_then_ends_done() {
        let p = params();
        let mut r = IdentRun::armed(7);
        let mut n = 0;
        let end = loop {
            n += 1;
            let s = r.step(&p, 1e-3, 0.0, 0.0025);
            assert!(s.excitation.abs() <= p.cfg.excitation.peak() && s.hold_m == 1e-3);
            if let Some(e) = s.ended {
                break e;
            }
        };
        assert_eq!(end, IdentStatus::Done);
        assert!((1600..=1601).contains(&n), "{n}");
        assert_eq!(r.generation, 7);
    }

    #[test]
    fn leaving_the_excursion_fades_the_excitation_out_and_aborts() {
        let p = params();
        let mut r = IdentRun::armed(1);
        for _ in 0..400 {
            assert!(r.step(&p, 0.0, 0.0, 0.0025).ended.is_none());
        }
        let mut steps = 0;
        let mut last = f64::INFINITY;
        let end = loop {
            steps += 1;
            let s = r.step(&p, 11e-3, 0.0, 0.0025);
            assert!(s.excitation.abs() <= last.max(0.3));
            last = s.excitation.abs();
            if let Some(e) = s.ended {
                assert_eq!(s.excitation, 0.0);
                break e;
            }
        };
        assert_eq!(end, IdentStatus::AbortedPosition);
        assert_eq!(steps, 40);
    }

    #[test]
    fn near_the_soft_limit_it_stops_too() {
        let p = params();
        let mut r = IdentRun::armed(1);
        r.step(&p, 11.5e-3, 0.0, 0.0025);
        let end = (0..100).find_map(|_| r.step(&p, 12.5e-3, 0.0, 0.0025).ended);
        assert_eq!(end, Some(IdentStatus::AbortedPosition));
    }

    /// The experiment on a rod whose speed is `kq` times the excitation, held at 4 rad/s from
    /// `start`: how it ended, the farthest the rod went from the hold and the least gain.
    fn on_a_rod(kq: f64, start: f64) -> (IdentStatus, f64, f64) {
        let p = params();
        let mut r = IdentRun::armed(1);
        let (mut x, dt) = (start, 0.0025);
        let (mut far, mut least) = (0.0f64, 1.0f64);
        loop {
            let v = kq * r.excitation - 4.0 * (x - start);
            x += v * dt;
            far = far.max((x - start).abs());
            let s = r.step(&p, x, v, dt);
            least = least.min(r.gain);
            if let Some(e) = s.ended {
                return (e, far, least);
            }
        }
    }

    #[test]
    fn a_rod_with_room_gets_the_whole_excitation() {
        let (end, far, least) = on_a_rod(0.6, 0.0);
        assert_eq!(end, IdentStatus::Done);
        assert!(far > 3.0e-3 && far < 6.0e-3, "{far}");
        assert_eq!(least, 1.0);
    }

    #[test]
    fn the_excitation_is_cut_to_the_room_the_rod_has() {
        // three times the speed: the full excitation would swing it past max_excursion_mm
        let (end, far, least) = on_a_rod(1.8, 0.0);
        assert_eq!(end, IdentStatus::Done, "{far}");
        assert!(far <= 0.8 * 10.0e-3, "{far}");
        assert!(least < 0.6, "{least}");
        // held 8 mm out, 4 mm from where the experiment stops: the room is the nearer side's
        let (end, far, least) = on_a_rod(0.6, 8.0e-3);
        assert_eq!(end, IdentStatus::Done, "{far}");
        assert!(far < 0.8 * 4.0e-3 && least < 0.9, "{far} {least}");
    }

    #[test]
    fn a_velocity_that_is_not_a_number_stops_the_excitation() {
        let p = params();
        let mut r = IdentRun::armed(1);
        for _ in 0..100 {
            r.step(&p, 0.0, 0.0, 0.0025);
        }
        assert!(r.gain > 0.99);
        let s = r.step(&p, 0.0, f64::NAN, 0.0025);
        assert_eq!((r.gain, s.excitation), (0.0, 0.0));
        r.step(&p, 0.0, 0.0, 0.0025);
        assert_eq!(r.gain, 0.0);
    }

    #[test]
    fn bad_settings_name_their_field() {
        let c = IdentConfig {
            then: LinkMode::Ident,
            ..IdentConfig::default()
        };
        assert_eq!(c.validate(1.0, 13.0).unwrap_err().field, "then");
        let c = IdentConfig {
            max_excursion_mm: 14.0,
            ..IdentConfig::default()
        };
        assert_eq!(c.validate(1.0, 13.0).unwrap_err().field, "max_excursion_mm");
        let c = IdentConfig::from_excitation(ExcitationConfig {
            amp: 0.5,
            ..ExcitationConfig::default()
        });
        assert_eq!(c.validate(0.4, 13.0).unwrap_err().field, "amp");
    }
}
