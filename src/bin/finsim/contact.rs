//! `finsim contact`: a finforced configuration against its plant with contacts in the tail's
//! way (`sim::contact_run`): when and where the daemon's contact detection found each, how
//! far each link's estimate strayed while nothing touched, and every false alarm; with an
//! operator's e-stops, resets and reloads at given times.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use finforce::daemon::config::Config;
use finforce::model::contact::{Contact, SPEC_FORM};
use finforce::model::presets;
use finforce::outln;
use finforce::sim::contact_run::{run_contacts, Action, TraceRow, LATE_S};

#[derive(clap::Args)]
pub struct ContactArgs {
    /// finforced configuration.
    #[arg(long)]
    config: PathBuf,
    /// A contact in the tail's way (repeatable).
    #[arg(long = "contact", value_name = "SPEC", long_help = SPEC_FORM)]
    contacts: Vec<Contact>,
    /// Plant (preset or TOML file; default: the configuration's).
    #[arg(long)]
    plant: Option<String>,
    /// Simulated time, s.
    #[arg(long, default_value_t = 20.0)]
    duration: f64,
    /// Sensor noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Latch the e-stop at this time, s (repeatable).
    #[arg(long = "estop-at", value_name = "S")]
    estop: Vec<f64>,
    /// Reset every link at this time, s (repeatable).
    #[arg(long = "reset-at", value_name = "S")]
    reset: Vec<f64>,
    /// Apply another configuration at a time, as `finctl set` would: FILE@S (repeatable).
    #[arg(long = "reload", value_name = "FILE@S")]
    reload: Vec<String>,
    /// Write every cycle to this CSV file (a new file): time, the contacts' force, and per
    /// link the estimate, the rod position, the valve command and the latched contact.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn write_trace(path: &std::path::Path, rows: &[TraceRow]) -> Result<()> {
    use std::io::Write as _;
    let f = std::fs::File::create_new(path).with_context(|| format!("--csv {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let per = |name: &str| {
        (1..=4)
            .map(|n| format!("{name}{n}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    writeln!(
        w,
        "t_s,contact_n,{},{},{},{}",
        per("estimate_n_"),
        per("x_m_"),
        per("u_"),
        per("latched_")
    )?;
    for r in rows {
        let join = |v: [String; 4]| v.join(",");
        writeln!(
            w,
            "{:.4},{:.3},{},{},{},{}",
            r.t,
            r.contact_n,
            join(r.estimate_n.map(|v| format!("{v:.3}"))),
            join(r.x_m.map(|v| format!("{v:.7}"))),
            join(r.u.map(|v| format!("{v:.5}"))),
            join(r.latched.map(|b| u8::from(b).to_string()))
        )?;
    }
    w.flush()
        .with_context(|| format!("--csv {}", path.display()))?;
    Ok(())
}

fn time(flag: &str, t: f64, duration: f64) -> Result<f64> {
    if !(t.is_finite() && (0.0..duration).contains(&t)) {
        bail!("{flag} {t}: must be in [0, --duration) s");
    }
    Ok(t)
}

fn script(a: &ContactArgs) -> Result<Vec<(f64, Action)>> {
    let mut s = Vec::new();
    for &t in &a.estop {
        s.push((time("--estop-at", t, a.duration)?, Action::Estop));
    }
    for &t in &a.reset {
        s.push((time("--reset-at", t, a.duration)?, Action::Reset));
    }
    for r in &a.reload {
        let Some((file, at)) = r.rsplit_once('@') else {
            bail!("--reload {r}: must be FILE@S");
        };
        let t: f64 = at
            .parse()
            .with_context(|| format!("--reload {r}: '{at}' is not a time in s"))?;
        let cfg =
            Config::load(std::path::Path::new(file)).with_context(|| format!("--reload {r}"))?;
        s.push((
            time("--reload", t, a.duration)?,
            Action::Apply(Box::new(cfg)),
        ));
    }
    Ok(s)
}

pub fn contact(a: &ContactArgs) -> Result<()> {
    if !(a.duration.is_finite() && a.duration > 0.0 && a.duration <= 7200.0) {
        bail!("--duration {}: must be in (0, 7200] s", a.duration);
    }
    finforce::files::check_new_outputs(&[("--csv", a.csv.as_deref())])?;
    let cfg = Config::load(&a.config)?;
    // what finforced refuses at start
    cfg.refuse_swing()
        .with_context(|| a.config.display().to_string())?;
    let name = a.plant.as_deref().unwrap_or(&cfg.plant);
    let mut plant = presets::load(name).with_context(|| format!("--plant {name}"))?;
    plant.contacts.0.extend(a.contacts.iter().copied());
    let script = script(a)?;
    let r = run_contacts(&cfg, &plant, a.duration, a.seed, &script, a.csv.is_some())
        .with_context(|| a.config.display().to_string())?;
    if !r.stable {
        bail!(
            "{}: the run diverged; no figure is valid",
            a.config.display()
        );
    }
    if let Some(path) = &a.csv {
        write_trace(path, &r.trace)?;
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&r)?)?;
        return Ok(());
    }
    for f in &r.findings {
        let found = match (f.delay_cycles, f.found_link) {
            (Some(d), Some(l)) => format!(
                "found on link {l} after {d} cycles ({:.1} ms)",
                d as f64 * cfg.period_s() * 1e3
            ),
            _ => "not found".to_string(),
        };
        outln!(
            "contact on link {} from {:.3} s (peak {:.1} N, {:.1} N from {:.0} ms after the \
             first touch, impulse {:.2} N s): {found}",
            f.link,
            f.start_s,
            f.peak_force_n,
            f.peak_late_n,
            LATE_S * 1e3,
            f.impulse_n_s
        )?;
    }
    for (n, l) in r.links.iter().enumerate() {
        outln!(
            "link {}: estimate with nothing touching peak {:.1} N, RMS {:.2} N (threshold {} N); \
             false alarms {}",
            n + 1,
            l.peak_n,
            l.rms_n,
            cfg.contact.threshold_n[n],
            l.false_alarms
        )?;
    }
    Ok(())
}
