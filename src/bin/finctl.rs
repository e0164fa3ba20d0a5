//! finctl: the supervisor CLI that attaches to a running finforced through iceoryx2 (issue #5).
//! Now: `status`, `echo`, `hz` on the `finforce/state` service. Commands (`set`, `swim`,
//! `estop`, `reset`) and the live view (`attach`) follow; until then SIGUSR1 (e-stop) and
//! SIGUSR2 (reset) to finforced do the safety ones.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use finforce::ipc::{view, StateSubscriber};

#[derive(Parser)]
#[command(name = "finctl", version, about = "Attach to a running finforced")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// One snapshot: modes, forces, faults, timing, counters.
    Status {
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Longest wait for a sample, s.
        #[arg(long, default_value_t = 2.0)]
        timeout: f64,
    },
    /// Print every state sample as a JSON line.
    Echo {
        /// Stop after this many.
        #[arg(long)]
        count: Option<u64>,
    },
    /// Rate of the state service and gaps in its cycle counter.
    Hz {
        /// Measure this long, s.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse().cmd) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("finctl: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cmd: Cmd) -> Result<()> {
    let sub = StateSubscriber::open(&format!("finctl-{}", std::process::id()))?;
    match cmd {
        Cmd::Status { json, timeout } => {
            let Some(mut s) = sub.wait(Duration::from_secs_f64(timeout))? else {
                bail!("finforced publishes nothing (stopped, or stuck): no sample in {timeout} s");
            };
            // the newest queued sample
            while let Some(n) = sub.next()? {
                s = n;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&view::to_json(&s))?);
            } else {
                print!("{}", view::to_text(&s));
            }
        }
        Cmd::Echo { count } => {
            let mut n = 0;
            while count.is_none_or(|c| n < c) {
                if let Some(s) = sub.wait(Duration::from_secs(5))? {
                    println!("{}", view::to_json(&s));
                    n += 1;
                } else {
                    bail!("no sample for 5 s");
                }
            }
        }
        Cmd::Hz { seconds } => {
            let start = Instant::now();
            let (mut n, mut gaps, mut last) = (0u64, 0u64, None::<u64>);
            while start.elapsed().as_secs_f64() < seconds {
                if let Some(s) = sub.wait(Duration::from_millis(100))? {
                    if let Some(l) = last {
                        gaps += s.cycle.saturating_sub(l + 1);
                    }
                    last = Some(s.cycle);
                    n += 1;
                }
            }
            let dt = start.elapsed().as_secs_f64();
            println!(
                "finforce/state: {:.1} Hz over {dt:.1} s, {n} samples, {gaps} missed",
                n as f64 / dt
            );
        }
    }
    Ok(())
}
