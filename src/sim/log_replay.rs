//! Replay of a logged run through the daemon's own cycle code, as openpilot's
//! process replay does it: open loop, the plant is the log. Every state finlog logged carries
//! what that cycle's control read (`CycleState::inputs`, schema 6) and the commands it sent
//! (`links[n].u`, `valve_enable`); every file carries the configuration of each generation
//! (`/finforce/config`). [`replay`] rebuilds the daemon's parameters from them, feeds each
//! logged input to [`Daemon::control`] (the function the control thread runs between its
//! receive and its send), applies each configuration change at the cycle the log shows it in
//! force, and compares the commands with the logged ones, bit for bit.
//!
//! With the same code and configuration every command is bit-identical: the determinism check.
//! With another configuration (`--config`) or controller (`--controller`) the differences are
//! what the change would have commanded on the vehicle's own data. A log that does not start at
//! the daemon's first cycle, or has cycles missing, cannot be bit-identical: the daemon's state
//! before the log (observers, adaptation, latched faults) is not in it; the report says so.
//! Offline, not real time: it allocates freely.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::Value;
use thiserror::Error;

use crate::contract::{InputSample, SCHEMA_VERSION};
use crate::control::force::ControllerKind;
use crate::daemon::config::{Config, ConfigError};
use crate::daemon::cycle::{BuildError, Commands, CycleInput, Daemon, Params};
use crate::logger::mcap::{self, LogError};
use crate::model::N_LINKS;

/// Why a replay could not run.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// A log file could not be read.
    #[error(transparent)]
    Log(#[from] LogError),
    /// A file's samples all come before the previous file's (by the daemon's monotonic
    /// clock): the files are not in the order finlog wrote them.
    #[error(
        "{later} (cycles {later_first}..{later_last}) comes before {earlier} (from cycle \
         {earlier_first}): give one run's files in the order finlog wrote them (their names sort \
         so)"
    )]
    OutOfOrder {
        /// The file given first.
        earlier: PathBuf,
        /// Its first cycle.
        earlier_first: u64,
        /// The file given after it.
        later: PathBuf,
        /// Its first cycle.
        later_first: u64,
        /// Its last cycle.
        later_last: u64,
    },
    /// A file holds no state sample.
    #[error("{path}: no /finforce/state sample in it")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A sample was written by another schema (replay needs schema 6's inputs).
    #[error(
        "{path}: sample {index} has schema {found}, replay reads schema {SCHEMA_VERSION} \
         (logs before schema 6 do not carry the cycle's inputs)"
    )]
    Schema {
        /// The file.
        path: PathBuf,
        /// Which sample.
        index: usize,
        /// Its schema.
        found: u64,
    },
    /// A sample lacks a field replay reads, or holds a wrong value there.
    #[error("{path}: sample {index}: field {field} missing or not a valid number")]
    Field {
        /// The file.
        path: PathBuf,
        /// Which sample.
        index: usize,
        /// The field's path in the sample.
        field: String,
    },
    /// The configuration of a generation in force is not in the log.
    #[error(
        "the log has no configuration for generation {generation} (in force from cycle \
         {cycle}): it was written by a finlog before /finforce/config, or finlog attached after \
         it was superseded; give one with --config"
    )]
    NoConfig {
        /// The generation.
        generation: u64,
        /// Its first cycle in the log.
        cycle: u64,
    },
    /// A logged configuration does not parse or validate.
    #[error("the logged configuration of generation {generation}: {err}")]
    BadConfig {
        /// The generation.
        generation: u64,
        /// Why.
        err: Box<ConfigError>,
    },
    /// A configuration does not build into the daemon's parameters.
    #[error("configuration generation {generation}{how}: {err}")]
    Build {
        /// The generation.
        generation: u64,
        /// What replay changed in it (`--controller`), if anything.
        how: String,
        /// Why.
        err: Box<BuildError>,
    },
    /// `--from`/`--to` select no logged cycle.
    #[error("{0}")]
    Window(String),
}

/// One logged cycle: what its control read and what it sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Logged {
    /// Cycle counter.
    pub cycle: u64,
    /// Configuration generation in force.
    pub generation: u64,
    /// Control period, s.
    pub period_s: f64,
    /// What the control read.
    pub inputs: InputSample,
    /// The valve commands sent.
    pub u: [f64; N_LINKS],
    /// The valve enables sent (bit n link n).
    pub enable: u8,
}

/// A logged run: its cycles in order and the configuration of each generation.
#[derive(Debug, Clone, Default)]
pub struct Log {
    /// Every cycle, in file order.
    pub cycles: Vec<Logged>,
    /// Every generation's configuration (TOML), the last one logged for it.
    pub configs: BTreeMap<u64, String>,
    /// Damage found (the sound part before it is used).
    pub damage: Vec<String>,
}

fn number(v: &Value, path: &[&str]) -> Option<f64> {
    let mut x = v;
    for k in path {
        x = match k.parse::<usize>() {
            Ok(i) => x.get(i)?,
            Err(_) => x.get(*k)?,
        };
    }
    x.as_f64()
}

fn parse_sample(v: &Value, path: &Path, index: usize) -> Result<Logged, ReplayError> {
    let field = |f: &str| ReplayError::Field {
        path: path.into(),
        index,
        field: f.into(),
    };
    let num = |f: &str| number(v, &f.split('.').collect::<Vec<_>>()).ok_or_else(|| field(f));
    let int = |f: &str| -> Result<u64, ReplayError> {
        let x = v
            .pointer(&format!("/{}", f.replace('.', "/")))
            .and_then(Value::as_u64);
        x.ok_or_else(|| field(f))
    };
    let byte = |f: &str| int(f).and_then(|x| u8::try_from(x).map_err(|_| field(f)));
    let schema = int("schema")?;
    if schema != u64::from(SCHEMA_VERSION) {
        return Err(ReplayError::Schema {
            path: path.into(),
            index,
            found: schema,
        });
    }
    let per_link = |f: &str| -> Result<[f64; N_LINKS], ReplayError> {
        let mut out = [0.0; N_LINKS];
        for (n, o) in out.iter_mut().enumerate() {
            *o = num(&f.replace('#', &n.to_string()))?;
        }
        Ok(out)
    };
    let mut link_check = [0u8; N_LINKS];
    for (n, c) in link_check.iter_mut().enumerate() {
        *c = byte(&format!("inputs.link_check.{n}"))?;
    }
    let inputs = InputSample {
        force_n: per_link("inputs.force_n.#")?,
        position_m: per_link("inputs.position_m.#")?,
        supply_pa: num("inputs.supply_pa")?,
        gap: u32::try_from(int("inputs.gap")?).map_err(|_| field("inputs.gap"))?,
        present: byte("inputs.present")?,
        valve_bits: byte("inputs.valve_bits")?,
        link_check,
        hpu_check: byte("inputs.hpu_check")?,
        valve_check: byte("inputs.valve_check")?,
        requests: byte("inputs.requests")?,
        neutral: byte("inputs.neutral")?,
        _pad: [0; 2],
    };
    Ok(Logged {
        cycle: int("cycle")?,
        generation: int("generation")?,
        period_s: num("period_s")?,
        inputs,
        u: per_link("links.#.u")?,
        enable: byte("valve_enable")?,
    })
}

/// Read the logged run of `paths` (one run's files, in the order given: finlog's rotated
/// files sort by name).
pub fn load(paths: &[PathBuf]) -> Result<Log, ReplayError> {
    let mut out = Log::default();
    // the file before, and its first wake-up (CLOCK_MONOTONIC, ns): the cycle counter starts
    // again at a restart, the clock does not
    let mut before: Option<(&PathBuf, u64, u64)> = None;
    for path in paths {
        let first = out.cycles.len();
        let mut woke: Option<(u64, u64)> = None;
        // sample by sample: a long run's files never sit in memory as JSON
        let mut bad = None;
        let r = mcap::scan(path, |v| {
            if let Some(t) = v["t_wake_ns"].as_u64() {
                woke = Some((woke.map_or(t, |w| w.0), t));
            }
            match parse_sample(&v, path, out.cycles.len() - first) {
                Ok(c) => {
                    out.cycles.push(c);
                    ControlFlow::Continue(())
                }
                Err(e) => {
                    bad = Some(e);
                    ControlFlow::Break(())
                }
            }
        })?;
        if let Some(e) = bad {
            return Err(e);
        }
        if r.samples == 0 {
            return Err(ReplayError::Empty { path: path.clone() });
        }
        let (f, l) = (
            out.cycles[first].cycle,
            out.cycles[out.cycles.len() - 1].cycle,
        );
        if let (Some((earlier, e, e_woke)), Some((_, last_woke))) = (before, woke) {
            if last_woke < e_woke {
                return Err(ReplayError::OutOfOrder {
                    earlier: earlier.clone(),
                    earlier_first: e,
                    later: path.clone(),
                    later_first: f,
                    later_last: l,
                });
            }
        }
        before = woke.map(|(w, _)| (path, f, w));
        out.configs.extend(r.configs);
        if let Some(d) = r.damage {
            out.damage.push(format!("{}: {d}", path.display()));
        }
    }
    Ok(out)
}

/// What to change in the replay.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Run with this configuration throughout instead of the logged ones (the logged
    /// configuration changes are then not applied).
    pub config: Option<Config>,
    /// Run every link on this force controller (in every generation's configuration).
    pub controller: Option<ControllerKind>,
    /// Compare from this time, s since the daemon's start (the cycles before it still run:
    /// the daemon's state builds up through them).
    pub from_s: Option<f64>,
    /// Stop after this time, s since the daemon's start.
    pub to_s: Option<f64>,
}

/// One link's comparison over the window.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkDiff {
    /// Cycles whose command differs in any bit.
    pub differing: u64,
    /// Cycles whose valve enable differs.
    pub enable_differing: u64,
    /// RMS of the logged command.
    pub logged_rms: f64,
    /// RMS of (replayed - logged).
    pub diff_rms: f64,
    /// Largest |replayed - logged| and the time it happened, s.
    pub diff_max: (f64, f64),
}

/// What a replay found.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Cycles run through the daemon's code.
    pub run: u64,
    /// Cycles compared (inside the window).
    pub compared: u64,
    /// The first and last cycle compared.
    pub span: Option<(u64, u64)>,
    /// Per link.
    pub links: [LinkDiff; N_LINKS],
    /// The first cycle (and link) whose command differs.
    pub first_difference: Option<(u64, usize)>,
    /// Configuration changes applied (generation, first cycle).
    pub generations: Vec<(u64, u64)>,
    /// What limits the comparison (log start, gaps, restarts, damage, overrides).
    pub notes: Vec<String>,
    /// Per compared cycle: time s, then per link (logged, replayed) command.
    pub series: Vec<(f64, [(f64, f64); N_LINKS])>,
}

impl Report {
    /// Every compared command and enable is bit-identical.
    pub fn identical(&self) -> bool {
        self.compared > 0
            && self
                .links
                .iter()
                .all(|l| l.differing == 0 && l.enable_differing == 0)
    }
}

/// The daemon's parameters for generation `g` of the log, with the options applied.
fn params_for(log: &Log, g: u64, cycle: u64, opts: &Options) -> Result<Params, ReplayError> {
    let mut cfg = match &opts.config {
        Some(c) => c.clone(),
        None => {
            let text = log.configs.get(&g).ok_or(ReplayError::NoConfig {
                generation: g,
                cycle,
            })?;
            Config::from_toml(text, &format!("generation {g}")).map_err(|err| {
                ReplayError::BadConfig {
                    generation: g,
                    err: Box::new(err),
                }
            })?
        }
    };
    let mut how = String::new();
    if let Some(k) = opts.controller {
        for l in &mut cfg.link {
            l.controller = k;
        }
        how = format!(" with every link on {}", k.name());
    }
    let mut p = Params::build(&cfg).map_err(|err| ReplayError::Build {
        generation: g,
        how,
        err: Box::new(err),
    })?;
    p.generation = g;
    Ok(p)
}

/// Replay `log` through the daemon's code.
pub fn replay(log: &Log, opts: &Options) -> Result<Report, ReplayError> {
    let Some(first) = log.cycles.first() else {
        return Err(ReplayError::Window("the log holds no cycle".into()));
    };
    let mut rep = Report {
        notes: log.damage.clone(),
        ..Report::default()
    };
    let dt = first.period_s;
    let (from, to) = window(log, first, opts)?;
    push_start_notes(&mut rep.notes, log, first, opts);
    let mut d = Daemon::new(
        Box::new(params_for(log, first.generation, first.cycle, opts)?),
        Instant::now(),
    );
    d.skip_to(first.cycle);
    let mut generation = first.generation;
    let mut sums = [(0.0f64, 0.0f64); N_LINKS];
    for (k, c) in log.cycles.iter().enumerate() {
        if c.cycle > to {
            break;
        }
        if k > 0 && c.cycle != d.cycles() {
            rep.notes.push(discontinuity(k, c.cycle, d.cycles()));
            break;
        }
        if c.generation != generation && opts.config.is_none() {
            let old = d.apply(Box::new(params_for(log, c.generation, c.cycle, opts)?));
            drop(old);
            rep.generations.push((c.generation, c.cycle));
            generation = c.generation;
        }
        let cmds = d.control(&CycleInput::from_sample(&c.inputs));
        rep.run += 1;
        if c.cycle < from {
            continue;
        }
        compare(&mut rep, &mut sums, c, &cmds, c.cycle as f64 * dt);
    }
    let m = rep.compared.max(1) as f64;
    for n in 0..N_LINKS {
        rep.links[n].logged_rms = (sums[n].0 / m).sqrt();
        rep.links[n].diff_rms = (sums[n].1 / m).sqrt();
    }
    Ok(rep)
}

/// The (first, last) cycles `--from`/`--to` select; an error when they select none logged.
fn window(log: &Log, first: &Logged, opts: &Options) -> Result<(u64, u64), ReplayError> {
    let dt = first.period_s;
    let from = opts.from_s.map_or(0, |s| (s / dt).round().max(0.0) as u64);
    let to = opts
        .to_s
        .map_or(u64::MAX, |s| (s / dt).round().max(0.0) as u64);
    let last = log.cycles.last().map_or(0, |l| l.cycle);
    if from > last || to < first.cycle || from > to {
        return Err(ReplayError::Window(format!(
            "--from/--to select no cycle: the log holds cycles {}..={last} ({:.3}..={:.3} s)",
            first.cycle,
            first.cycle as f64 * dt,
            last as f64 * dt
        )));
    }
    Ok((from, to))
}

/// Notes known before replay starts: a log that starts late, logged changes `--config` replaces.
fn push_start_notes(notes: &mut Vec<String>, log: &Log, first: &Logged, opts: &Options) {
    let dt = first.period_s;
    if first.cycle != 0 {
        notes.push(format!(
            "the log starts at cycle {} ({:.3} s), not at the daemon's start: its state before \
             that (observers, adaptation, faults) is not logged and the replay starts fresh \
             there, so the commands differ at least until its estimators settle",
            first.cycle,
            first.cycle as f64 * dt
        ));
    }
    if opts.config.is_some() {
        let changes = log
            .cycles
            .windows(2)
            .filter(|w| w[1].generation != w[0].generation)
            .count();
        if changes > 0 {
            notes.push(format!(
                "{changes} logged configuration change(s) not applied: --config replaces them"
            ));
        }
    }
}

/// Why replay stops at sample `k` (cycle `cycle`, `expected` due): a restart or lost cycles.
fn discontinuity(k: usize, cycle: u64, expected: u64) -> String {
    if cycle < expected {
        format!(
            "the daemon restarted at sample {k} (cycle {cycle} after {}): replay stops there",
            expected - 1
        )
    } else {
        format!(
            "cycles {expected}..={} are missing from the log (finlog lost them): replay stops \
             there",
            cycle - 1
        )
    }
}

/// Compare one cycle's replayed commands with the logged ones, into the report and the sums.
fn compare(
    rep: &mut Report,
    sums: &mut [(f64, f64); N_LINKS],
    c: &Logged,
    cmds: &Commands,
    t: f64,
) {
    let mut pair = [(0.0, 0.0); N_LINKS];
    for n in 0..N_LINKS {
        let (logged, got) = (c.u[n], cmds.outs[n].u);
        let l = &mut rep.links[n];
        if logged.to_bits() != got.to_bits() {
            l.differing += 1;
            rep.first_difference.get_or_insert((c.cycle, n));
        }
        if (c.enable >> n & 1 == 1) != cmds.enable[n] {
            l.enable_differing += 1;
            rep.first_difference.get_or_insert((c.cycle, n));
        }
        let e = got - logged;
        sums[n].0 += logged * logged;
        sums[n].1 += e * e;
        if e.abs() > l.diff_max.0 {
            l.diff_max = (e.abs(), t);
        }
        pair[n] = (logged, got);
    }
    rep.series.push((t, pair));
    rep.compared += 1;
    rep.span = Some((rep.span.map_or(c.cycle, |s| s.0), c.cycle));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_must_select_a_cycle() {
        let log = Log {
            cycles: vec![Logged {
                cycle: 0,
                generation: 0,
                period_s: 0.0025,
                inputs: InputSample::default(),
                u: [0.0; N_LINKS],
                enable: 0,
            }],
            ..Log::default()
        };
        let opts = Options {
            from_s: Some(10.0),
            ..Options::default()
        };
        let e = replay(&log, &opts).unwrap_err().to_string();
        assert!(e.contains("select no cycle") && e.contains("0..=0"), "{e}");
        let e = replay(&log, &Options::default()).unwrap_err().to_string();
        assert!(e.contains("no configuration for generation 0"), "{e}");
    }

    /// One finished file of the samples `cycles` in `dir`, woken from `t0` ns on.
    fn file(dir: &Path, cycles: std::ops::Range<u64>, t0: u64) -> PathBuf {
        let mut log = crate::logger::mcap::McapLog::new(dir, 0).unwrap();
        for k in cycles {
            let s = crate::contract::CycleState {
                cycle: k,
                t_wake_ns: t0 + k * 2_500_000,
                period_s: 0.0025,
                schema: crate::contract::SCHEMA_VERSION,
                ..crate::contract::CycleState::default()
            };
            log.write(&s, k).unwrap();
        }
        log.finish_file().unwrap();
        log.paths[0].clone()
    }

    #[test]
    fn files_given_in_reverse_order_are_named_not_taken_for_a_restart() {
        let dir = std::env::temp_dir().join(format!("replay-order-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let a = file(&dir.join("a"), 0..10, 0);
        let b = file(&dir.join("b"), 10..20, 0);
        assert_eq!(load(&[a.clone(), b.clone()]).unwrap().cycles.len(), 20);
        let e = load(&[b.clone(), a.clone()]).unwrap_err().to_string();
        assert!(
            e.contains("(cycles 0..9) comes before") && e.contains("from cycle 10"),
            "{e}"
        );
        // a restart: the counter from 0 again, even ending below the earlier file's first
        // cycle, but later on the clock; it loads (and the replay stops at the restart)
        let c = file(&dir.join("c"), 0..5, 1_000_000_000);
        assert_eq!(load(&[b, c]).unwrap().cycles.len(), 15);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
