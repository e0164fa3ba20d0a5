//! The faults of the matrix, each a function that runs it on a fresh [`Rig`] and measures its
//! row. Emulator faults start at 2 s of emulator time (cycle 800) and are over by cycle 900;
//! the others are injected once the daemon is past cycle 800.

use std::process::Command as Cmd;
use std::time::{Duration, Instant};

use finforce::daemon::command::{Command, LinkChange};

use crate::record::{self, first_fault, first_log, first_wire, Seen, WireCycle, WireRun};
use crate::rig::{work_dir, Outcome, Reset, Rig, FINLOG};
use crate::{clean, cycles, Row};

pub type Scenario = (&'static str, fn() -> Row);

pub const ALL: &[Scenario] = &[
    ("drop", drop_burst),
    ("bad-crc", bad_crc),
    ("frozen-counter", frozen_counter),
    ("stuck", stuck),
    ("out-of-range", out_of_range),
    ("silence", silence),
    ("hpu-loss", hpu_loss),
    ("delay", delay),
    ("bus-down", bus_down),
    ("valve-driver-silent", valve_driver_silent),
    ("valve-watchdog", valve_watchdog),
    ("non-finite", non_finite),
    ("finlog-killed", finlog_killed),
    ("command-flood", command_flood),
    ("sigkill", sigkill),
    ("sigterm", sigterm),
    ("bad-reload", bad_reload),
    ("disk-full", disk_full),
    ("viewer-command", crate::attacks::viewer_command),
    ("rogue-estop", crate::attacks::rogue_estop),
    ("replayed-command", crate::attacks::replayed_command),
    ("foreign-origin", crate::attacks::foreign_origin),
];

const LINK3: &[usize] = &[2];
pub(crate) const ALL_LINKS: &[usize] = &[0, 1, 2, 3];

/// The first cycle from 700 on where `f(cycle, previous cycle)` holds on the wire.
fn evidence(run: &WireRun, f: impl Fn(&WireCycle, &WireCycle) -> bool) -> Option<u64> {
    run.range(700..)
        .find(|(k, c)| run.get(&(**k - 1)).is_some_and(|p| f(c, p)))
        .map(|(&k, _)| k)
}

fn sensor(c: &WireCycle, n: usize) -> Seen {
    c.sensor[n]
}

fn alive(s: Seen) -> Option<u8> {
    match s {
        Seen::Good { alive, .. } => Some(alive),
        _ => None,
    }
}

fn readings(s: Seen) -> Option<(f64, f64)> {
    match s {
        Seen::Good { a, b, .. } => Some((a, b)),
        _ => None,
    }
}

/// Log column: lost cycles (finlog's count).
pub(crate) fn log_col(o: &Outcome) -> String {
    let missed = o
        .finlog_missed()
        .map_or_else(|| "?".into(), |m| m.to_string());
    format!("{} lost ({missed} missed)", o.log_lost())
}

/// Daemon column: it ran on and stopped cleanly on SIGTERM.
pub(crate) fn daemon_col(o: &Outcome) -> String {
    match o.cycles {
        Some(n) => format!("ran on; SIGTERM: exit 0 after {n} cycles"),
        None => "did not stop cleanly".into(),
    }
}

/// Code column: the fault code and the daemon's line for it.
fn code_col(code: Option<&str>, o: &Outcome) -> String {
    let line = o
        .line("FAULT")
        .map(|l| format!(" (`{l}`)"))
        .unwrap_or_default();
    format!("{}{line}", code.unwrap_or("none latched"))
}

/// A reset after the fault, and what it did.
fn reset_col(o: &Outcome, links: &[usize], r: &Reset) -> String {
    if !r.healthy {
        return format!("`finctl reset`: {}", r.said);
    }
    let back = first_wire(o.last_run(), r.cycle, |c| {
        links.iter().all(|&n| c.enable[n])
    });
    format!(
        "`finctl reset`: `{}`; driving again after {} cycles",
        r.said,
        cycles(Some(r.cycle), back, "never")
    )
}

/// An emulator `--fault`: run to cycle 1300, reset (retried while refused, when
/// `recoverable`), 400 cycles more.
fn emu_fault(
    fault: &str,
    flag: &str,
    links: &[usize],
    recoverable: bool,
    ev: impl Fn(&WireRun) -> Option<u64>,
) -> Row {
    let mut rig = Rig::start(fault, &["--fault", flag], None);
    rig.at(1300);
    let reply = rig.reset(recoverable);
    rig.at(reply.cycle.max(rig.seen) + 400);
    let o = rig.finish();
    let run = o.last_run();
    let e = ev(run);
    let det = e.and_then(|e| first_fault(&o.log, links, e));
    // before the reset: the daemon's final cycle is neutral whatever happened
    let neutral = e
        .and_then(|e| first_wire(run, e, |c| c.neutral(links)))
        .filter(|&k| k < reply.cycle);
    Row {
        fault: fault.into(),
        how: format!("`finsim can --fault {flag}`; evidence at cycle {}", opt(e)),
        detected: cycles(e, det.as_ref().map(|d| d.0), "not detected"),
        neutral: cycles(e, neutral, "not neutral (no fault)"),
        code: code_col(det.as_ref().map(|d| d.1.as_str()), &o),
        recovery: reset_col(&o, links, &reply),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

fn opt(k: Option<u64>) -> String {
    k.map_or_else(|| "none".into(), |k| k.to_string())
}

fn drop_burst() -> Row {
    emu_fault(
        "drop (burst)",
        "drop:link=3,at=2.0,count=3",
        LINK3,
        true,
        |r| evidence(r, |c, _| sensor(c, 2) == Seen::Missing),
    )
}

fn bad_crc() -> Row {
    emu_fault(
        "bad-crc",
        "bad-crc:link=3,at=2.0,for=0.05",
        LINK3,
        true,
        |r| evidence(r, |c, _| sensor(c, 2) == Seen::Bad),
    )
}

fn frozen_counter() -> Row {
    emu_fault(
        "frozen-counter",
        "frozen-counter:link=3,at=2.0,for=0.25",
        LINK3,
        true,
        |r| {
            evidence(r, |c, p| {
                alive(sensor(c, 2)).is_some() && alive(sensor(c, 2)) == alive(sensor(p, 2))
            })
        },
    )
}

fn stuck() -> Row {
    emu_fault("stuck", "stuck:link=3,at=2.0,for=0.25", LINK3, true, |r| {
        evidence(r, |c, p| {
            readings(sensor(c, 2)).is_some() && readings(sensor(c, 2)) == readings(sensor(p, 2))
        })
    })
}

fn out_of_range() -> Row {
    emu_fault(
        "out-of-range",
        "out-of-range:link=3,at=2.0,for=0.05",
        LINK3,
        true,
        |r| evidence(r, |c, _| sensor(c, 2) == Seen::Bad),
    )
}

fn silence() -> Row {
    emu_fault("silence", "silence:at=2.0,for=0.01", ALL_LINKS, true, |r| {
        evidence(r, |c, _| c.sensor.iter().all(|s| *s == Seen::Missing))
    })
}

fn hpu_loss() -> Row {
    emu_fault(
        "hpu-loss",
        "hpu-loss:at=2.0,to-mpa=1,tau=0.05",
        ALL_LINKS,
        false,
        |r| {
            let supply = |c: &WireCycle| readings(c.hpu).map(|(p, _)| p);
            let p0 = r.get(&700).and_then(supply)?;
            evidence(r, |c, _| supply(c).is_some_and(|p| p < 0.98 * p0))
        },
    )
}

fn delay() -> Row {
    let mut row = emu_fault(
        "delay",
        "delay:link=3,ms=3,at=2.0,for=0.25",
        LINK3,
        true,
        |_| Some(800),
    );
    row.how += " (the fault's start: a late frame looks like any other on the wire)";
    row.detected += "; lock-step has no receive deadline, so nothing is late here: on the wall \
                     clock a frame past `receive_deadline_us` is `sensor-late` (unit test \
                     `daemon::inputs::tests::a_frame_past_the_receive_deadline_is_late`, the \
                     same 3 ms delay)";
    row
}

fn ip(args: &[&str]) -> bool {
    Cmd::new("ip")
        .args(args)
        .status()
        .is_ok_and(|s| s.success())
}

fn bus_down() -> Row {
    let mut rig = Rig::start("bus-down", &[], None);
    rig.at(800);
    let downed = ip(&["link", "set", "vcan0", "down"]);
    // the injected fault: one second without a bus
    std::thread::sleep(Duration::from_secs(1));
    ip(&["link", "set", "vcan0", "up"]);
    rig.daemon().expect_line("CAN bus back");
    let reply = rig.reset(true);
    rig.reopen_syncs();
    rig.at(reply.cycle + 400);
    let o = rig.finish();
    let e = first_log(&o.log, 0, |c| c.bus_errors > 0);
    let det = e.and_then(|e| first_fault(&o.log, ALL_LINKS, e));
    let neutral = e.and_then(|e| first_wire(o.last_run(), e, |c| c.neutral(ALL_LINKS)));
    Row {
        fault: "bus down".into(),
        how: format!(
            "`ip link set vcan0 down`, 1 s, `up`{}; evidence (first bus error) at cycle {}",
            if downed { "" } else { " (REFUSED: not root?)" },
            opt(e)
        ),
        detected: cycles(e, det.as_ref().map(|d| d.0), "not detected"),
        neutral: format!(
            "{} (no frame leaves while the interface is down: the first one after it)",
            cycles(e, neutral, "never")
        ),
        code: format!(
            "{}; `{}`",
            det.as_ref().map_or("none latched", |d| d.1.as_str()),
            o.line("CAN bus failing")
                .unwrap_or_else(|| "no bus line".into())
        ),
        recovery: reset_col(&o, ALL_LINKS, &reply),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

fn valve_driver_silent() -> Row {
    emu_fault(
        "valve driver silent",
        "drop:frame=valve-status,at=2.0,count=4",
        ALL_LINKS,
        true,
        |r| evidence(r, |c, _| !c.valve_status),
    )
}

fn tc(args: &str) -> bool {
    Cmd::new("tc")
        .args(args.split(' '))
        .status()
        .is_ok_and(|s| s.success())
}

fn valve_watchdog() -> Row {
    for m in ["sch_ingress", "cls_basic", "em_canid", "act_gact"] {
        let _ = Cmd::new("modprobe").arg(m).status();
    }
    let mut rig = Rig::start("valve-watchdog", &[], None);
    rig.at(800);
    // on ingress: vcan delivers a frame to the other sockets through the receive path (the
    // CAN core's loopback), so a filter there is a receiver that never gets the commands
    let filtered = tc("qdisc add dev vcan0 ingress")
        && tc("filter add dev vcan0 parent ffff: protocol can basic match canid(sff 0x0A0 sff 0x0A1) action drop");
    if filtered {
        rig.daemon().expect_line("FAULT");
    }
    tc("qdisc del dev vcan0 ingress");
    let reply = rig.reset(true);
    rig.at(reply.cycle.max(rig.seen) + 400);
    let o = rig.finish();
    let run = o.last_run();
    let e = run
        .range(700..)
        .find(|(_, c)| !c.valve_cmd)
        .map(|(&k, _)| k);
    let tripped = e.and_then(|e| first_wire(run, e, |c| c.wd_tripped));
    let det = e.and_then(|e| first_fault(&o.log, ALL_LINKS, e));
    let neutral = e.and_then(|e| first_wire(run, e, |c| c.neutral(ALL_LINKS)));
    Row {
        fault: "valve watchdog".into(),
        how: format!(
            "the daemon's `VALVE_CMD_*` dropped by a tc ingress filter on vcan0{} (sent, never \
             received) until the daemon faults; evidence (first cycle without them) at cycle {}",
            if filtered {
                ""
            } else {
                " (REFUSED: no tc/em_canid)"
            },
            opt(e)
        ),
        detected: cycles(e, det.as_ref().map(|d| d.0), "not detected"),
        neutral: format!(
            "driver: {} (its watchdog, `VALVE_STATUS` wd_tripped); daemon: {} (its first \
             frame through once the filter is gone)",
            cycles(e, tripped, "never"),
            cycles(e, neutral, "never")
        ),
        code: code_col(det.as_ref().map(|d| d.1.as_str()), &o),
        recovery: reset_col(&o, ALL_LINKS, &reply),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

fn non_finite() -> Row {
    let mut rig = Rig::start("non-finite", &[], None);
    rig.at(800);
    let set = |change: LinkChange| rig.command(&Command::SetLink { link: 2, change });
    let ks = set(LinkChange {
        ks_n_per_m: Some(f64::NAN),
        ..Default::default()
    });
    let x0 = set(LinkChange {
        x0_mm: Some(f64::INFINITY),
        ..Default::default()
    });
    let good = std::fs::read_to_string(&rig.cfg).unwrap();
    std::fs::write(
        &rig.cfg,
        good.replace("ks_n_per_m = 20000.0", "ks_n_per_m = nan"),
    )
    .unwrap();
    rig.daemon().signal(libc::SIGHUP);
    let reload = clean(&rig.daemon().expect_line("SIGHUP: configuration"));
    rig.at(rig.seen + 400);
    let o = rig.finish();
    let faults = first_fault(&o.log, ALL_LINKS, 0);
    let generations = o.log.values().map(|c| c.generation).max().unwrap_or(0);
    let refused = !ks.is_accepted() && !x0.is_accepted() && reload.contains("REJECTED");
    Row {
        fault: "non-finite value".into(),
        how: "`ks_n_per_m = NaN` and `x0_mm = inf` sent raw to `finforce/command` (past finctl's \
              parser); a config file with `ks_n_per_m = nan` reloaded (SIGHUP)"
            .into(),
        detected: format!(
            "refused before any cycle{}: `{}`; `{}`; `{reload}`",
            if refused { "" } else { " (NOT ALL REFUSED)" },
            ks.reason(),
            x0.reason()
        ),
        neutral: "not needed: nothing reached the loop".into(),
        code: format!(
            "{} (configuration generation stayed {generations}); a non-finite number inside the \
             loop is `non-finite`, neutral the same cycle (unit tests \
             `a_non_finite_computation_faults_its_link_at_once`, \
             `a_non_finite_number_neutralises_the_command_and_the_link_restarts_clean`)",
            faults.map_or("none latched".into(), |f| f.1)
        ),
        recovery: "none needed".into(),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

fn spawn_finlog(rig: &Rig) -> crate::procs::Proc {
    crate::procs::Proc::spawn(
        FINLOG,
        &["--out", rig.dir.to_str().unwrap(), "--rotate-mb", "1"],
        "subscribed",
    )
}

fn finlog_killed() -> Row {
    let mut rig = Rig::start("finlog-killed", &[], None);
    rig.at(800);
    let log = rig.log.take().unwrap();
    log.signal(libc::SIGKILL);
    let _ = log.wait();
    let killed = rig.seen;
    rig.at(killed + 400);
    rig.log = Some(spawn_finlog(&rig));
    rig.log.as_ref().unwrap().expect_line("attached");
    rig.at(rig.seen + 400);
    let o = rig.finish();
    let faults = first_fault(&o.log, ALL_LINKS, 0);
    // the first logged cycle after the gap, and the last one before it (the killed file's)
    let resumed = o
        .log
        .range(killed.saturating_sub(400)..)
        .find(|(k, _)| !o.log.contains_key(&(**k - 1)))
        .map(|(&k, _)| k);
    let readable = resumed.and_then(|r| o.log.range(..r).next_back().map(|(&k, _)| k));
    Row {
        fault: "finlog killed".into(),
        how: format!(
            "SIGKILL to finlog once past cycle {killed}, a new finlog started 400 cycles later"
        ),
        detected: "not a fault of the loop: the publisher never waits for a subscriber".into(),
        neutral: "not needed".into(),
        code: faults.map_or("none latched".into(), |f| f.1),
        recovery: format!(
            "restart finlog: it attaches again and logs from cycle {}; the killed file is \
             readable up to cycle {} (its last whole chunk)",
            opt(resumed),
            opt(readable)
        ),
        log: format!("{} (the cycles while no logger ran)", log_col(&o)),
        daemon: daemon_col(&o),
    }
}

fn command_flood() -> Row {
    let mut rig = Rig::start("command-flood", &[], None);
    rig.at(800);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flooders: Vec<_> = (0..4)
        .map(|i| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let c = finforce::ipc::command_service::CommandClient::open(&format!("flood{i}"))
                    .expect("client");
                let (mut ok, mut refused, mut failed) = (0u64, 0u64, 0u64);
                let mut k = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    k += 1;
                    let cmd = Command::SetLink {
                        link: 2,
                        change: LinkChange {
                            ks_n_per_m: Some(20_000.0 + (k % 2) as f64 * 500.0),
                            ..Default::default()
                        },
                    };
                    match c.call(&cmd, Duration::from_secs(2)) {
                        Ok(r) if r.is_accepted() => ok += 1,
                        Ok(_) => refused += 1,
                        Err(_) => failed += 1,
                    }
                }
                (ok, refused, failed)
            })
        })
        .collect();
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(1));
    let estop = rig.command(&Command::EStop);
    std::thread::sleep(Duration::from_secs(1));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (mut ok, mut refused, mut failed) = (0, 0, 0);
    for f in flooders {
        let (a, b, c) = f.join().unwrap();
        (ok, refused, failed) = (ok + a, refused + b, failed + c);
    }
    let secs = t0.elapsed().as_secs_f64();
    let reply = rig.reset(true);
    rig.at(reply.cycle.max(rig.seen) + 400);
    let o = rig.finish();
    let e = estop.is_accepted().then_some(estop.cycle);
    let latched = e.and_then(|e| first_log(&o.log, e, |c| c.estop));
    let neutral = e.and_then(|e| first_wire(o.last_run(), e, |c| c.neutral(ALL_LINKS)));
    let faults = first_fault(&o.log, ALL_LINKS, 0);
    Row {
        fault: "finctl flooding the command service".into(),
        how: format!(
            "4 clients sending `set --link 3 --ks` back to back for {secs:.1} s: {ok} accepted, \
             {refused} refused, {failed} unanswered; an e-stop sent in the middle"
        ),
        detected: format!(
            "e-stop: {} (accepted for cycle {})",
            cycles(e, latched, "never latched"),
            opt(e)
        ),
        neutral: format!("e-stop: {}", cycles(e, neutral, "never")),
        code: format!(
            "e-stop latched; link faults: {}",
            faults.map_or("none".into(), |f| f.1)
        ),
        recovery: reset_col(&o, ALL_LINKS, &reply),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

fn sigkill() -> Row {
    let mut rig = Rig::start("sigkill", &[], None);
    rig.at(800);
    let d = rig.d.take().unwrap();
    d.signal(libc::SIGKILL);
    let _ = d.wait();
    let ready = rig.start_daemon();
    rig.reopen_syncs();
    rig.at(800);
    let o = rig.finish();
    let first = o.wire.first();
    let killed_at = first.and_then(|r| r.keys().next_back().copied());
    let last_neutral = first
        .and_then(|r| r.values().next_back())
        .is_some_and(|c| c.neutral(ALL_LINKS));
    let restarted = o.wire.get(1).and_then(|r| r.values().find(|c| c.valve_cmd));
    let max_u = restarted.map(|c| c.spool.iter().fold(0.0f64, |m, u| m.max(u.abs())));
    Row {
        fault: "daemon SIGKILL".into(),
        how: format!(
            "SIGKILL once past cycle 800 (its last cycle on the wire: {}); the unit has \
             `Restart={}`, so nothing restarts it: restarted here by hand, as `systemctl start \
             finforced` does",
            opt(killed_at),
            unit_restart()
        ),
        detected: "the valve driver's watchdog (the valve-watchdog row: no command for 8 \
                   periods, 20 ms on the wall clock); in lock-step the emulator's time stops \
                   with the daemon's SYNCs"
            .into(),
        neutral: format!(
            "the killed daemon's last frame neutral: {last_neutral}; the restarted daemon's \
             first valve frame: largest spool command {}",
            max_u.map_or("none".into(), |u| format!("{u:.4}"))
        ),
        code: "none (no process left to publish one)".into(),
        recovery: format!(
            "restart: READY after {:.2} s; {} daemon run(s) on the wire",
            ready.as_secs_f64(),
            o.wire.len()
        ),
        log: format!("{}; finlog: `{}`", log_col(&o), o.finlog),
        daemon: daemon_col(&o),
    }
}

/// The daemon unit's `Restart=` setting.
fn unit_restart() -> String {
    include_str!("../../systemd/finforced.service")
        .lines()
        .find_map(|l| l.strip_prefix("Restart="))
        .unwrap_or("(none: systemd's default, no)")
        .trim()
        .to_string()
}

fn sigterm() -> Row {
    let mut rig = Rig::start("sigterm", &[], None);
    let at = rig.at(800);
    let d = rig.d.take().unwrap();
    d.signal(libc::SIGTERM);
    let line = clean(&d.expect_line("stopped after"));
    let status = d.wait();
    let o = rig.finish();
    let run = o.last_run();
    let last = run.iter().next_back();
    let neutral = last.is_some_and(|(_, c)| c.neutral(ALL_LINKS));
    let stopping = last
        .and_then(|(_, c)| c.heartbeat)
        .is_some_and(|h| h.state == finforce::can::codec::DaemonState::Stopping);
    let n = last.map(|(&k, _)| k + 1).unwrap_or(0);
    let lost = record::lost(&o.log, o.log.keys().next().copied().unwrap_or(0), n);
    Row {
        fault: "SIGTERM".into(),
        how: format!("SIGTERM once past cycle {at}"),
        detected: format!(
            "within {} cycles (the signal is read between cycles; the harness reads SYNCs \
             behind the daemon, so this is a bound)",
            n.saturating_sub(at)
        ),
        neutral: format!(
            "the last cycle: neutral {neutral}, heartbeat `Stopping` {stopping}; `{line}`"
        ),
        code: "none (a stop, not a fault)".into(),
        recovery: "systemd starts it again on `systemctl start`".into(),
        log: format!("{lost} lost up to the last cycle ({})", o.finlog),
        daemon: format!(
            "exit {}",
            status.code().map_or("?".into(), |c| c.to_string())
        ),
    }
}

fn bad_reload() -> Row {
    let mut rig = Rig::start("bad-reload", &[], None);
    rig.at(800);
    let good = std::fs::read_to_string(&rig.cfg).unwrap();
    let mut refused = vec![];
    for (old, new) in [
        ("ks_n_per_m = 20000.0", "ks_n_per_m = -20000.0"),
        ("rate_hz = 400.0", "rate_hz = 200.0"),
        ("[safety]", "[safety"),
    ] {
        std::fs::write(&rig.cfg, good.replace(old, new)).unwrap();
        rig.daemon().signal(libc::SIGHUP);
        refused.push(clean(&rig.daemon().expect_line("SIGHUP: configuration")));
    }
    std::fs::write(
        &rig.cfg,
        good.replace("ks_n_per_m = 20000.0", "ks_n_per_m = 30000.0"),
    )
    .unwrap();
    rig.daemon().signal(libc::SIGHUP);
    let accepted = clean(&rig.daemon().expect_line("SIGHUP: configuration"));
    rig.at(rig.seen + 400);
    let o = rig.finish();
    let g1 = first_log(&o.log, 0, |c| c.generation == 1);
    let faults = first_fault(&o.log, ALL_LINKS, 0);
    let all_refused = refused.iter().all(|l| l.contains("REJECTED"));
    Row {
        fault: "bad reload".into(),
        how: "SIGHUP with `ks_n_per_m = -20000`, with `rate_hz = 200` (not changeable live), with \
              broken TOML; then a good file"
            .into(),
        detected: format!(
            "refused before any cycle{}: {}",
            if all_refused {
                ""
            } else {
                " (NOT ALL REFUSED)"
            },
            refused
                .iter()
                .map(|l| format!("`{l}`"))
                .collect::<Vec<_>>()
                .join("; ")
        ),
        neutral: "not needed: the running configuration stays".into(),
        code: faults.map_or("none latched".into(), |f| f.1),
        recovery: format!(
            "the good file: `{accepted}`; generation 1 from cycle {}",
            opt(g1)
        ),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

struct Mounted(std::path::PathBuf);

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = Cmd::new("umount").arg("-l").arg(&self.0).status();
    }
}

fn disk_full() -> Row {
    let root = work_dir().join("disk-tmpfs");
    let _ = Cmd::new("umount").arg("-l").arg(&root).status();
    std::fs::create_dir_all(&root).unwrap();
    let mounted = Cmd::new("mount")
        .args(["-t", "tmpfs", "-o", "size=4m", "tmpfs"])
        .arg(&root)
        .status()
        .is_ok_and(|s| s.success());
    let _m = Mounted(root.clone());
    let filler = root.join("filler");
    if mounted {
        let free = finforce::files::free_bytes(&root).unwrap_or(0);
        std::fs::write(&filler, vec![0u8; free.saturating_sub(600 * 1024) as usize]).unwrap();
    }
    let mut rig = Rig::start("disk-full", &[], Some(&root.join("logs")));
    let log = rig.log.as_ref().unwrap();
    let stopped = clean(&log.expect_line("stopped writing"));
    rig.reopen_syncs();
    let stop_cycle = rig.at(0);
    let _ = std::fs::remove_file(&filler);
    let resumed = clean(&rig.log.as_ref().unwrap().expect_line("logging resumes"));
    rig.at(rig.seen + 400);
    let o = rig.finish();
    let faults = first_fault(&o.log, ALL_LINKS, 0);
    Row {
        fault: "disk full".into(),
        how: format!(
            "finlog on a 4 MB tmpfs{} filled to 600 kB free; the filler removed once finlog \
             stopped (about cycle {stop_cycle})",
            if mounted { "" } else { " (REFUSED: mount)" }
        ),
        detected: format!("finlog: `{stopped}`"),
        neutral: "not needed: the loop does not wait for the logger".into(),
        code: faults.map_or("none latched".into(), |f| f.1),
        recovery: format!("automatic: `{resumed}`"),
        log: format!("{}; finlog: `{}`", log_col(&o), o.finlog),
        daemon: daemon_col(&o),
    }
}
