//! The ringing check: an identification chirp on one link while the configuration's other
//! loops hold the tail still (swim off, springs at their rest points, force references
//! constant), run as on the vehicle ([`super::ident_run`]), and how long each other link's
//! error takes after the chirp to settle into a band of ten times its sensor's noise; the
//! same after one position link swims its wave at full amplitude and stops ([`swim_beside`]).
//! The test of `tests/ident.rs`, `finsim margins --chirp` and the control report run it. Off
//! the real-time path.

use serde::Serialize;

use super::ident_run::{record, record_switching, with_experiment};
use super::SimError;
use crate::contract::{IdentStatus, LinkMode};
use crate::control::excitation::ExcitationConfig;
use crate::daemon::config::Config;
use crate::daemon::ident::IdentConfig;
use crate::model::PlantParams;

/// Band of a position loop's error, m: ten times the DVRT's noise on `vcuuv` (5 um rms).
pub const POSITION_BAND_M: f64 = 50e-6;
/// Band of a force loop's error, N: ten times the load cell's noise on `vcuuv` (1 N rms).
pub const FORCE_BAND_N: f64 = 10.0;

/// How one held link came out of an excitation of another.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Settling {
    /// The held link, 1..=4.
    pub link: usize,
    /// Its mode.
    pub mode: &'static str,
    /// Seconds from the excitation's end until its error stays in the band (0: never out of it).
    pub settle_s: f64,
    /// Largest error during the excitation, in the band's unit (m or N).
    pub peak_during: f64,
    /// Largest error over the record's last second.
    pub peak_last_s: f64,
    /// The band.
    pub band: f64,
}

/// One excitation's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChirpOutcome {
    /// The excited link, 1..=4.
    pub link: usize,
    /// The excitation's signal (chirp, multisine, steps).
    pub signal: &'static str,
    /// How its experiment ended.
    pub status: &'static str,
    /// Every other link that runs a loop (off links are left out).
    pub held: Vec<Settling>,
}

/// `cfg` held still: no swim, springs at their rest points, constant force references, and
/// a link configured in an experiment in the mode it returns to (the check runs its own).
pub fn still(cfg: &Config) -> Config {
    let mut c = cfg.clone();
    c.swim.freq_hz = 0.0;
    c.swim.amp_deg = [0.0; 4];
    for l in &mut c.link {
        l.x0_amp_mm = 0.0;
        l.force_amp_n = 0.0;
        if let (LinkMode::Ident, Some(i)) = (l.mode, l.ident) {
            l.mode = i.then;
            l.ident = None;
        }
    }
    c
}

/// The excitation `exc` on link `link` (0-based) of `cfg` held still, on `plant`, recorded until
/// `tail_s` after it ends.
pub fn chirp_beside(
    cfg: &Config,
    plant: PlantParams,
    link: usize,
    exc: ExcitationConfig,
    tail_s: f64,
    seed: u64,
) -> Result<ChirpOutcome, SimError> {
    let exp = IdentConfig {
        excitation: exc,
        ..IdentConfig::default()
    };
    let run = with_experiment(&still(cfg), link, exp);
    run.validate()
        .map_err(|e| SimError::Setup(format!("the experiment on link {}: {e}", link + 1)))?;
    let r = record(&run, plant, seed, tail_s)?;
    let dt = run.period_s();
    let end = r.after.min(r.states.len());
    let held = (0..4)
        .filter(|&k| k != link)
        .filter_map(|k| settling(&r.states, &run, k, end, dt))
        .collect();
    Ok(ChirpOutcome {
        link: link + 1,
        signal: exc.signal.name(),
        status: r.status.name(),
        held,
    })
}

/// Position link `link` (0-based) of `cfg` swims its configured wave (`swim.freq_hz`, its
/// `swim.amp_deg`) for `swim_s` while the others hold the tail still, then stops (its
/// amplitude to 0 over the swim's own ramp); each other link's settling after the ramp,
/// `tail_s` recorded after it.
pub fn swim_beside(
    cfg: &Config,
    plant: PlantParams,
    link: usize,
    (swim_s, tail_s): (f64, f64),
    seed: u64,
) -> Result<ChirpOutcome, SimError> {
    let held = still(cfg);
    if held.link[link].mode != LinkMode::Position || cfg.swim.amp_deg[link] <= 0.0 {
        return Err(SimError::Setup(format!(
            "link {} does not swim: the swim check needs a position link with an amplitude",
            link + 1
        )));
    }
    // stopped as an operator stops it (`finctl swim --amp-deg 0,0,0,0`): the frequency stays
    let mut stop = held.clone();
    stop.swim.freq_hz = cfg.swim.freq_hz;
    let mut swim = stop.clone();
    swim.swim.amp_deg[link] = cfg.swim.amp_deg[link];
    let ramp = crate::daemon::link::BLEND_S;
    let states = record_switching(
        (&swim, &stop),
        plant,
        seed,
        (swim_s, swim_s + ramp + tail_s),
    )?;
    let dt = held.period_s();
    let end = (((swim_s + ramp) / dt).round() as usize).min(states.len());
    Ok(ChirpOutcome {
        link: link + 1,
        signal: "swim",
        status: IdentStatus::Done.name(),
        held: (0..4)
            .filter(|&k| k != link)
            .filter_map(|k| settling(&states, &held, k, end, dt))
            .collect(),
    })
}

/// Held link `k`'s settling after the excitation ended at cycle `end`; `None` when it runs
/// no loop.
fn settling(
    states: &[crate::contract::CycleState],
    cfg: &Config,
    k: usize,
    end: usize,
    dt: f64,
) -> Option<Settling> {
    let mode = cfg.link[k].mode;
    let (band, error): (f64, Box<dyn Fn(usize) -> f64>) = match mode {
        LinkMode::Off | LinkMode::Ident => return None,
        LinkMode::Position => (
            POSITION_BAND_M,
            Box::new(|i: usize| {
                let l = &states[i].links[k];
                (l.reference - l.position_m).abs()
            }),
        ),
        LinkMode::Force | LinkMode::Spring => (
            FORCE_BAND_N,
            Box::new(|i: usize| states[i].links[k].error_n.abs()),
        ),
    };
    let n = states.len();
    let peak = |a: usize, b: usize| (a..b).map(&error).fold(0.0, f64::max);
    let last = (end..n).rev().find(|&i| error(i) > band);
    let last_s = (1.0 / dt).round() as usize;
    Some(Settling {
        link: k + 1,
        mode: mode.name(),
        settle_s: last.map_or(0.0, |i| (i + 1 - end) as f64 * dt),
        peak_during: peak(0, end),
        peak_last_s: peak(n.saturating_sub(last_s), n),
        band,
    })
}

/// Whether the status is a completed experiment.
pub fn completed(status: &str) -> bool {
    status == IdentStatus::Done.name()
}
