//! `finsim margins`: a finforced configuration's loops linearised together on the tail chain
//! (`daemon::margins`: the least damped mode, each link's gain margin) and, with `--chirp`,
//! the ringing check (`sim::ringing`): a 0.5-40 Hz chirp, then valve steps, on each link in
//! turn with the others holding the tail still, then each swimming position link's wave
//! alone until it stops, and how long each of them takes to settle.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use finforce::contract::LinkMode;
use finforce::control::chain_margin::ChainMargins;
use finforce::control::excitation::{ExcitationConfig, Signal};
use finforce::daemon::config::Config;
use finforce::daemon::margins::config_margins;
use finforce::model::presets;
use finforce::outln;
use finforce::sim::ringing::{chirp_beside, swim_beside, ChirpOutcome, Settling};

#[derive(clap::Args)]
pub struct MarginsArgs {
    /// finforced configuration.
    #[arg(long)]
    config: PathBuf,
    /// Also excite each link in turn (a 0.5-40 Hz chirp at the experiment's default
    /// amplitudes, then its valve steps) with the others holding the tail still, and say how
    /// long each of them takes to settle.
    #[arg(long)]
    chirp: bool,
    /// Plant the chirps run on (preset or TOML file; default: the configuration's).
    #[arg(long)]
    plant: Option<String>,
    /// Sensor noise seed of the chirps.
    #[arg(long)]
    seed: Option<u64>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Seconds recorded after each chirp.
const TAIL_S: f64 = 3.0;

/// `finsim margins`.
pub fn margins(a: &MarginsArgs) -> Result<()> {
    if !a.chirp && (a.plant.is_some() || a.seed.is_some()) {
        bail!("--plant and --seed are the chirps': give --chirp, or leave them out");
    }
    let cfg = Config::load(&a.config)?;
    let m = config_margins(&cfg).with_context(|| a.config.display().to_string())?;
    let chirps = if a.chirp {
        chirps(a, &cfg)?
    } else {
        Vec::new()
    };
    if a.json {
        let links: Vec<serde_json::Value> = (0..4)
            .map(|n| {
                serde_json::json!({
                    "link": n + 1,
                    "mode": cfg.link[n].mode.name(),
                    "position_hz": cfg.link[n].position_hz,
                    "gain_margin": m.gain_margin[n],
                    "gain_margin_db": m.gain_margin[n].map(db),
                    "alone": m.alone[n],
                    "alone_db": m.alone[n].map(db),
                })
            })
            .collect();
        let out = serde_json::json!({
            "config": a.config.display().to_string(),
            "stable": m.stable,
            "least_damped": m.least_damped,
            "links": links,
            "chirps": chirps,
        });
        outln!("{}", serde_json::to_string(&out)?)?;
        return Ok(());
    }
    let d = m.least_damped;
    outln!(
        "chain: {}; least damped mode {:.2} Hz, damping {:.3}",
        if m.stable { "stable" } else { "UNSTABLE" },
        d.hz,
        d.damping
    )?;
    for n in 0..4 {
        outln!("link {}: {}", n + 1, margin_text(&cfg, n, &m))?;
    }
    for c in &chirps {
        outln!("{} on link {} ({}):", c.signal, c.link, c.status)?;
        for h in &c.held {
            outln!("  {}", settling_text(h))?;
        }
    }
    Ok(())
}

/// A gain factor in dB.
fn db(g: f64) -> f64 {
    20.0 * g.log10()
}

/// A margin, said (`None`: no gain or beyond the scan).
fn factor(g: Option<f64>) -> String {
    g.map_or_else(
        || "beyond 100x".to_string(),
        |g| format!("{g:.2}x ({:.1} dB)", db(g)),
    )
}

/// One link's margins, said.
fn margin_text(cfg: &Config, n: usize, m: &ChainMargins) -> String {
    let l = &cfg.link[n];
    let what = match (l.mode, l.position_hz > 0.0) {
        (LinkMode::Position, true) => format!("position, loop over arc at {} Hz", l.position_hz),
        (LinkMode::Position, false) => "position, the PID".to_string(),
        (mode, _) => mode.name().to_string(),
    };
    match l.mode {
        LinkMode::Off => format!("{what}: valve closed"),
        LinkMode::Force => format!("{what}: no feedback gain"),
        _ if m.stable => format!(
            "{what}: gain margin {}, alone {}",
            factor(m.gain_margin[n]),
            factor(m.alone[n])
        ),
        _ => format!("{what}: alone, gain margin {}", factor(m.alone[n])),
    }
}

/// One held link's settling, said.
fn settling_text(h: &Settling) -> String {
    let (scale, unit) = if h.mode == LinkMode::Position.name() {
        (1e3, "mm")
    } else {
        (1.0, "N")
    };
    format!(
        "link {} ({}): within {:.2} {unit} {:.2} s after; peak {:.3} {unit} during, {:.3} {unit} \
         over the last second",
        h.link,
        h.mode,
        h.band * scale,
        h.settle_s,
        h.peak_during * scale,
        h.peak_last_s * scale
    )
}

/// The excitations of the check: the experiment's default chirp from 0.5 Hz, and its valve
/// steps.
fn excitations() -> [ExcitationConfig; 2] {
    let d = ExcitationConfig::default();
    [
        ExcitationConfig { f0_hz: 0.5, ..d },
        ExcitationConfig {
            signal: Signal::Steps,
            ..d
        },
    ]
}

/// A swimming link's wave before it stops, s.
const SWIM_S: f64 = 6.0;

/// Each excitation on each link in turn; then each position link with a swim amplitude
/// swimming its wave alone and stopping.
fn chirps(a: &MarginsArgs, cfg: &Config) -> Result<Vec<ChirpOutcome>> {
    let name = a.plant.clone().unwrap_or_else(|| cfg.plant.clone());
    let plant = presets::load(&name).with_context(|| format!("--plant {name}"))?;
    let seed = a.seed.unwrap_or(1);
    let mut out = Vec::new();
    for exc in excitations() {
        for n in 0..4 {
            let o = chirp_beside(cfg, plant.clone(), n, exc, TAIL_S, seed)
                .with_context(|| format!("the {} on link {}", exc.signal.name(), n + 1))?;
            out.push(o);
        }
    }
    let swims = (0..4).filter(|&n| {
        cfg.link[n].mode == LinkMode::Position
            && cfg.swim.amp_deg[n] > 0.0
            && cfg.swim.freq_hz > 0.0
    });
    for n in swims {
        let o = swim_beside(cfg, plant.clone(), n, (SWIM_S, TAIL_S), seed)
            .with_context(|| format!("the swim on link {}", n + 1))?;
        out.push(o);
    }
    Ok(out)
}
