//! Across vcan0: a run of `finforced --lockstep` against `finsim can
//! --lockstep`, logged by `finlog` (the state every cycle, each generation's configuration from
//! `finforce/config`), with a live `finctl set` in it, replays through `finsim replay` with
//! every valve command bit-identical; with another controller it reports the differences and
//! exits 1. Every wait is on an event (a line, a SYNC, a reply), never on the run's length.

use std::process::Command;

use finforce::can::codec;
use finforce::can::SocketBus;

use super::daemon::{config_file, daemon, finctl, finlog, log_files, stop_daemon, wait_cycle};
use super::example::EXAMPLE;
use super::{vcan, Proc, FINSIM, IFACE};

fn replay(args: &[&str], files: &[std::path::PathBuf]) -> (Option<i32>, String) {
    let o = Command::new(FINSIM)
        .arg("replay")
        .args(files)
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.code(), text)
}

#[test]
fn a_run_finlog_logged_replays_bit_identical_through_finsim_replay() {
    let Some(_bus) = vcan() else { return };
    // the example as the vehicle runs it: three links swimming, link 3 a spring on arc
    let cfg = config_file("replay.toml", EXAMPLE);
    let emu = Proc::emu(&["--lockstep"]);
    let (dir, log) = finlog("finlog-replay", &[]);
    let mut syncs = SocketBus::open(IFACE, &[codec::id::SYNC]).unwrap();
    // runs until the test stops it
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");
    log.expect_line("attached");
    let o = finctl(&["set", "--link", "3", "--ks", "30000"]);
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{out}");
    assert!(out.contains("generation 1"), "{out}");
    let from: u64 = out
        .split("from cycle ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no first cycle in {out:?}"));
    wait_cycle(&mut syncs, (from + 800) as u16);
    let n = stop_daemon(d);
    log.signal(libc::SIGTERM);
    let line = log.expect_line("stopped:");
    log.wait_success();
    emu.stop();
    assert!(
        line.contains(&format!("{n} samples")) && line.contains(" 0 missed"),
        "{line}"
    );

    let files = log_files(&dir);
    let (code, text) = replay(&[], &files);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains(&format!(
            "bit-identical: every valve command and enable of the {n} compared"
        )),
        "{text}"
    );
    assert!(
        text.contains(&format!("generation 1 from cycle {from}")),
        "{text}"
    );
    assert!(!text.contains("note:"), "{text}");

    // the spring on the linear controller instead: the differences, exit status 1
    let plot = dir.join("linear.png");
    let (code, text) = replay(
        &["--controller", "linear", "--plot", plot.to_str().unwrap()],
        &files,
    );
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("the commands differ: first at cycle"),
        "{text}"
    );
    assert!(text.contains("on link 3"), "{text}");
    assert!(std::fs::metadata(&plot).unwrap().len() > 10_000);
}
