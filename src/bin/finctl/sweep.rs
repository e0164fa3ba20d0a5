//! `finctl sweep`: the offline sweep's grid on the vehicle. Steps a spring
//! link's stiffness and rest-position frequency through the grid, each step an ordinary
//! validated `finctl set` (a refused one stops the sweep, with the daemon's reason); at each
//! point waits out the settle time on the daemon's clock, then averages the link's power
//! figures over whole periods of its reference (`CycleState.links[n].power`) and its tracking
//! error over the same cycles; prints a line per point and writes the CSV `finsim sweep` writes.
//! Afterwards, or on Ctrl-C, a fault or the e-stop, the link's spring goes back to what it was.
//! Every wait is on the state stream (never a sleep), bounded on the wall clock only to notice a
//! daemon that stopped.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::source::Source;
use anyhow::{bail, Context, Result};
use finforce::contract::{CycleState, LinkMode, LinkSample, LinkSetpoint};
use finforce::control::power::PeriodMean;
use finforce::daemon::command::{Command, LinkChange};
use finforce::ipc::command_service::CommandReply;
use finforce::outln;
use finforce::sim::sweep::{parse_axis, write_csv, Point};

#[derive(clap::Args)]
pub struct SweepArgs {
    /// Link, 1 (tail root) to 4; it must be in spring mode.
    #[arg(long)]
    link: usize,
    /// Spring stiffness axis, N/m: FROM:TO:N (spaced geometrically) or one value.
    #[arg(long)]
    ks: String,
    /// Rest-position frequency axis, Hz: FROM:TO:N or one value.
    #[arg(long)]
    freq: String,
    /// Rest-position amplitude for the sweep, mm (default: the link's own, which must move).
    #[arg(long)]
    x0_amp_mm: Option<f64>,
    /// Time at each point before its figures are taken, s of the daemon's clock.
    #[arg(long, default_value_t = 2.0)]
    settle: f64,
    /// Whole periods averaged at each point.
    #[arg(long, default_value_t = 3)]
    periods: u32,
    /// Write the points to this CSV (a new file, never over one).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Longest wait for each answer, s.
    #[arg(long, default_value_t = 2.0, value_parser = crate::parse_seconds)]
    timeout: f64,
}

/// Why a sweep stopped early.
enum Stop {
    Interrupted,
    Faulted(String),
}

/// What the grid gave: the points measured, and why it ended before its last one if it did.
struct Grid {
    points: Vec<Point>,
    /// Stopped by Ctrl-C, a fault or the e-stop.
    ended: Option<Stop>,
    /// A point the daemon refused or never ran.
    failed: Option<anyhow::Error>,
}

/// One point's sums over its whole periods: power through `mean`, tracking and saturation
/// per cycle.
#[derive(Default)]
struct Tally {
    mean: PeriodMean,
    se: f64,
    sr: f64,
    sat: u64,
    cycles: u64,
}

impl Tally {
    /// Add one cycle's tracking error, reference and saturation of link sample `l`.
    fn add_cycle(&mut self, l: &LinkSample) {
        self.se += l.error_n * l.error_n;
        self.sr += l.reference * l.reference;
        self.sat += u64::from(l.gate & 1 != 0);
        self.cycles += 1;
    }

    /// The point at stiffness `ks` and frequency `freq` these sums make.
    fn point(&self, ks: f64, freq: f64) -> Point {
        let mean = &self.mean;
        Point {
            ks_n_per_m: ks,
            freq_hz: freq,
            rms_error_pct: 100.0 * (self.se / self.sr.max(1e-12)).sqrt(),
            mean_mech_w: mean.mech_w(),
            work_per_cycle_j: mean.work_per_cycle_j(),
            returned_per_cycle_j: mean.returned_per_cycle_j(),
            mean_hydraulic_w: mean.hydraulic_w(),
            efficiency: mean.efficiency(),
            periods: mean.periods,
            saturation_fraction: self.sat as f64 / self.cycles.max(1) as f64,
            stable: true,
        }
    }
}

struct Sweep<'a> {
    a: &'a SweepArgs,
    n: usize,
    sub: Source,
    stop: Arc<AtomicBool>,
    /// A point's change was sent (it may have applied even when its answer did not come).
    sent: std::cell::Cell<bool>,
}

impl Sweep<'_> {
    /// The next state, or why the sweep must stop; the wall clock only bounds a dead daemon.
    fn next(&self, deadline: Instant) -> Result<std::result::Result<CycleState, Stop>> {
        loop {
            if self.stop.load(Ordering::Relaxed) {
                return Ok(Err(Stop::Interrupted));
            }
            if Instant::now() > deadline {
                bail!("no progress from finforced: is its control loop running?");
            }
            let Some(s) = self.sub.wait(Duration::from_millis(100))? else {
                continue;
            };
            let l = &s.links[self.n];
            if s.estop != 0 {
                return Ok(Err(Stop::Faulted("the e-stop latched".into())));
            }
            if let Some(f) = finforce::contract::fault_name(l.fault) {
                return Ok(Err(Stop::Faulted(format!(
                    "link {} faulted ({f})",
                    self.n + 1
                ))));
            }
            return Ok(Ok(s));
        }
    }

    /// One point: set it, wait out the settle time, average whole periods.
    fn point(
        &self,
        ks: f64,
        freq: f64,
        amp: Option<f64>,
    ) -> Result<std::result::Result<Point, Stop>> {
        let r = self.set(ks, freq, amp)?;
        let expect_s = self.a.settle + f64::from(self.a.periods + 2) / freq;
        let deadline = Instant::now() + Duration::from_secs_f64(30.0 + 5.0 * expect_s);
        let settled = match self.settled(&r, deadline)? {
            Ok(s) => s,
            Err(e) => return Ok(Err(e)),
        };
        Ok(self.tally(&settled, deadline)?.map(|t| t.point(ks, freq)))
    }

    /// Send the point's stiffness, frequency and (for the first point) amplitude as an
    /// ordinary `finctl set`.
    fn set(&self, ks: f64, freq: f64, amp: Option<f64>) -> Result<CommandReply> {
        let change = LinkChange {
            ks_n_per_m: Some(ks),
            x0_freq_hz: Some(freq),
            x0_amp_mm: amp,
            ..LinkChange::default()
        };
        self.sent.set(true);
        super::command(
            &Command::SetLink {
                link: self.n,
                change,
            },
            self.a.timeout,
        )
        .with_context(|| format!("the point Ks {ks:.0} N/m at {freq} Hz"))
    }

    /// The first state past the settle time, counted in the daemon's cycles from the first
    /// that runs the point `r` set.
    fn settled(
        &self,
        r: &CommandReply,
        deadline: Instant,
    ) -> Result<std::result::Result<CycleState, Stop>> {
        loop {
            let s = match self.next(deadline)? {
                Ok(s) => s,
                Err(e) => return Ok(Err(e)),
            };
            if s.generation >= r.generation
                && (s.cycle.saturating_sub(r.cycle)) as f64 * s.period_s >= self.a.settle
            {
                return Ok(Ok(s));
            }
        }
    }

    /// The sums over `--periods` whole periods of the link's reference after `settled`.
    fn tally(
        &self,
        settled: &CycleState,
        deadline: Instant,
    ) -> Result<std::result::Result<Tally, Stop>> {
        // the period in progress at the settle mark may hold the previous point: not counted
        let mut last = settled.links[self.n].power.periods;
        let mut skip = true;
        let mut t = Tally::default();
        while t.mean.periods < u64::from(self.a.periods) {
            let s = match self.next(deadline)? {
                Ok(s) => s,
                Err(e) => return Ok(Err(e)),
            };
            let l = &s.links[self.n];
            if l.power.periods != last {
                last = l.power.periods;
                if skip {
                    skip = false;
                    continue;
                }
                t.mean.add(&finforce::control::power::PowerSample {
                    period_s: l.power.period_s,
                    work_j: l.power.work_j,
                    returned_j: l.power.returned_j,
                    hydraulic_j: l.power.hydraulic_j,
                    ..Default::default()
                });
            }
            if !skip {
                t.add_cycle(l);
            }
        }
        Ok(Ok(t))
    }

    /// The link's spring before the sweep, once its first state shows it healthy and in
    /// spring mode with a moving rest position; `None` when interrupted first.
    fn spring_before(&self) -> Result<Option<LinkSetpoint>> {
        let a = self.a;
        let first = match self.next(Instant::now() + Duration::from_secs_f64(a.timeout.max(2.0)))? {
            Ok(s) => s,
            Err(Stop::Interrupted) => return Ok(None),
            Err(Stop::Faulted(why)) => bail!("{why}: reset it before a sweep"),
        };
        let l = &first.links[self.n];
        if l.mode != LinkMode::Spring.code() {
            bail!(
                "link {} is in {} mode: finctl sweep drives a spring (`finctl set --link {} --mode \
                 spring` first)",
                a.link,
                finforce::contract::mode_name(l.mode),
                a.link
            );
        }
        let sp = l.setpoint;
        if a.x0_amp_mm.is_none() && sp.x0_amp_m <= 0.0 {
            bail!(
                "link {}'s rest position does not move (amplitude 0): give --x0-amp-mm",
                a.link
            );
        }
        Ok(Some(sp))
    }

    /// Every point of the grid in turn, each printed as it is measured, until the last or
    /// the first that stops the sweep.
    fn grid(&self, ks: &[f64], freq: &[f64]) -> Result<Grid> {
        let mut points = vec![];
        let mut ended = None;
        let mut failed = None;
        'grid: for &k in ks {
            for &f in freq {
                let amp = if points.is_empty() {
                    self.a.x0_amp_mm
                } else {
                    None
                };
                match self.point(k, f, amp) {
                    Ok(Ok(p)) => {
                        print_point(&p)?;
                        points.push(p);
                    }
                    Ok(Err(e)) => {
                        ended = Some(e);
                        break 'grid;
                    }
                    Err(e) => {
                        failed = Some(e);
                        break 'grid;
                    }
                }
            }
        }
        Ok(Grid {
            points,
            ended,
            failed,
        })
    }

    /// Put the link's spring back to `sp`, and wait until a published state runs it.
    fn put_back(&self, sp: &LinkSetpoint) -> Result<Result<CommandReply>> {
        let original = LinkChange {
            ks_n_per_m: Some(sp.ks_n_per_m),
            x0_amp_mm: Some(sp.x0_amp_m * 1e3),
            x0_freq_hz: Some(sp.x0_freq_hz),
            ..LinkChange::default()
        };
        let back = super::command(
            &Command::SetLink {
                link: self.n,
                change: original,
            },
            self.a.timeout,
        );
        // said only once a published state runs it (so a status after this shows it too)
        if let Ok(r) = &back {
            self.await_generation(r.generation)?;
        }
        Ok(back)
    }

    /// Wait (bounded by the timeout) for a published state of generation `g` or later, and
    /// say so when none comes.
    fn await_generation(&self, g: u64) -> Result<()> {
        let end = Instant::now() + Duration::from_secs_f64(self.a.timeout.max(2.0));
        let mut seen = false;
        while !seen && Instant::now() < end {
            seen = self
                .sub
                .wait(Duration::from_millis(100))?
                .is_some_and(|s| s.generation >= g);
        }
        if !seen {
            finforce::errln!("finctl: accepted, but no published state shows generation {g} yet");
        }
        Ok(())
    }
}

/// The link's spring before the sweep, put back on every way out of it once a point was sent:
/// by [`Self::finish`] on the way the sweep ends, or on drop when an error (a closed stdout, a
/// full disk, an `--out` that cannot be written) or a panic leaves early.
struct Restore<'a> {
    sw: &'a Sweep<'a>,
    sp: LinkSetpoint,
    armed: bool,
}

impl Restore<'_> {
    /// Put the spring back now, and say how it went.
    fn finish(mut self) -> Result<Result<CommandReply>> {
        self.armed = false;
        self.sw.put_back(&self.sp)
    }
}

impl Drop for Restore<'_> {
    fn drop(&mut self) {
        // nothing to put back before the first point was sent
        if !self.armed || !self.sw.sent.get() {
            return;
        }
        let link = self.sw.a.link;
        match self.sw.put_back(&self.sp) {
            Ok(Ok(_)) => finforce::errln!("finctl: sweep stopped early; link {link} put back"),
            Ok(Err(e)) | Err(e) => finforce::errln!(
                "finctl: could not put link {link} back: {}",
                finforce::console::message(e.as_ref())
            ),
        }
    }
}

/// `finctl sweep`.
pub fn sweep(a: &SweepArgs) -> Result<()> {
    let (n, ks, freq) = check(a)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("signal handler")?;
    }
    let sub = Source::open(&super::me())?;
    let sw = Sweep {
        a,
        n,
        sub,
        stop,
        sent: std::cell::Cell::new(false),
    };
    let Some(sp) = sw.spring_before()? else {
        return Ok(());
    };
    let restore = Restore {
        sw: &sw,
        sp,
        armed: true,
    };
    // an early return from here on drops `restore`, which puts the spring back
    let grid = measure(&sw, &ks, &freq)?;
    // back to the spring it had, whatever happened (the e-stop keeps the valves neutral)
    let back = restore.finish()?;
    match &back {
        Ok(r) => outln!(
            "link {} back to Ks {:.0} N/m, x0 {:.2} mm at {:.2} Hz (generation {})",
            a.link,
            sp.ks_n_per_m,
            sp.x0_amp_m * 1e3,
            sp.x0_freq_hz,
            r.generation
        )?,
        Err(e) => finforce::errln!(
            "finctl: could not put link {} back: {}",
            a.link,
            finforce::console::message(e.as_ref())
        ),
    }
    outcome(grid, back)
}

/// The sweep's table: its header, every point's line as it is measured, then the CSV.
fn measure(sw: &Sweep, ks: &[f64], freq: &[f64]) -> Result<Grid> {
    let a = sw.a;
    outln!(
        "finctl sweep: link {}, {} points; each point {} s then {} period(s)",
        a.link,
        ks.len() * freq.len(),
        a.settle,
        a.periods
    )?;
    outln!("Ks N/m     freq Hz  error %  mech W    hyd W     work J/cyc  efficiency")?;
    let grid = sw.grid(ks, freq)?;
    if let Some(p) = &a.out {
        write_csv(&grid.points, None, p)?;
        outln!("{}", p.display())?;
    }
    Ok(grid)
}

/// The options, checked before anything is sent: the link's index and the two axes.
fn check(a: &SweepArgs) -> Result<(usize, Vec<f64>, Vec<f64>)> {
    let n = match a.link {
        1..=4 => a.link - 1,
        l => bail!("--link {l}: 1 (tail root) to 4"),
    };
    let ks = parse_axis("ks", &a.ks, 100.0, 1.0e6)?;
    let freq = parse_axis("freq", &a.freq, 0.01, 20.0)?;
    if !(a.settle.is_finite() && (0.0..=600.0).contains(&a.settle)) {
        bail!("--settle {}: 0 to 600 s", a.settle);
    }
    if !(1..=100).contains(&a.periods) {
        bail!("--periods {}: 1..=100 whole periods per point", a.periods);
    }
    if let Some(p) = &a.out {
        if p.exists() {
            bail!(
                "--out {}: exists; remove it or name another file (nothing is overwritten)",
                p.display()
            );
        }
    }
    Ok((n, ks, freq))
}

/// One measured point's line of the table.
fn print_point(p: &Point) -> Result<()> {
    outln!(
        "{:<10.0} {:<8.3} {:<8.2} {:<9.3} {:<9.2} {:<11.3} {:.4}",
        p.ks_n_per_m,
        p.freq_hz,
        p.rms_error_pct,
        p.mean_mech_w,
        p.mean_hydraulic_w,
        p.work_per_cycle_j,
        p.efficiency
    )?;
    Ok(())
}

/// The sweep's result once the spring is back: a failed point's error first, then why the
/// grid stopped, else whether the spring went back.
fn outcome(grid: Grid, back: Result<CommandReply>) -> Result<()> {
    if let Some(e) = grid.failed {
        return Err(e);
    }
    match grid.ended {
        Some(Stop::Interrupted) => bail!("interrupted after {} point(s)", grid.points.len()),
        Some(Stop::Faulted(why)) => {
            bail!("stopped after {} point(s): {why}", grid.points.len())
        }
        None => back.map(|_| ()),
    }
}
