//! `finsim sweep`: a scenario's spring over a grid of stiffness and frequency, offline and in
//! parallel (`finforce::sim::sweep`), with a progress line and the time left; writes
//! `sweep.csv` and `sweep.png` (heat maps) into a new directory.

use std::io::{IsTerminal, Write as _};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use finforce::model::presets;
use finforce::outln;
use finforce::sim::sweep::{self, parse_axis, Point};

#[derive(clap::Args)]
pub struct SweepArgs {
    /// Spring stiffness axis, N/m: FROM:TO:N (N values, spaced geometrically) or one value.
    #[arg(long, required_unless_present = "tail")]
    ks: Option<String>,
    /// The whole tail instead of one link: every link an `arc` spring on the swim wave
    /// (`finsim tail`), the four stiffnesses scaled together over `--factor`, against `--freq`
    /// as the swim frequency; and every link in position mode on the same wave at each
    /// frequency. Writes tail.csv and tail.png.
    #[arg(long, conflicts_with_all = ["ks", "scenario", "link", "controller", "plant", "x0_amp_mm", "neighbor", "estimates", "settle", "seed"])]
    tail: bool,
    /// With --tail: each link's stiffness as a factor of its --rule's stiffness, FROM:TO:N or
    /// one value.
    #[arg(long)]
    factor: Option<String>,
    /// With --tail: what --factor multiplies: `within` (the stiffer of the link's resonant
    /// stiffness at the swim frequency and the softest spring predicted to keep it within the
    /// soft limit) or `resonant` (its resonant stiffness alone) [default: within].
    #[arg(long)]
    rule: Option<String>,
    /// With --tail: the configuration the tail starts from (default: the annotated example).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Rest-position frequency axis, Hz: FROM:TO:N or one value.
    #[arg(long)]
    freq: String,
    /// Base scenario (see `finsim scenarios`): its plant, link, amplitude and settle time.
    #[arg(long, default_value = "spring-1.0hz")]
    scenario: String,
    /// The spring link, 1-4.
    #[arg(long)]
    link: Option<usize>,
    /// Force controller: linear, linear-vcuuv, slide2, slide3 or arc (default arc, as the
    /// example configuration runs its spring).
    #[arg(long, default_value = "arc")]
    controller: String,
    /// Plant preset name or TOML file.
    #[arg(long)]
    plant: Option<String>,
    /// Rest-position amplitude, mm.
    #[arg(long)]
    x0_amp_mm: Option<f64>,
    /// A neighbour link in motion, LINK:AMP_DEG:FREQ_HZ.
    #[arg(long)]
    neighbor: Option<String>,
    /// Controller estimates: nominal, appendix-b, or a file `finsim fit` wrote.
    #[arg(long)]
    estimates: Option<String>,
    /// Figures start after this time, s.
    #[arg(long)]
    settle: Option<f64>,
    /// Whole periods averaged per point after the settle time.
    #[arg(long, default_value_t = 4)]
    periods: u32,
    /// Sensor noise seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Points run at once (default: the machine's CPUs).
    #[arg(long)]
    jobs: Option<usize>,
    /// Directory for sweep.csv and sweep.png (created; never over existing files).
    #[arg(long)]
    out: PathBuf,
}

fn base(a: &SweepArgs) -> Result<finforce::sim::Scenario> {
    let run = super::RunArgs {
        scenario: a.scenario.clone(),
        plant: a.plant.clone(),
        controller: Some(a.controller.clone()),
        coupling: None,
        arc_without: None,
        link: a.link,
        ks_n_per_m: None,
        x0_amp_mm: a.x0_amp_mm,
        force_limit_n: None,
        x0_freq: None,
        neighbor: a.neighbor.clone(),
        force: None,
        estimates: a.estimates.clone(),
        param_error: None,
        duration: None,
        settle: a.settle,
        rate: None,
        seed: a.seed,
        json: false,
        csv: None,
        plot: None,
    };
    let s = super::scenario_from(&run)?;
    if s.force.is_some() {
        bail!(
            "--scenario {}: a force-mode scenario; a sweep needs a spring",
            a.scenario
        );
    }
    if s.x0_amp_m <= 0.0 {
        bail!(
            "--scenario {}: its rest position does not move (x0 amplitude 0): give --x0-amp-mm",
            a.scenario
        );
    }
    Ok(s)
}

/// The progress line: points done, time spent, time left.
fn progress(started: Instant, done: usize, total: usize, tty: bool) {
    let el = started.elapsed().as_secs_f64();
    let left = el / done.max(1) as f64 * (total - done) as f64;
    let width = 30;
    let filled = width * done / total.max(1);
    let line = format!(
        "[{}{}] {done}/{total} points, {el:.0} s, about {left:.0} s left",
        "#".repeat(filled),
        ".".repeat(width - filled)
    );
    let mut err = std::io::stderr().lock();
    if tty {
        let _ = write!(err, "\r{line}");
        if done == total {
            let _ = writeln!(err);
        }
    } else if done == total || (done * 10 / total.max(1)) != ((done - 1) * 10 / total.max(1)) {
        let _ = writeln!(err, "{line}");
    }
}

/// `finsim sweep`.
pub fn sweep(a: &SweepArgs) -> Result<()> {
    if a.tail {
        return tail_sweep(a);
    }
    if a.factor.is_some() || a.config.is_some() || a.rule.is_some() {
        bail!(
            "--factor, --rule and --config go with --tail (the whole tail); one link's sweep \
             takes --ks"
        );
    }
    let (ks, freq, jobs) = check(a)?;
    let base = base(a)?;
    let plant = presets::load(&base.plant).with_context(|| format!("plant {}", base.plant))?;
    let (csv, png) = out_files(a, "sweep")?;
    let total = ks.len() * freq.len();
    finforce::errln!(
        "finsim sweep: {total} points ({} Ks x {} frequencies) of {} on link {}, {} on {} thread(s)",
        ks.len(),
        freq.len(),
        base.controller.name(),
        base.link,
        base.plant,
        jobs
    );
    let started = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let lock = Mutex::new(());
    let points: Vec<Point> =
        sweep::run_grid(&base, &plant, &ks, &freq, a.periods, jobs, &|d, t| {
            let _g = lock.lock();
            progress(started, d, t, tty);
        })?;
    sweep::write_csv(&points, Some((&plant, base.link)), &csv)?;
    let title = format!(
        "finsim sweep: link {} spring on {}, x0 {:.2} mm, {}",
        base.link,
        base.controller.name(),
        base.x0_amp_m * 1e3,
        base.plant
    );
    sweep::write_maps(&points, &ks, &freq, (&plant, base.link), &title, &png)?;
    outln!("{}", csv.display())?;
    outln!("{}", png.display())?;
    print_summary(&points)
}

/// `finsim sweep --tail`: the whole tail as springs over (factor, frequency), and in position
/// mode at each frequency.
fn tail_sweep(a: &SweepArgs) -> Result<()> {
    use finforce::sim::tail;
    let factors = parse_axis("factor", a.factor.as_deref().unwrap_or("1"), 0.01, 100.0)?;
    let rule = super::stiffness_rule(a.rule.as_deref().unwrap_or("within"))?;
    let freq = parse_axis("freq", &a.freq, 0.05, 5.0)?;
    let jobs = jobs(a)?;
    let base = match &a.config {
        Some(p) => finforce::daemon::config::Config::load(p)?,
        None => finforce::daemon::config::Config::example(),
    };
    let plant = presets::load(&base.plant).with_context(|| format!("plant {}", base.plant))?;
    let (csv, png) = out_files(a, "tail")?;
    finforce::errln!(
        "finsim sweep --tail: {} points ({} factors x {} frequencies, and position mode at each) \
         on {}, {} thread(s)",
        (factors.len() + 1) * freq.len(),
        factors.len(),
        freq.len(),
        base.plant,
        jobs
    );
    let started = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let lock = Mutex::new(());
    let axis = (factors.as_slice(), rule);
    let points = tail::run_tail_grid(&base, &plant, axis, &freq, a.periods, jobs, &|d, t| {
        let _g = lock.lock();
        progress(started, d, t, tty);
    })?;
    tail::write_tail_csv(&points, &csv)?;
    tail::write_tail_maps(&points, &factors, &freq, &png)?;
    outln!("{}", csv.display())?;
    outln!("{}", png.display())?;
    print_tail_summary(&points)
}

/// The most efficient stable spring tail, beside position mode on its wave.
fn print_tail_summary(points: &[finforce::sim::tail::TailPoint]) -> Result<()> {
    let best = points
        .iter()
        .filter(|p| p.stable && p.factor.is_some())
        .max_by(|x, y| x.efficiency.total_cmp(&y.efficiency));
    let Some(b) = best else {
        return Ok(outln!("no spring tail ran stable")?);
    };
    outln!(
        "most efficient spring tail: {:.2} x resonant at {:.3} Hz, {:.1} % ({:.2} W of {:.1} W \
         drawn; worst link's tracking {:.1} %)",
        b.factor.unwrap_or(f64::NAN),
        b.freq_hz,
        100.0 * b.efficiency,
        b.mech_w,
        b.hydraulic_w,
        finforce::sim::tail::worst_error_pct(b)
    )?;
    if let Some(p) = points
        .iter()
        .find(|p| p.factor.is_none() && p.freq_hz == b.freq_hz)
    {
        outln!(
            "position mode on the same wave: {:.1} % ({:.2} W of {:.1} W drawn)",
            100.0 * p.efficiency,
            p.mech_w,
            p.hydraulic_w
        )?;
    }
    Ok(())
}

/// The options, checked before anything runs: the two axes and the threads to run them on.
fn check(a: &SweepArgs) -> Result<(Vec<f64>, Vec<f64>, usize)> {
    let ks = parse_axis("ks", a.ks.as_deref().unwrap_or_default(), 100.0, 1.0e6)?;
    let freq = parse_axis("freq", &a.freq, 0.01, 20.0)?;
    Ok((ks, freq, jobs(a)?))
}

/// The whole periods per point and the threads to run the points on, checked.
fn jobs(a: &SweepArgs) -> Result<usize> {
    if !(1..=100).contains(&a.periods) {
        bail!("--periods {}: 1..=100 whole periods per point", a.periods);
    }
    Ok(match a.jobs {
        Some(0) => bail!("--jobs 0: at least one"),
        Some(j) if j > 256 => bail!("--jobs {j}: at most 256"),
        Some(j) => j,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}

/// `NAME.csv` and `NAME.png` in `--out` (created); neither may exist yet.
fn out_files(a: &SweepArgs, name: &str) -> Result<(PathBuf, PathBuf)> {
    finforce::files::out_dir("--out", &a.out)?;
    let (csv, png) = (
        a.out.join(format!("{name}.csv")),
        a.out.join(format!("{name}.png")),
    );
    for p in [&csv, &png] {
        if p.exists() {
            bail!(
                "{}: exists; name another --out (nothing is overwritten)",
                p.display()
            );
        }
    }
    Ok((csv, png))
}

/// The most efficient stable point, and how many were unstable.
fn print_summary(points: &[Point]) -> Result<()> {
    let unstable = points.iter().filter(|p| !p.stable).count();
    let best = points
        .iter()
        .filter(|p| p.stable)
        .max_by(|x, y| x.efficiency.total_cmp(&y.efficiency));
    if let Some(b) = best {
        outln!(
            "most efficient: Ks {:.0} N/m at {:.3} Hz, {:.1} % ({:.2} W into the fin of {:.1} W \
             drawn, tracking {:.2} %)",
            b.ks_n_per_m,
            b.freq_hz,
            100.0 * b.efficiency,
            b.mean_mech_w,
            b.mean_hydraulic_w,
            b.rms_error_pct
        )?;
    }
    if unstable > 0 {
        outln!("{unstable} point(s) unstable (black on the maps, `stable` false in the CSV)")?;
    }
    Ok(())
}
