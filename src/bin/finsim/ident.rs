//! `finsim ident` (an identification experiment offline: the daemon's loop against the
//! emulator in-process, logged as finlog logs) and `finsim fit` (the link's hydraulics from
//! such a log, finlog's MCAP or its CSV export).

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use finforce::contract::IdentStatus;
use finforce::daemon::config::Config;
use finforce::ipc::config_feed::config_text;
use finforce::logger::mcap::{scan, McapLog};
use finforce::model::presets;
use finforce::outln;
use finforce::sim::fit::report::{analyse, write_plot};
use finforce::sim::fit::{FitOptions, JsonRecord, Range, Record};
use finforce::sim::ident_run::{record, with_experiment};

#[path = "../common/excitation.rs"]
mod excitation;
use super::fit_input;
use excitation::ExcitationArgs;

#[derive(clap::Args)]
pub struct IdentArgs {
    /// finforced configuration (the experiment replaces the link's mode; `then` is that mode).
    #[arg(long)]
    config: PathBuf,
    /// Plant the emulator simulates (preset or TOML file; default: the configuration's).
    #[arg(long)]
    plant: Option<String>,
    /// Link, 1..=4.
    #[arg(long)]
    link: usize,
    #[command(flatten)]
    exc: ExcitationArgs,
    /// Sensor noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seconds logged after the experiment ends (the link back in its `then` mode).
    #[arg(long, default_value_t = 0.5)]
    tail: f64,
    /// Directory for the MCAP log (created; a new file, never over one).
    #[arg(long)]
    out: PathBuf,
}

/// `finsim ident`.
pub fn ident(a: &IdentArgs) -> Result<()> {
    let n = link_index(a.link)?;
    let cfg = Config::load(&a.config).with_context(|| a.config.display().to_string())?;
    let plant_name = a.plant.clone().unwrap_or_else(|| cfg.plant.clone());
    let plant = presets::load(&plant_name).with_context(|| format!("--plant {plant_name}"))?;
    let exp = a.exc.config()?;
    let cfg = with_experiment(&cfg, n, exp);
    cfg.validate().context("the experiment")?;
    if !(a.tail.is_finite() && (0.0..=600.0).contains(&a.tail)) {
        bail!("--tail {}: must be in [0, 600] s", a.tail);
    }
    let rec = record(&cfg, plant, a.seed, a.tail)?;
    let mut log = McapLog::new(&a.out, 0)?;
    // the configuration it ran, as finlog logs it from finforce/config: the log replays
    log.write_config(0, &config_text(0, &cfg)?, 0)?;
    for s in &rec.states {
        log.write(s, s.cycle * 2_500_000)?;
    }
    log.finish_file()?;
    let segment = log.take_segments().pop();
    let path = segment
        .as_ref()
        .or(log.paths.first())
        .context("nothing logged")?;
    outln!(
        "link {}: {} ({} cycles, {} on {plant_name})",
        a.link,
        rec.status.name(),
        rec.states.len(),
        exp.excitation.signal.name()
    )?;
    outln!("{}", path.display())?;
    if rec.status != IdentStatus::Done {
        bail!("the experiment ended early: {}", rec.status.name());
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct FitArgs {
    /// finlog's MCAP file, its CSV export, or finlog's directory (the link's last experiment
    /// there, in as many files as finlog rotated it into).
    log: PathBuf,
    /// Link, 1..=4.
    #[arg(long)]
    link: usize,
    /// From this many seconds after the log's first sample (default: where the experiment
    /// starts).
    #[arg(long, allow_hyphen_values = true)]
    from: Option<f64>,
    /// To this many seconds.
    #[arg(long, allow_hyphen_values = true)]
    to: Option<f64>,
    /// Plant description the geometry (piston area, nominal volume) comes from.
    #[arg(long, default_value = "vcuuv")]
    plant: String,
    /// Directory for the estimates (TOML) and the plot (PNG); default: the log's. Existing
    /// files are never written over.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Low-pass of the regression, Hz.
    #[arg(long, default_value_t = 60.0)]
    lowpass: f64,
    /// Print one JSON object (the fit, the estimates, modes, warnings, files) instead of text.
    #[arg(long)]
    json: bool,
}

/// `finsim fit`.
pub fn fit(a: &FitArgs) -> Result<()> {
    let n = check_fit(a)?;
    let plant = presets::load(&a.plant).with_context(|| format!("--plant {}", a.plant))?;
    let range = Range {
        from_s: a.from,
        to_s: a.to,
    };
    let (files, note) = fit_input::choose(&a.log, a.link)?;
    if let Some(note) = note {
        finforce::errln!("finsim: {note}");
    }
    let log = files[0].as_path();
    let rec = read_records(&files, n, range)?;
    if rec.status.is_none() {
        if a.from.is_none() || a.to.is_none() {
            bail!("{}", fit_input::no_experiment(log, a.link));
        }
        finforce::errln!(
            "finsim: {}: no experiment of link {} between --from and --to; fitting that window \
             as asked",
            log.display(),
            a.link
        );
    }
    if let Some(s) = rec.status {
        if s != IdentStatus::Done {
            finforce::errln!(
                "finsim: the experiment in this log ended early ({}); fitting what ran",
                s.name()
            );
        }
    }
    let opts = FitOptions {
        area_m2: plant.links[n].area_m2,
        volume_m3: plant.links[n].volume_m3,
        lowpass_hz: a.lowpass,
        velocity_hz: 30.0,
    };
    let an = analyse(&rec, opts).with_context(|| format!("link {}", a.link))?;
    let (toml_path, png_path) = fit_paths(a, log)?;
    let source: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    let toml_text = an.estimates_toml(&source.join(" "), n);
    write_new(&toml_path, &toml_text)?;
    let title = format!("finsim fit {} --link {}", log.display(), a.link);
    write_plot(&an, &rec, &title, &png_path)?;
    if a.json {
        let v = serde_json::json!({
            "link": a.link,
            "log": log,
            "files_read": files,
            "fit": an.fit,
            "estimates": an.estimates(),
            "modes": an.modes,
            "coherent_to_hz": an.coherent_to_hz,
            "predict_rms_n": an.predict_rms_n,
            "warnings": an.warnings,
            "status": rec.status.map(IdentStatus::name),
            "files": { "estimates": toml_path, "plot": png_path },
        });
        outln!("{v}")?;
        return Ok(());
    }
    outln!("link {} from {}:", a.link, source.join(", "))?;
    outln!("{}", an.summary())?;
    outln!("{toml_text}")?;
    outln!("wrote {} and {}", toml_path.display(), png_path.display())?;
    Ok(())
}

/// `finsim fit`'s options, checked: the link's index.
fn check_fit(a: &FitArgs) -> Result<usize> {
    let n = link_index(a.link)?;
    for (name, v) in [("--from", a.from), ("--to", a.to)] {
        if v.is_some_and(|v| !(v.is_finite() && v >= 0.0)) {
            bail!(
                "{name} {}: a time in seconds from the log's start, 0 or more",
                v.unwrap_or(0.0)
            );
        }
    }
    if !(a.lowpass.is_finite() && a.lowpass >= 5.0 && a.lowpass <= 500.0) {
        bail!("--lowpass {}: must be in [5, 500] Hz", a.lowpass);
    }
    Ok(n)
}

/// The estimates' TOML and the plot's PNG the fit writes for `log`, in `--out` (created) or
/// the log's directory; neither may exist yet.
fn fit_paths(a: &FitArgs, log: &Path) -> Result<(PathBuf, PathBuf)> {
    let dir = match &a.out {
        Some(d) => d.clone(),
        None => log
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
    };
    std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
    let stem = log
        .file_stem()
        .map_or("log".into(), |s| s.to_string_lossy().to_string());
    let toml_path = dir.join(format!("{stem}-link{}-estimates.toml", a.link));
    let png_path = dir.join(format!("{stem}-link{}-fit.png", a.link));
    for p in [&toml_path, &png_path] {
        if p.exists() {
            bail!(
                "{} exists: choose another --out, nothing is written over",
                p.display()
            );
        }
    }
    Ok((toml_path, png_path))
}

fn write_new(path: &Path, text: &str) -> Result<()> {
    use std::io::Write as _;
    let mut f = std::fs::File::create_new(path).with_context(|| path.display().to_string())?;
    f.write_all(text.as_bytes())
        .with_context(|| path.display().to_string())
}

/// Every sample of finlog's MCAP file `path` into `rec`, sample by sample (a long log never
/// sits in memory as JSON).
fn push_mcap(rec: &mut JsonRecord, path: &Path) -> Result<()> {
    let mut bad = None;
    let r = scan(path, |v| match rec.push(&v) {
        Ok(()) => ControlFlow::Continue(()),
        Err(e) => {
            bad = Some(e);
            ControlFlow::Break(())
        }
    })?;
    if let Some(e) = bad {
        return Err(e).with_context(|| path.display().to_string());
    }
    if let Some(d) = &r.damage {
        finforce::errln!(
            "finsim: {}: {d}; fitting the sound samples before it",
            path.display()
        );
    }
    Ok(())
}

fn link_index(link: usize) -> Result<usize> {
    if (1..=4).contains(&link) {
        Ok(link - 1)
    } else {
        bail!("--link {link}: links are 1..=4")
    }
}

/// Link `n`'s record from `paths`: one CSV export, or finlog's MCAP files read in order as one
/// log (an experiment finlog rotated by size).
pub fn read_records(paths: &[PathBuf], n: usize, range: Range) -> Result<Record> {
    let path = paths.first().context("no log to read")?;
    let bytes = finforce::files::read_regular(path, finforce::files::MAX_LOG_BYTES)
        .with_context(|| path.display().to_string())?;
    if bytes.starts_with(mcap::MAGIC) {
        let mut rec = JsonRecord::new(n).with_context(|| path.display().to_string())?;
        for path in paths {
            push_mcap(&mut rec, path)?;
        }
        Ok(rec
            .finish(range)
            .with_context(|| path.display().to_string())?)
    } else if paths.len() > 1 {
        bail!("{}: a CSV export is fitted alone", path.display())
    } else {
        let text = String::from_utf8(bytes)
            .map_err(|_| anyhow::anyhow!("{}: neither MCAP nor a CSV text", path.display()))?;
        Ok(Record::from_csv(&text, n, range).with_context(|| path.display().to_string())?)
    }
}
