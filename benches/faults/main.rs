//! The fault matrix, run by `tools/faults` on vcan0 (in the VM when the
//! kernel has none): every fault the project knows is injected into a running lock-step pair
//! (`finsim can --lockstep`, `finforced --lockstep`, finlog recording), and each row of
//! `docs/reliability.md` is measured from what the run left: the frames on the wire (tap) and
//! the daemon's published states (finlog's MCAP). Figures, not tests: nothing here asserts
//! a goal, a run that cannot measure a figure writes "not measured" and why.
//!
//! `cargo bench --bench faults -- [--out FILE] [--only NAME]`; needs root (tc, ip, mount).
//!
//! Counting: a fault's *evidence* is the first cycle whose inputs show it (a frame missing,
//! a bad CRC, a repeated counter, on the wire; a bus error in the published state), its
//! *detection* the first published cycle with the link's fault latched, *neutral* the first
//! cycle whose valve frames on the wire carry spool 0 and no enable for the affected links.
//! Both are counted in cycles from the evidence.

mod attacks;
#[allow(dead_code)]
#[path = "../../tests/support/procs.rs"]
mod procs;
mod record;
mod rig;
#[allow(dead_code)]
#[path = "../../tests/support/rogue.rs"]
mod rogue;
mod scenarios;

use std::io::Write;
use std::path::PathBuf;

/// One row of the matrix.
#[derive(Debug, Clone, Default)]
pub struct Row {
    /// The fault.
    pub fault: String,
    /// How it was injected.
    pub how: String,
    /// Cycles from the evidence to the latched fault.
    pub detected: String,
    /// Cycles from the evidence to a neutral valve frame.
    pub neutral: String,
    /// The fault code in the published state (and the daemon's line).
    pub code: String,
    /// How it is recovered, measured.
    pub recovery: String,
    /// Cycles lost from the log.
    pub log: String,
    /// The daemon afterwards.
    pub daemon: String,
}

/// A line a process printed, for a table cell: without its level and the run directory's
/// path, on one line.
pub fn clean(l: &str) -> String {
    let l = l.trim();
    let l = ["INFO ", "WARN ", "ERROR "]
        .iter()
        .find_map(|p| l.strip_prefix(p))
        .unwrap_or(l);
    let work = rig::work_dir();
    let l = l.trim().replace(&format!("{}/", work.display()), "");
    l.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// A count of cycles from `from` to `to`, or why there is none.
pub fn cycles(from: Option<u64>, to: Option<u64>, none: &str) -> String {
    match (from, to) {
        (Some(a), Some(b)) => format!("{}", b.saturating_sub(a)),
        (None, _) => "no evidence on the wire".into(),
        (_, None) => none.into(),
    }
}

fn main() {
    let mut out = PathBuf::from("target/reliability.md");
    let mut only: Option<String> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = args.next().expect("--out FILE").into(),
            "--only" => only = args.next(),
            "--bench" => {}
            other => {
                eprintln!("faults: unknown argument {other:?} (--out FILE, --only NAME)");
                std::process::exit(2);
            }
        }
    }
    let mut rows = vec![];
    for (name, run) in scenarios::ALL {
        if only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        eprintln!("== {name}");
        let row = run();
        eprintln!("   {row:?}");
        rows.push(row);
    }
    let text = report(&rows);
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    let mut f =
        std::fs::File::create(&out).unwrap_or_else(|e| panic!("--out {}: {e}", out.display()));
    f.write_all(text.as_bytes()).unwrap();
    eprintln!("faults: wrote {} ({} rows)", out.display(), rows.len());
}

fn report(rows: &[Row]) -> String {
    let env = environment();
    let mut s = String::new();
    s += "# Reliability: the fault matrix\n\n";
    s += "Written by `tools/faults` (`cargo bench --bench faults`): every fault below was injected into a \
running `finsim can --lockstep` / `finforced --lockstep` pair on vcan0, with finlog recording, and each \
figure was read from that run's frames on the wire and its published states. Nothing here is written by \
hand; rerun `tools/faults` to regenerate it.\n\n";
    s += "- **evidence**: the first cycle whose inputs show the fault (a frame missing or corrupt, a \
counter repeated, a reading repeated, on the wire; a bus error in the published state).\n";
    s += "- **detected**: cycles from the evidence to the first published state with the fault latched.\n";
    s += "- **neutral**: cycles from the evidence to the first valve frame on the wire with spool 0 and no \
enable for the affected links (with `input_fail_cycles = 2`, the cycle of the second bad input).\n";
    s += "- **log**: cycles of the daemon's run missing from finlog's files (finlog's own count of missed \
cycles in brackets).\n";
    s += "- Link faults are injected on link 3 (the spring) unless the row says otherwise; the \
configuration is `systemd/finforced.toml` with the neighbours still.\n";
    s += "- The last rows are attacks (docs/security.md): a remote viewer, a rogue answerer, a \
replayed request, a web page; for them *detected* is what refused it, or the e-stop's cycles.\n\n";
    if !env.is_empty() {
        s += "Where it ran:\n\n```\n";
        s += &env;
        s += "```\n\n";
    }
    s += "| fault | injected | detected (cycles) | neutral (cycles) | fault code | recovery | log | daemon |\n";
    s += "|---|---|---|---|---|---|---|---|\n";
    for r in rows {
        let cells = [
            &r.fault,
            &r.how,
            &r.detected,
            &r.neutral,
            &r.code,
            &r.recovery,
            &r.log,
            &r.daemon,
        ];
        let cells: Vec<String> = cells.iter().map(|c| c.replace('|', "\\|")).collect();
        s += &format!("| {} |\n", cells.join(" | "));
    }
    s += "\nLock-step (the emulator answers each SYNC at once, cycles run back to back) makes every count \
exact and repeatable; it has no schedule, so a fault that is about time (a late frame) is checked on \
the wall clock by the unit tests named in its row, not here.\n";
    s
}

/// Where it ran: the date, the commit, the kernel, virtualised or not, CPUs.
fn environment() -> String {
    let sh = |cmd: &str, args: &[&str]| {
        std::process::Command::new(cmd)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
            .unwrap_or_else(|| "?".into())
    };
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    format!(
        "date: {}, finforce {}\nkernel: {}\nvirtualised: {}\ncpus: {}\n",
        sh("date", &["-u", "+%Y-%m-%dT%H:%M:%SZ"]),
        sh(
            "git",
            &["-c", "safe.directory=*", "rev-parse", "--short", "HEAD"]
        ),
        sh("uname", &["-r"]),
        if cpuinfo.contains("hypervisor") {
            "yes"
        } else {
            "no"
        },
        std::thread::available_parallelism().map_or(0, |n| n.get()),
    )
}
