//! An identification experiment run in-process, as on the vehicle: the daemon's own loop
//! ([`run_cycle`] over its [`Params`]) against the emulator's nodes in lock-step
//! ([`LocalBus`]), every cycle's [`CycleState`] kept as finlog would log it. `finsim ident`
//! and `tools/ident-report` run it on plants the fit has not seen; the vcan test runs the same
//! chain as processes.

use std::time::{Duration, Instant};

use super::SimError;
use crate::contract::LinkMode;
use crate::contract::{CycleState, IdentStatus};
use crate::daemon::config::Config;
use crate::daemon::cycle::{run_cycle, Daemon, LockstepClock, Params};
use crate::daemon::fault::Requests;
use crate::daemon::ident::IdentConfig;
use crate::emu::{EmuConfig, Emulator, LocalBus, Watchdog};
use crate::model::PlantParams;

/// A recorded experiment.
#[derive(Debug, Clone)]
pub struct IdentRecord {
    /// Every cycle's state, from the first.
    pub states: Vec<CycleState>,
    /// How the experiment ended.
    pub status: IdentStatus,
    /// Index in `states` of the first cycle after the experiment ended.
    pub after: usize,
}

/// `cfg` with link `link` (0-based) running `exp` from the start and then its configured mode.
pub fn with_experiment(cfg: &Config, link: usize, exp: IdentConfig) -> Config {
    let mut c = cfg.clone();
    let l = &mut c.link[link];
    let then = if l.mode == LinkMode::Ident {
        exp.then
    } else {
        l.mode
    };
    l.ident = Some(IdentConfig { then, ..exp });
    l.mode = LinkMode::Ident;
    c
}

/// Run `cfg` (one link in `ident` mode) against `plant` until that link's experiment ends,
/// then `tail_s` more. Fails when the configuration does not build or no experiment ends
/// within its duration and a margin.
pub fn record(
    cfg: &Config,
    plant: PlantParams,
    seed: u64,
    tail_s: f64,
) -> Result<IdentRecord, SimError> {
    record_after(cfg, plant, seed, 0.0, tail_s)
}

/// [`record`], the experiment started `lead_s` into the run, as an operator starts one on a
/// running link (`finctl ident`): until then the link runs its `then` mode.
pub fn record_after(
    cfg: &Config,
    plant: PlantParams,
    seed: u64,
    lead_s: f64,
    tail_s: f64,
) -> Result<IdentRecord, SimError> {
    let link = ident_link(cfg)?;
    let duration = cfg.link[link]
        .ident
        .map_or(0.0, |i| i.excitation.duration_s);
    let params = Params::build(cfg).map_err(|e| SimError::Setup(e.to_string()))?;
    let dt = params.dt;
    let mut bus = lockstep_bus(plant, seed);
    let mut clock = LockstepClock {
        timeout: Duration::from_millis(1),
    };
    let limit = ((lead_s + duration + 5.0 + tail_s) / dt).ceil() as u64;
    let tail = (tail_s / dt).ceil() as u64;
    let mut states = Vec::with_capacity(limit as usize);
    let (mut d, lead) = lead_in(cfg, link, lead_s, params)?;
    let mut ended: Option<(IdentStatus, u64)> = None;
    for k in 0..limit {
        if k == lead && lead > 0 {
            let p = Params::build(cfg).map_err(|e| SimError::Setup(e.to_string()))?;
            d.apply(Box::new(p));
        }
        let r = run_cycle(
            &mut d,
            &mut bus,
            &mut clock,
            &mut states,
            Requests::default(),
            Instant::now(),
            false,
        );
        let st = IdentStatus::from_code(r.state.links[link].ident.status);
        if let (None, Some(s)) = (ended, st) {
            if s.ended() {
                ended = Some((s, k));
            }
        }
        if let Some((_, at)) = ended {
            if k >= at + tail {
                break;
            }
        }
    }
    let (status, at) = ended.ok_or_else(|| {
        SimError::Setup(format!(
            "link {}: the experiment did not end within {:.0} s",
            link + 1,
            limit as f64 * dt
        ))
    })?;
    Ok(IdentRecord {
        states,
        status,
        after: at as usize + 1,
    })
}

/// `first` against `plant` for `switch_s`, then `then` (swapped in between two cycles, as a
/// reload or `finctl set` does), until `total_s`: every cycle's state.
pub fn record_switching(
    (first, then): (&Config, &Config),
    plant: PlantParams,
    seed: u64,
    (switch_s, total_s): (f64, f64),
) -> Result<Vec<CycleState>, SimError> {
    let build = |c: &Config| Params::build(c).map_err(|e| SimError::Setup(e.to_string()));
    let params = build(first)?;
    let dt = params.dt;
    let mut bus = lockstep_bus(plant, seed);
    let mut clock = LockstepClock {
        timeout: Duration::from_millis(1),
    };
    let mut d = Daemon::new(Box::new(params), Instant::now());
    let switch = (switch_s / dt).round() as u64;
    let total = (total_s / dt).round() as u64;
    let mut states = Vec::with_capacity(total as usize);
    for k in 0..total {
        if k == switch {
            d.apply(Box::new(build(then)?));
        }
        let now = Instant::now();
        run_cycle(
            &mut d,
            &mut bus,
            &mut clock,
            &mut states,
            Requests::default(),
            now,
            false,
        );
    }
    Ok(states)
}

/// The daemon the run starts with and the cycle its experiment is asked for: with a lead,
/// on `then`'s parameters (the experiment not yet asked); without, on `params`.
fn lead_in(
    cfg: &Config,
    link: usize,
    lead_s: f64,
    params: Params,
) -> Result<(Daemon, u64), SimError> {
    let lead = (lead_s.max(0.0) / params.dt).round() as u64;
    if lead == 0 {
        return Ok((Daemon::new(Box::new(params), Instant::now()), 0));
    }
    let mut before = cfg.clone();
    let l = &mut before.link[link];
    l.mode = l.ident.map_or(LinkMode::Off, |i| i.then);
    let first = Params::build(&before).map_err(|e| SimError::Setup(e.to_string()))?;
    Ok((Daemon::new(Box::new(first), Instant::now()), lead))
}

/// The first link in `ident` mode (0-based).
fn ident_link(cfg: &Config) -> Result<usize, SimError> {
    cfg.link
        .iter()
        .position(|l| l.mode == LinkMode::Ident)
        .ok_or_else(|| SimError::Setup("no link in ident mode".into()))
}

/// The emulator's nodes on `plant` in lock-step, no faults injected, on an in-process bus.
fn lockstep_bus(plant: PlantParams, seed: u64) -> LocalBus {
    let emu = Emulator::new(
        plant,
        EmuConfig {
            lockstep: true,
            seed,
            faults: vec![],
            watchdog: Watchdog::DEFAULT,
        },
    );
    LocalBus::new(emu)
}
