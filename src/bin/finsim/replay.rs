//! `finsim replay`: a finlog log through the daemon's own cycle code, open loop
//! (`finforce::sim::log_replay`), the commands compared with the logged ones; a table per link, a
//! plot and a CSV on request. Exit status 0 when every command is bit-identical, 1 when they
//! differ (as `diff`), 2 on an error.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use finforce::control::force::ControllerKind;
use finforce::daemon::config::Config;
use finforce::model::N_LINKS;
use finforce::outln;
use finforce::sim::log_replay::{self, Options, Report};
use plotters::prelude::*;

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// finlog's MCAP files of one daemon run, in order (its rotated files sort by name).
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// Run with this configuration throughout instead of the logged ones.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run every link on this force controller: linear, linear-vcuuv, slide2, slide3 or arc.
    #[arg(long)]
    controller: Option<String>,
    /// Compare from this time, s since the daemon's start (the cycles before still run).
    #[arg(long)]
    from: Option<f64>,
    /// Stop after this time, s since the daemon's start.
    #[arg(long)]
    to: Option<f64>,
    /// Write a PNG of the logged and replayed commands and their difference per link (a new
    /// file, never over one).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Write a CSV of every compared cycle (a new file, never over one).
    #[arg(long)]
    csv: Option<PathBuf>,
}

fn seconds(name: &str, v: Option<f64>) -> Result<Option<f64>> {
    match v {
        Some(s) if !(s.is_finite() && s >= 0.0) => {
            bail!("--{name} {s}: a time in seconds since the daemon's start, >= 0")
        }
        v => Ok(v),
    }
}

fn options(a: &ReplayArgs) -> Result<Options> {
    let (from_s, to_s) = (seconds("from", a.from)?, seconds("to", a.to)?);
    if let (Some(f), Some(t)) = (from_s, to_s) {
        if f > t {
            bail!("--from {f} is after --to {t}");
        }
    }
    let controller = match &a.controller {
        None => None,
        Some(s) => Some(ControllerKind::parse(s).ok_or_else(|| {
            let names: Vec<&str> = ControllerKind::ALL.iter().map(|(n, _)| *n).collect();
            anyhow!("--controller {s}: one of {}", names.join(", "))
        })?),
    };
    let config = match &a.config {
        None => None,
        Some(p) => Some(Config::load(p).with_context(|| format!("--config {}", p.display()))?),
    };
    finforce::files::check_new_outputs(&[
        ("--plot", a.plot.as_deref()),
        ("--csv", a.csv.as_deref()),
    ])?;
    Ok(Options {
        config,
        controller,
        from_s,
        to_s,
    })
}

/// `finsim replay`: `Ok(true)` when every command is bit-identical.
pub fn replay(a: &ReplayArgs) -> Result<bool> {
    let opts = options(a)?;
    let log = log_replay::load(&a.logs)?;
    let rep = log_replay::replay(&log, &opts)?;
    print(a, &rep, log.cycles.first().map_or(0.0025, |c| c.period_s))?;
    if let Some(p) = &a.csv {
        write_csv(&rep, p).with_context(|| format!("--csv {}", p.display()))?;
    }
    if let Some(p) = &a.plot {
        write_plot(&rep, p).with_context(|| format!("--plot {}", p.display()))?;
    }
    Ok(rep.identical())
}

/// The replay's report: what ran and was compared, a table per link, the notes, the verdict.
fn print(a: &ReplayArgs, rep: &Report, dt: f64) -> Result<()> {
    print_headline(a, rep, dt)?;
    outln!(
        "link  logged u rms  differing cycles  enable differs  diff rms    largest diff (at s)"
    )?;
    for (n, l) in rep.links.iter().enumerate() {
        outln!(
            "{:<5} {:<13.5} {:<17} {:<15} {:<11.3e} {:.3e} ({})",
            n + 1,
            l.logged_rms,
            l.differing,
            l.enable_differing,
            l.diff_rms,
            l.diff_max.0,
            if l.diff_max.0 > 0.0 {
                format!("{:.3}", l.diff_max.1)
            } else {
                "-".into()
            }
        )?;
    }
    for n in &rep.notes {
        outln!("note: {n}")?;
    }
    match rep.first_difference {
        _ if rep.identical() => outln!(
            "bit-identical: every valve command and enable of the {} compared cycle(s)",
            rep.compared
        )?,
        Some((c, n)) => outln!(
            "the commands differ: first at cycle {c} ({:.3} s) on link {}",
            c as f64 * dt,
            n + 1
        )?,
        None => outln!("no cycle compared")?,
    }
    Ok(())
}

/// The first line: cycles run, files, the controller override, the generations, the span
/// compared (cycles and seconds at `dt`).
fn print_headline(a: &ReplayArgs, rep: &Report, dt: f64) -> Result<()> {
    let gens: Vec<String> = rep
        .generations
        .iter()
        .map(|(g, c)| format!("generation {g} from cycle {c}"))
        .collect();
    let span = rep.span.map_or("none".to_string(), |(f, l)| {
        format!(
            "cycles {f}..={l} ({:.3}..={:.3} s)",
            f as f64 * dt,
            l as f64 * dt
        )
    });
    outln!(
        "finsim replay: {} cycle(s) of {} file(s) through the daemon's cycle code{}{}; compared \
         {span}",
        rep.run,
        a.logs.len(),
        a.controller
            .as_ref()
            .map_or(String::new(), |c| format!(", every link on {c}")),
        if gens.is_empty() {
            String::new()
        } else {
            format!(", {}", gens.join(", "))
        }
    )?;
    Ok(())
}

fn write_csv(rep: &Report, path: &Path) -> Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create_new(path)?);
    let cols: Vec<String> = (1..=N_LINKS)
        .flat_map(|n| [format!("u{n}_logged"), format!("u{n}_replayed")])
        .collect();
    writeln!(w, "t_s,{}", cols.join(","))?;
    for (t, pairs) in &rep.series {
        let vals: Vec<String> = pairs
            .iter()
            .flat_map(|(l, r)| [format!("{l:e}"), format!("{r:e}")])
            .collect();
        writeln!(w, "{t},{}", vals.join(","))?;
    }
    w.flush()?;
    Ok(())
}

fn write_plot(rep: &Report, path: &Path) -> Result<()> {
    finforce::sim::output::ensure_font()?;
    finforce::sim::output::new_image(path)?;
    let draw = |e: &dyn std::fmt::Display| anyhow!("{e}");
    let root = BitMapBackend::new(path, (1100, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw(&e))?;
    let (t0, t1) = rep
        .series
        .first()
        .zip(rep.series.last())
        .map_or((0.0, 1.0), |(a, b)| (a.0, b.0.max(a.0 + 1e-3)));
    for (n, area) in root.split_evenly((N_LINKS, 1)).iter().enumerate() {
        let lim = rep
            .series
            .iter()
            .flat_map(|(_, p)| [p[n].0.abs(), p[n].1.abs()])
            .fold(1e-3f64, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "link {}: valve command, logged (blue) and replayed (red); difference (black)",
                    n + 1
                ),
                ("sans-serif", 16),
            )
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, -lim..lim)
            .map_err(|e| draw(&e))?;
        chart
            .configure_mesh()
            .x_desc("t, s")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| draw(&e))?;
        let line = |f: &dyn Fn(&(f64, f64)) -> f64| {
            rep.series
                .iter()
                .map(|(t, p)| (*t, f(&p[n])))
                .collect::<Vec<_>>()
        };
        for (pts, c) in [
            (line(&|p| p.0), BLUE),
            (line(&|p| p.1), RED),
            (line(&|p| p.1 - p.0), BLACK),
        ] {
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(1)))
                .map_err(|e| draw(&e))?;
        }
    }
    root.present().map_err(|e| draw(&e))?;
    Ok(())
}
