//! finsim: the plant emulator and offline simulator.
//!
//! `finsim run` closes the loop offline (no CAN) on a named scenario; `finsim scenarios` lists
//! them; `finsim plant NAME` prints a preset as TOML to start a `--plant FILE.toml` from.
//! `finsim can` emulates the vehicle's CAN nodes on an interface (vcan0 in tests) and
//! `finsim drive` runs a scenario's controller across the bus against it. `finsim ident` runs
//! an identification experiment offline and `finsim fit` fits a link's hydraulics from its log.

mod can;
mod contact;
mod fit_input;
mod ident;
mod margins;
mod replay;
mod sweep;

use finforce::outln;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, bail, Context, Result};
use clap::{Parser, Subcommand};
use finforce::control::arc::ArcPieces;
use finforce::control::force::ControllerKind;
use finforce::control::waveform::{ForceWave, WaveShape};
use finforce::model::presets;
use finforce::sim::output::{write_csv, write_plot};
use finforce::sim::scenario::{self, EstimateSource, Neighbor, ParamError};
use finforce::sim::{self as fsim, Scenario};
use finforce::validate::InvalidParam;

#[derive(Parser)]
#[command(
    name = "finsim",
    version,
    about = "VCUUV tail plant emulator and offline simulator"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run one scenario offline and print its figures.
    Run(Box<RunArgs>),
    /// Emulate the vehicle's sensor, HPU and valve-driver nodes on a CAN interface.
    Can(can::CanArgs),
    /// Run a scenario's controller across a CAN interface against `finsim can --lockstep`.
    Drive {
        /// CAN interface.
        #[arg(long, default_value = "vcan0")]
        iface: String,
        /// Longest wait for the nodes' answers to a SYNC, s (detects a dead emulator only).
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
        #[command(flatten)]
        run: Box<RunArgs>,
    },
    /// Run a finforced configuration offline against its plant (the daemon's tail controller,
    /// every frame arriving, no CAN) and print each link's tracking figures.
    Config {
        /// finforced configuration file (TOML).
        #[arg(long)]
        config: PathBuf,
        /// Simulated time, s.
        #[arg(long, default_value_t = 20.0)]
        duration: f64,
        /// Figures start after this time, s.
        #[arg(long, default_value_t = 5.0)]
        settle: f64,
        /// Sensor noise seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// List the named scenarios and their settings.
    Scenarios {
        /// Print them as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Crossover and margins of the linear force compensators on a plant's linearised link.
    Loop {
        /// Plant preset name or TOML file.
        #[arg(long, default_value = "vcuuv")]
        plant: String,
        /// Link, 1..=4.
        #[arg(long, default_value_t = 3)]
        link: usize,
        /// Control rate, Hz.
        #[arg(long, default_value_t = 400.0)]
        rate: f64,
    },
    /// A configuration's loops linearised together on the tail chain: the least damped mode
    /// and each link's gain margin; with --chirp, a chirp on each link in turn (and each
    /// swimming link's wave alone) and how long the others take to settle after it.
    Margins(Box<margins::MarginsArgs>),
    /// Run a finforced configuration against its plant with contacts in the tail's way and
    /// say when and where its contact detection found each, and every false alarm.
    Contact(Box<contact::ContactArgs>),
    /// Run an identification experiment offline (the daemon's loop against the emulator
    /// in-process, lock-step) and log it as finlog does.
    Ident(Box<ident::IdentArgs>),
    /// Fit a link's hydraulics (flow gain, stiffness, overlap, spool, friction, leakage) from
    /// an identification experiment's log; writes the estimates (TOML) and a plot (PNG).
    Fit(Box<ident::FitArgs>),
    /// Replay a finlog log through the daemon's own cycle code (open loop: the plant is the
    /// log) and compare the commands it computes with the logged ones; exit status 0 when
    /// every one is bit-identical, 1 when they differ.
    Replay(Box<replay::ReplayArgs>),
    /// Run a scenario's spring over a grid of stiffness and frequency (in parallel) and map
    /// its tracking, power, work per cycle and efficiency: sweep.csv and sweep.png.
    Sweep(Box<sweep::SweepArgs>),
    /// Write a finforced configuration of the whole tail on the swim wave: every link an
    /// `arc` spring whose rest point follows the wave (`x0 = "swim"`), each stiffness a factor
    /// of the link's resonant stiffness at the swim frequency, stiffened where that would swing
    /// it past the soft limit (--rule); or every link in position mode on the same wave. Run it with `finsim config`, or on the vehicle.
    Tail(Box<TailArgs>),
    /// Print a plant preset as TOML (a starting point for --plant FILE.toml).
    Plant {
        /// Preset name.
        name: String,
    },
}

#[derive(clap::Args)]
struct TailArgs {
    /// The configuration it starts from (default: the annotated example).
    #[arg(long)]
    config: Option<PathBuf>,
    /// spring (every link a spring on the wave) or position (every link swims it).
    #[arg(long, default_value = "spring")]
    mode: String,
    /// Swim frequency, Hz.
    #[arg(long, default_value_t = 1.0)]
    freq: f64,
    /// Each link's stiffness as a factor of its --rule's stiffness.
    #[arg(long, default_value_t = 1.0)]
    factor: f64,
    /// What --factor multiplies: `within`, the stiffer of the link's resonant stiffness at the
    /// swim frequency (`m_eff (2 pi f)^2`) and the softest spring predicted to keep its rod
    /// within the soft limit on the wave; or `resonant`, its resonant stiffness alone.
    #[arg(long, default_value = "within")]
    rule: String,
    /// Write the springs although they are predicted to swing past the soft position limit
    /// (each link's `allow_past_soft_limit = true`); refused otherwise.
    #[arg(long)]
    allow_past_soft_limit: bool,
    /// The configuration file to write (never over an existing file).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scenario name (see `finsim scenarios`).
    #[arg(long, default_value = "spring-1.0hz")]
    scenario: String,
    /// Plant preset name or TOML file.
    #[arg(long)]
    plant: Option<String>,
    /// Force controller: linear, linear-vcuuv, slide2, slide3 or arc.
    #[arg(long)]
    controller: Option<String>,
    /// The chain's inertia coupling fed forward into `arc`'s observer: on or off.
    #[arg(long)]
    coupling: Option<String>,
    /// `arc` without these pieces (the ablation), comma-separated: preview, adaptation,
    /// disturbance-observer, kalman-velocity, dead-zone-inverse, friction.
    #[arg(long)]
    arc_without: Option<String>,
    /// The force-controlled link, 1-4 (the others hold their position).
    #[arg(long)]
    link: Option<usize>,
    /// Virtual spring constant, N/m.
    #[arg(long = "ks")]
    ks_n_per_m: Option<f64>,
    /// Spring reference sinusoid amplitude, mm.
    #[arg(long)]
    x0_amp_mm: Option<f64>,
    /// Force limit, N: the valve stops opening further once |F| exceeds it (default: the
    /// scenario's, link 3's 450 N, the thesis's largest expected load, scaled to the
    /// force-controlled link's piston area).
    #[arg(long = "force-limit")]
    force_limit_n: Option<f64>,
    /// Spring reference sinusoid frequency, Hz.
    #[arg(long)]
    x0_freq: Option<f64>,
    /// A neighbour link in motion, LINK:AMP_DEG:FREQ_HZ.
    #[arg(long)]
    neighbor: Option<String>,
    /// Force mode instead of the spring: SHAPE:AMP_N:FREQ_HZ[:OFFSET_N], SHAPE sine or square
    /// (steps of twice the amplitude), e.g. square:100:0.5.
    #[arg(long)]
    force: Option<String>,
    /// Controller estimates: nominal (the plant's data-sheet values), appendix-b, or a file
    /// `finsim fit` wrote (`estimates = { ... }`).
    #[arg(long)]
    estimates: Option<String>,
    /// Relative estimate errors, e.g. be=-0.3,kt=0.2 (keys be, kt, vt, a, ps).
    #[arg(long)]
    param_error: Option<String>,
    /// Simulated time, s.
    #[arg(long)]
    duration: Option<f64>,
    /// Metrics start after this time, s.
    #[arg(long)]
    settle: Option<f64>,
    /// Control rate, Hz.
    #[arg(long)]
    rate: Option<f64>,
    /// Sensor noise seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Write every period to this CSV file.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Draw force, error and u to this PNG file.
    #[arg(long)]
    plot: Option<PathBuf>,
}

fn parse_neighbor(s: &str) -> Result<Neighbor> {
    let p: Vec<&str> = s.split(':').collect();
    let [link, amp, freq] = p[..] else {
        bail!("--neighbor '{s}': expected LINK:AMP_DEG:FREQ_HZ, e.g. 2:8:0.5");
    };
    Ok(Neighbor {
        link: link
            .parse()
            .with_context(|| format!("--neighbor link '{link}'"))?,
        amp_deg: amp
            .parse()
            .with_context(|| format!("--neighbor amplitude '{amp}'"))?,
        freq_hz: freq
            .parse()
            .with_context(|| format!("--neighbor frequency '{freq}'"))?,
    })
}

fn parse_force(s: &str) -> Result<ForceWave> {
    let p: Vec<&str> = s.split(':').collect();
    let (shape, amp, freq, offset) = match p[..] {
        [shape, amp, freq] => (shape, amp, freq, "0"),
        [shape, amp, freq, offset] => (shape, amp, freq, offset),
        _ => bail!("--force '{s}': expected SHAPE:AMP_N:FREQ_HZ[:OFFSET_N], e.g. square:100:0.5"),
    };
    let shape = WaveShape::ALL
        .into_iter()
        .find(|w| w.name() == shape)
        .ok_or_else(|| anyhow!("--force shape '{shape}': sine or square"))?;
    let num = |what: &str, v: &str| -> Result<f64> {
        v.parse()
            .with_context(|| format!("--force {what} '{v}' is not a number"))
    };
    Ok(ForceWave {
        offset_n: num("offset", offset)?,
        amp_n: num("amplitude", amp)?,
        freq_hz: num("frequency", freq)?,
        shape,
    })
}

fn parse_param_error(s: &str) -> Result<ParamError> {
    let mut pe = ParamError::default();
    let mut seen: Vec<&str> = vec![];
    for kv in s.split(',').filter(|kv| !kv.is_empty()) {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| anyhow!("--param-error '{kv}': expected KEY=VALUE"))?;
        if seen.contains(&k) {
            bail!("--param-error: key '{k}' given twice (each of be, kt, vt, a, ps once)");
        }
        seen.push(k);
        let v: f64 = v
            .parse()
            .with_context(|| format!("--param-error {k}: '{v}' is not a number"))?;
        match k {
            "be" => pe.be = v,
            "kt" => pe.kt = v,
            "vt" => pe.vt = v,
            "a" => pe.a = v,
            "ps" => pe.ps = v,
            _ => bail!("--param-error: unknown key '{k}' (be, kt, vt, a, ps)"),
        }
    }
    Ok(pe)
}

fn scenario_from(a: &RunArgs) -> Result<Scenario> {
    let mut s = scenario::by_name(&a.scenario).ok_or_else(|| {
        let names: Vec<String> = scenario::all().into_iter().map(|s| s.name).collect();
        anyhow!(
            "unknown scenario '{}': one of {}",
            a.scenario,
            names.join(", ")
        )
    })?;
    if let Some(p) = &a.plant {
        s.plant = p.clone();
    }
    set_controller(&mut s, a)?;
    set_spring(&mut s, a)?;
    set_force_limit(&mut s, a.force_limit_n)?;
    if let Some(n) = &a.neighbor {
        s.neighbor = Some(parse_neighbor(n)?);
    }
    if let Some(f) = &a.force {
        s.force = Some(parse_force(f)?);
    }
    if let Some(e) = &a.estimates {
        s.estimates = parse_estimates(e)?;
    }
    if let Some(p) = &a.param_error {
        s.param_error = parse_param_error(p)?;
    }
    set_timing(&mut s, a);
    refuse_unused(&s, a)?;
    Ok(s)
}

/// [`scenario_from`], validated as one run (a sweep sets each point's duration itself), its
/// errors in the flags' terms.
fn run_scenario(a: &RunArgs) -> Result<Scenario> {
    let s = scenario_from(a)?;
    s.validate().map_err(|e| flag_error(e, &s, a))?;
    Ok(s)
}

/// Refuse a flag that would change nothing in this run, naming why: `arc`'s pieces and the
/// coupling feedforward with another controller, model errors a linear controller never
/// reads, a neighbour on a plant whose pistons each drive their own mass.
fn refuse_unused(s: &Scenario, a: &RunArgs) -> Result<()> {
    let ctl = s.controller;
    if ctl != ControllerKind::Arc {
        if a.arc_without.is_some() {
            bail!(
                "--arc-without: arc's pieces; --controller {} has none",
                ctl.name()
            );
        }
        if a.coupling.is_some() {
            bail!(
                "--coupling: the coupling feedforward feeds arc's observer; --controller {} \
                 takes none",
                ctl.name()
            );
        }
    }
    if matches!(ctl, ControllerKind::Linear | ControllerKind::LinearVcuuv) {
        let pe = &s.param_error;
        for (key, v) in [("be", pe.be), ("vt", pe.vt), ("ps", pe.ps)] {
            if v != 0.0 {
                bail!(
                    "--param-error {key}: --controller {} uses no model of the oil (only the \
                     piston area a, and kt for the power figures)",
                    ctl.name()
                );
            }
        }
    }
    if a.neighbor.is_some() {
        if let Ok(p) = presets::load(&s.plant) {
            if matches!(p.load, finforce::model::LoadParams::Independent { .. }) {
                bail!(
                    "--neighbor: plant {} drives each piston alone (load independent): a \
                     neighbour's motion does not reach link {}; use a chain plant (vcuuv)",
                    s.plant,
                    s.link
                );
            }
        }
    }
    Ok(())
}

/// The flag that sets a scenario field in the field's own unit, and whether it was given.
fn flag_of(field: &str, a: &RunArgs) -> Option<(&'static str, bool)> {
    Some(match field {
        "link" => ("--link", a.link.is_some()),
        "ks_n_per_m" => ("--ks", a.ks_n_per_m.is_some()),
        "x0_freq_hz" => ("--x0-freq", a.x0_freq.is_some()),
        "duration_s" => ("--duration", a.duration.is_some()),
        "settle_s" => ("--settle", a.settle.is_some()),
        "rate_hz" => ("--rate", a.rate.is_some()),
        _ => return None,
    })
}

/// A scenario's refusal in the terms of the flags: the flag given, or the scenario's own
/// value that a flag can change.
fn flag_error(e: InvalidParam, s: &Scenario, a: &RunArgs) -> anyhow::Error {
    let field = e.field.clone();
    let within = match field.as_str() {
        "settle_s" => format!(" (0.99 of the {} s run)", s.duration_s),
        _ => String::new(),
    };
    match flag_of(&field, a) {
        Some((flag, true)) => anyhow!("{flag} {}: must be {}{within}", e.value, e.allowed),
        Some((flag, false)) => anyhow!(
            "scenario {}'s {field} = {}: must be {}{within}; give {flag}",
            s.name,
            e.value,
            e.allowed
        ),
        None => anyhow!("scenario {}: {e}", s.name),
    }
}

/// `--controller`, `--arc-without` and `--coupling` onto the scenario.
fn set_controller(s: &mut Scenario, a: &RunArgs) -> Result<()> {
    if let Some(c) = &a.controller {
        s.controller = ControllerKind::parse(c).ok_or_else(|| {
            let names: Vec<&str> = ControllerKind::ALL.iter().map(|(n, _)| *n).collect();
            anyhow!("unknown --controller '{c}': one of {}", names.join(", "))
        })?;
    }
    if let Some(list) = &a.arc_without {
        for name in list.split(',').map(str::trim) {
            s.arc_pieces = s.arc_pieces.without(name).ok_or_else(|| {
                anyhow!(
                    "unknown --arc-without piece '{name}': {}",
                    ArcPieces::NAMES.join(", ")
                )
            })?;
        }
    }
    if let Some(c) = &a.coupling {
        s.coupling = match c.as_str() {
            "on" => true,
            "off" => false,
            _ => bail!("unknown --coupling '{c}': on or off"),
        };
    }
    Ok(())
}

/// The link and its spring (`--link`, `--ks`, `--x0-amp-mm`, `--x0-freq`) onto the scenario.
fn set_spring(s: &mut Scenario, a: &RunArgs) -> Result<()> {
    if let Some(v) = a.link {
        s.link = v;
    }
    if let Some(v) = a.ks_n_per_m {
        s.ks_n_per_m = v;
    }
    if let Some(v) = a.x0_amp_mm {
        if !(v.is_finite() && (0.0..=50.0).contains(&v)) {
            bail!("--x0-amp-mm {v}: must be in [0, 50] mm");
        }
        s.x0_amp_m = v * 1e-3;
    }
    if let Some(v) = a.x0_freq {
        s.x0_freq_hz = v;
    }
    Ok(())
}

/// `--force-limit` onto the scenario, checked; without it, the scenario's limit scaled to
/// the force-controlled link's piston area.
fn set_force_limit(s: &mut Scenario, given: Option<f64>) -> Result<()> {
    if let Some(v) = given {
        if !(v.is_finite() && v > 0.0 && v <= 1.0e5) {
            bail!("--force-limit {v}: a force in N, above 0 and at most 100000");
        }
        s.limits.force_limit_n = Some(v);
    } else if let (Some(f), Ok(p)) = (s.limits.force_limit_n, presets::load(&s.plant)) {
        // the scenarios' limit is link 3's: the same load at another link's scale (a plant
        // that does not load is reported by the run itself)
        if let (Some(l), Some(l3)) = (p.links.get(s.link.wrapping_sub(1)), p.links.get(2)) {
            s.limits.force_limit_n = Some(f * l.area_m2 / l3.area_m2);
        }
    }
    Ok(())
}

/// `--estimates`: nominal, appendix-b, or a file `finsim fit` wrote.
fn parse_estimates(e: &str) -> Result<EstimateSource> {
    Ok(match e {
        "nominal" => EstimateSource::Nominal,
        "appendix-b" => EstimateSource::AppendixB,
        // a path (anything there, or written as a file): its own error if it cannot be read
        f if Path::new(f).exists() || f.contains('/') || f.ends_with(".toml") => {
            EstimateSource::Given(
                finforce::daemon::config::load_estimates(Path::new(f)).context("--estimates")?,
            )
        }
        _ => bail!("unknown --estimates '{e}': nominal, appendix-b or a file finsim fit wrote"),
    })
}

/// `--duration`, `--settle`, `--rate` and `--seed` onto the scenario.
fn set_timing(s: &mut Scenario, a: &RunArgs) {
    if let Some(v) = a.duration {
        s.duration_s = v;
    }
    if let Some(v) = a.settle {
        s.settle_s = v;
    }
    if let Some(v) = a.rate {
        s.rate_hz = v;
    }
    if let Some(v) = a.seed {
        s.seed = v;
    }
}

/// The whole-tail stiffness rule named `s` (`--rule`).
fn stiffness_rule(s: &str) -> Result<finforce::sim::tail::StiffnessRule> {
    use finforce::sim::tail::StiffnessRule;
    StiffnessRule::from_name(s).ok_or_else(|| {
        let names: Vec<&str> = StiffnessRule::ALL.iter().map(|r| r.name()).collect();
        anyhow!("--rule {s}: one of {}", names.join(", "))
    })
}

/// `finsim tail`: the whole-tail configuration, validated and built as finforced would, then
/// written.
fn tail(a: &TailArgs) -> Result<()> {
    use finforce::contract::LinkMode;
    let mode = match a.mode.as_str() {
        "spring" => LinkMode::Spring,
        "position" => LinkMode::Position,
        m => bail!("--mode {m}: spring or position"),
    };
    if !(a.freq.is_finite() && a.freq > 0.0) {
        bail!("--freq {}: a swim frequency above 0 Hz", a.freq);
    }
    if !(a.factor.is_finite() && a.factor > 0.0) {
        bail!("--factor {}: a factor above 0", a.factor);
    }
    let base = match &a.config {
        Some(p) => finforce::daemon::config::Config::load(p)?,
        None => finforce::daemon::config::Config::example(),
    };
    let plant = presets::load(&base.plant)?;
    let rule = stiffness_rule(&a.rule)?;
    let mut cfg = finforce::sim::tail::tail_config(&base, &plant, mode, a.freq, (a.factor, rule));
    for l in &mut cfg.link {
        l.allow_past_soft_limit |= a.allow_past_soft_limit && mode == LinkMode::Spring;
    }
    let at = format!("--freq {} --factor {} --rule {}", a.freq, a.factor, a.rule);
    finforce::daemon::cycle::Params::build(&cfg).map_err(|e| anyhow!("{at}: {e}"))?;
    cfg.refuse_swing()
        .map_err(|e| anyhow!("{at}: {e} (finsim tail: --allow-past-soft-limit)"))?;
    for adv in cfg.advisories() {
        finforce::errln!("finsim: note: {adv}");
    }
    let text = toml::to_string(&cfg)?;
    let mut f =
        std::fs::File::create_new(&a.out).with_context(|| format!("--out {}", a.out.display()))?;
    std::io::Write::write_all(&mut f, text.as_bytes())
        .with_context(|| format!("--out {}", a.out.display()))?;
    for (n, l) in cfg.link.iter().enumerate() {
        match mode {
            LinkMode::Spring => {
                let resonant = finforce::sim::tail::resonant_ks(&plant, n, a.freq);
                let held = l.ks_n_per_m >= cfg.safety.ks_max_n_per_m;
                outln!(
                    "link {}: spring on the wave, ks_n_per_m = {:.0} ({:.2} x its resonant {:.0} at {} Hz{})",
                    n + 1,
                    l.ks_n_per_m,
                    l.ks_n_per_m / resonant,
                    resonant,
                    a.freq,
                    if held { ", held to safety.ks_max_n_per_m" } else { "" }
                )?
            }
            _ => outln!("link {}: position on the wave", n + 1)?,
        }
    }
    outln!("wrote {}", a.out.display())?;
    Ok(())
}

fn config_run(
    path: &std::path::Path,
    duration: f64,
    settle: f64,
    seed: u64,
    json: bool,
) -> Result<()> {
    if !(duration.is_finite() && duration > 0.0 && duration <= 3600.0) {
        bail!("--duration {duration}: must be in (0, 3600] s");
    }
    if !(settle.is_finite() && (0.0..duration).contains(&settle)) {
        bail!("--settle {settle}: must be in [0, --duration) s");
    }
    let cfg = finforce::daemon::config::Config::load(path)?;
    for a in cfg.advisories() {
        finforce::errln!("finsim: {}: note: {a}", path.display());
    }
    let r = finforce::sim::config_run::run_config(&cfg, duration, settle, seed)
        .with_context(|| path.display().to_string())?;
    if !r.stable {
        bail!("{}: the run diverged; no figure is valid", path.display());
    }
    if json {
        outln!("{}", serde_json::to_string_pretty(&r)?)?;
    } else {
        for (n, l) in r.links.iter().enumerate() {
            let unit = if l.mode == "position" { "mm" } else { "N" };
            let k = if unit == "mm" { 1e3 } else { 1.0 };
            let pct = l
                .rms_error_pct
                .map_or("no reference".to_string(), |p| format!("{p:.2} %"));
            outln!(
                "link {} {:8} RMS error {:.3} {unit} of {:.3} ({pct}), rod force peak/RMS {:.2}, saturated {:.1} %, at the soft limit {:.1} %, RMS du {:.4}, power {:.2} W of {:.1} W drawn",
                n + 1,
                l.mode,
                l.rms_error * k,
                l.rms_reference * k,
                l.force_peak_over_rms,
                100.0 * l.saturation_fraction,
                100.0 * l.soft_limit_fraction,
                l.u_rms_step,
                l.mean_mech_w,
                l.mean_hydraulic_w
            )?;
            if let (Some(f), Some(at)) = (l.fault, l.fault_at_s) {
                outln!(
                    "link {} FAULT {f} latched at {at:.2} s: from then on its valve is neutral and \
                     its figures are of a neutral valve",
                    n + 1
                )?;
            }
        }
    }
    Ok(())
}

fn scenarios(json: bool) -> Result<()> {
    let all = scenario::all();
    if json {
        outln!("{}", serde_json::to_string_pretty(&all)?)?;
    } else {
        for s in all {
            outln!(
                "{:22} {:14} {:7} Ks {:6} {}",
                s.name,
                s.plant,
                s.controller.name(),
                s.ks_n_per_m,
                s.description
            )?;
        }
    }
    Ok(())
}

fn run(a: &RunArgs, over: Option<(&str, f64)>) -> Result<()> {
    let scn = run_scenario(a)?;
    finforce::files::check_new_outputs(&[
        ("--csv", a.csv.as_deref()),
        ("--plot", a.plot.as_deref()),
    ])?;
    let r = match over {
        None => fsim::run(&scn)?,
        Some((iface, timeout)) => can::drive(&scn, iface, timeout)?,
    };
    if let Some(t) = r.diverged_at_s {
        bail!(
            "scenario {} with {}: the plant diverged at t = {t:.3} s; no figure of this run is valid",
            scn.name,
            scn.controller.name()
        );
    }
    if let Some(p) = &a.csv {
        write_csv(&r, p)?;
    }
    if let Some(p) = &a.plot {
        write_plot(&r, p)?;
    }
    if a.json {
        let mut v = serde_json::to_value(r.metrics)?;
        v["settings"] = serde_json::to_value(&r.scenario)?;
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        print_metrics(&scn, &r.metrics)?;
    }
    Ok(())
}

/// A run's figures as text: the scenario, then tracking, pressure, valve command, stability.
fn print_metrics(scn: &Scenario, m: &fsim::Metrics) -> Result<()> {
    outln!(
        "{}: {} on {}, Ks {} N/m, {} s (figures after {} s)",
        scn.name,
        scn.controller.name(),
        scn.plant,
        scn.ks_n_per_m,
        scn.duration_s,
        scn.settle_s
    )?;
    outln!(
        "  RMS error      {:8.3} % ({:.3} N of {:.3} N rms)",
        m.rms_error_pct,
        m.rms_error_n,
        m.rms_ref_n
    )?;
    outln!(
        "  max error      {:8.3} % ({:.0} Pa)",
        m.max_error_pct,
        m.max_abs_error_pa
    )?;
    outln!(
        "  peak pressure  {:8.0} Pa, peak force {:.1} N",
        m.peak_pressure_signed_pa,
        m.peak_force_n
    )?;
    outln!(
        "  u              [{:.3}, {:.3}], largest step {:.3}, saturated {:.1} %",
        m.u_lo,
        m.u_hi,
        m.u_max_step,
        100.0 * m.saturation_fraction
    )?;
    outln!(
        "  stable         {}   real-time factor {:.0}x",
        m.stable,
        m.realtime_factor
    )?;
    Ok(())
}

fn loop_report(plant: &str, link: usize, rate: f64) -> Result<()> {
    use finforce::control::design::margins;
    use finforce::control::linear::LinearParams;
    let p = presets::load(plant)?;
    if !(1..=4).contains(&link) || !(50.0..=20_000.0).contains(&rate) {
        bail!("--link must be 1..=4 and --rate 50..=20000 Hz");
    }
    for (name, c) in [
        ("linear", LinearParams::THESIS),
        ("linear-vcuuv", LinearParams::VCUUV),
    ] {
        for ib0 in [0.0, 0.25] {
            let m = margins(&c, &p, link - 1, 1.0 / rate, ib0);
            let xo: Vec<String> = m
                .crossovers
                .iter()
                .map(|(w, pm)| format!("{w:.1} rad/s (PM {pm:.0} deg)"))
                .collect();
            let pc: Vec<String> = m
                .phase_crossings
                .iter()
                .map(|(w, gm)| format!("{w:.1} rad/s (GM {gm:.1} dB)"))
                .collect();
            outln!(
                "{name:13} num {:?} den {:?}, about valve opening ib0 = {ib0}",
                c.num,
                c.den
            )?;
            outln!(
                "  gain crossovers: {}",
                if xo.is_empty() {
                    "none".into()
                } else {
                    xo.join(", ")
                }
            )?;
            outln!(
                "  -180 crossings:  {}",
                if pc.is_empty() {
                    "none".into()
                } else {
                    pc.join(", ")
                }
            )?;
            outln!(
                "  phase margin {:.0} deg, gain margin {:.1} dB",
                m.phase_margin_deg,
                m.gain_margin_db
            )?;
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    finforce::console::init_tracing(true);
    let cli = match finforce::console::parse::<Cli>() {
        Ok(c) => c,
        Err(code) => return code,
    };
    let res = match cli.cmd {
        Cmd::Run(a) => run(&a, None),
        Cmd::Can(a) => can::emulate(&a),
        Cmd::Drive {
            iface,
            timeout,
            run: a,
        } => run(&a, Some((&iface, timeout))),
        Cmd::Config {
            config,
            duration,
            settle,
            seed,
            json,
        } => config_run(&config, duration, settle, seed, json),
        Cmd::Scenarios { json } => scenarios(json),
        Cmd::Ident(a) => ident::ident(&a),
        Cmd::Margins(a) => margins::margins(&a),
        Cmd::Contact(a) => contact::contact(&a),
        Cmd::Fit(a) => ident::fit(&a),
        Cmd::Replay(a) => match replay::replay(&a) {
            Ok(true) => Ok(()),
            Ok(false) => return ExitCode::from(1),
            Err(e) => Err(e),
        },
        Cmd::Sweep(a) => sweep::sweep(&a),
        Cmd::Tail(a) => tail(&a),
        Cmd::Loop { plant, link, rate } => loop_report(&plant, link, rate),
        Cmd::Plant { name } => presets::preset(&name)
            .ok_or_else(|| anyhow!("unknown preset '{name}': one of {:?}", presets::PRESETS))
            .and_then(|p| {
                use std::io::Write as _;
                write!(std::io::stdout().lock(), "{}", toml::to_string(&p)?)?;
                Ok(())
            }),
    };
    match res {
        Ok(()) => finforce::console::exit(0),
        // the reader went away (`finsim scenarios --json | head`): stop quietly
        Err(e) if finforce::is_broken_pipe(e.as_ref()) => finforce::console::exit(0),
        Err(e) => {
            finforce::errln!("finsim: {}", finforce::console::message(e.as_ref()));
            ExitCode::from(2)
        }
    }
}
