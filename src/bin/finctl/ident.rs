//! `finctl ident`: run an identification experiment on one link (or, `--all`, on each in turn)
//! and follow it to its end (a
//! progress bar with the time left), then name the log segment finlog wrote for it; `finctl
//! set --estimates FILE` (in main.rs) hands a link the estimates `finsim fit` wrote.

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::source::Source;
use anyhow::{bail, Context, Result};
use clap::Args;
use finforce::contract::IdentStatus;
use finforce::daemon::command::Command;
use finforce::outln;

#[path = "../common/excitation.rs"]
mod excitation;
use excitation::ExcitationArgs;

use super::{command, me, parse_seconds, Refused};

#[derive(Args)]
pub struct IdentArgs {
    /// Link, 1 (tail root) to 4.
    #[arg(long, required_unless_present = "all", conflicts_with = "all")]
    link: Option<usize>,
    /// Every link in turn, 1 to 4, each with the same excitation, the others as they are (the
    /// bench set-up: off, or force and spring links; the daemon refuses an experiment beside a
    /// position link); stops at the first experiment that does not finish.
    #[arg(long)]
    all: bool,
    #[command(flatten)]
    exc: ExcitationArgs,
    /// finlog's --out directory: wait for the experiment's log segment there and print it.
    #[arg(long)]
    log_dir: Option<PathBuf>,
    /// Longest wait for the daemon's answer, and for each state sample, s.
    #[arg(long, default_value_t = 5.0, value_parser = parse_seconds)]
    timeout: f64,
}

/// `finctl ident`.
pub fn ident(a: &IdentArgs) -> Result<()> {
    let exp = a.exc.config()?;
    if let Some(d) = &a.log_dir {
        if !d.is_dir() {
            bail!("--log-dir {}: not a directory", d.display());
        }
    }
    let links: Vec<usize> = match a.link {
        Some(l) => vec![l],
        None => (1..=finforce::model::N_LINKS).collect(),
    };
    // subscribed before the first command: no sample of an experiment is missed
    let sub = Source::open(&me())?;
    let mut segments = vec![];
    for (i, &l) in links.iter().enumerate() {
        match one(a, &sub, l, exp) {
            Ok(seg) => segments.push((l, seg)),
            Err(e) if links.len() > 1 => {
                let done: Vec<String> = links[..i].iter().map(|l| l.to_string()).collect();
                let done = if done.is_empty() {
                    "none".into()
                } else {
                    done.join(", ")
                };
                return Err(e.context(format!(
                    "finctl ident --all stopped at link {l} (links done: {done})"
                )));
            }
            Err(e) => return Err(e),
        }
    }
    if a.all {
        next_steps(&segments)?;
    }
    Ok(())
}

/// One link's experiment, followed to its end: the log segment that holds it, when `--log-dir`
/// names finlog's directory.
fn one(
    a: &IdentArgs,
    sub: &Source,
    user_link: usize,
    exp: finforce::daemon::ident::IdentConfig,
) -> Result<Option<PathBuf>> {
    let link = user_link.checked_sub(1).unwrap_or(usize::MAX);
    let r = command(&Command::Ident { link, exp }, a.timeout)?;
    let g = r.generation;
    outln!(
        "accepted: link {user_link} {} for {} s from configuration generation {g}",
        exp.excitation.signal.name(),
        exp.excitation.duration_s
    )?;
    let Ended {
        status,
        elapsed,
        cycle,
        least_gain,
        hold_m,
    } = follow(a, sub, link, g)?;
    if status != IdentStatus::Done {
        return Err(Refused(format!(
            "link {user_link}: the experiment ended at {elapsed:.2} s, cycle {cycle}: {}; the \
             link is back in its previous mode (or neutral, when faulted)",
            status.name()
        ))
        .into());
    }
    outln!("link {user_link}: done at cycle {cycle} ({elapsed:.1} s)")?;
    if least_gain < CUT_NOTE {
        outln!(
            "link {user_link}: the excitation was cut to {:.0} % of its amplitude where the rod \
             ran short of room (held at {:.1} mm): started nearer mid-stroke, the fit gets \
             more signal",
            least_gain * 100.0,
            hold_m * 1e3
        )?;
    }
    match &a.log_dir {
        Some(d) => {
            let p = segment(d, link, g, Duration::from_secs_f64(a.timeout))?;
            outln!("{}", p.display())?;
            Ok(Some(p))
        }
        None => {
            outln!(
                "(give --log-dir, finlog's --out directory, for the log segment that holds it)"
            )?;
            Ok(None)
        }
    }
}

/// After `--all`: how to fit each link's experiment and hand the estimates to it.
fn next_steps(segments: &[(usize, Option<PathBuf>)]) -> Result<()> {
    outln!("every link done; fit each and apply its estimates:")?;
    for (l, seg) in segments {
        let log = seg
            .as_ref()
            .map_or("FINLOG_DIR".to_string(), |p| p.display().to_string());
        outln!(
            "  finsim fit {log} --link {l} --out DIR && finctl set --link {l} --estimates \
             DIR/...-link{l}-estimates.toml"
        )?;
    }
    Ok(())
}

/// Below this gain the experiment's summary says that the excitation was cut.
const CUT_NOTE: f64 = 0.5;

/// How an experiment ended.
struct Ended {
    status: IdentStatus,
    /// Seconds into it.
    elapsed: f64,
    cycle: u64,
    /// The least gain the room left the excitation, of the states seen.
    least_gain: f64,
    /// The position held, m.
    hold_m: f64,
}

/// Follow experiment `g` on link `link` to its end, with a progress bar on stderr.
fn follow(a: &IdentArgs, sub: &Source, link: usize, g: u64) -> Result<Ended> {
    let wait = Duration::from_secs_f64(a.timeout);
    let tty = std::io::stderr().is_terminal();
    let mut last_print = Instant::now() - Duration::from_secs(10);
    let started = Instant::now();
    let mut least_gain = 1.0f64;
    let ended = loop {
        let Some(s) = sub.wait(wait)? else {
            bail!(
                "finforced published nothing for {} s: is it still running?",
                a.timeout
            );
        };
        let l = &s.links[link];
        if l.ident.generation != g || s.generation < g {
            if started.elapsed() > wait {
                bail!(
                    "no state shows the experiment within {} s of its acceptance",
                    a.timeout
                );
            }
            continue;
        }
        let st = IdentStatus::from_code(l.ident.status).unwrap_or(IdentStatus::Idle);
        if st == IdentStatus::Running {
            least_gain = least_gain.min(l.ident.gain);
        }
        if st.ended() {
            break Ended {
                status: st,
                elapsed: l.ident.elapsed_s,
                cycle: s.cycle,
                least_gain,
                hold_m: l.ident.hold_m,
            };
        }
        if last_print.elapsed() >= Duration::from_millis(if tty { 100 } else { 2000 }) {
            progress(l.ident.elapsed_s, l.ident.duration_s, tty)?;
            last_print = Instant::now();
        }
    };
    if tty {
        finforce::errln!();
    }
    Ok(ended)
}

fn progress(elapsed: f64, duration: f64, tty: bool) -> Result<()> {
    let frac = if duration > 0.0 {
        (elapsed / duration).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let width = 30;
    let done = (frac * width as f64).round() as usize;
    let bar = format!("[{}{}]", "#".repeat(done), " ".repeat(width - done));
    let text = format!(
        "{bar} {:3.0} %  {:.0} s left",
        frac * 100.0,
        (duration - elapsed).max(0.0)
    );
    let mut e = std::io::stderr().lock();
    if tty {
        write!(e, "\r{text}")?;
    } else {
        writeln!(e, "{text}")?;
    }
    e.flush()?;
    Ok(())
}

/// The finished file finlog wrote for experiment `g` on link `n` in `dir`.
fn segment(dir: &Path, n: usize, g: u64, wait: Duration) -> Result<PathBuf> {
    let tail = format!("-ident-l{}-g{g}.mcap", n + 1);
    let end = Instant::now() + wait;
    loop {
        let found = std::fs::read_dir(dir)
            .with_context(|| dir.display().to_string())?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.to_string_lossy().ends_with(&tail))
            .filter(|p| finished(p))
            .max();
        if let Some(p) = found {
            return Ok(p);
        }
        if Instant::now() > end {
            bail!(
                "the experiment is done, but {} holds no finished *{tail} within {} s: is finlog \
                 running with --out {}?",
                dir.display(),
                wait.as_secs_f64(),
                dir.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// An MCAP file whose footer is written (it ends with the magic).
fn finished(p: &Path) -> bool {
    std::fs::read(p).is_ok_and(|b| b.len() > 16 && b.ends_with(mcap::MAGIC))
}
