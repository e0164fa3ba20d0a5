//! The whole system on vcan0: `finsim can --lockstep`, `finforced`, `finlog --rotate-mb 1` and
//! `finctl` as processes. Commands from finctl apply (status and the log show them from the
//! cycle the reply names), rejected ones change nothing and exit 1 with the daemon's reason,
//! another user can command nothing, and the rotated MCAP files hold the run's cycles in order,
//! every one there or counted as missed.

use std::process::Output;

use serde_json::Value;

use super::daemon::{config_file, daemon, finctl, finlog, lockstep_pair, log_files, still};
use super::{as_nobody, number_before, vcan, Proc};

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

pub(super) fn ok(args: &[&str]) -> String {
    let o = finctl(args);
    assert!(o.status.success(), "finctl {args:?}: {}", text(&o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A rejected command: exit 1, the daemon's reason on stderr.
fn refused(args: &[&str], reason: &str) {
    let o = finctl(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "finctl {args:?}: {}", text(&o));
    assert!(
        err.contains("rejected by finforced") && err.contains(reason),
        "finctl {args:?}: {err}"
    );
    assert!(err.contains("nothing changed"), "{err}");
}

fn status() -> Value {
    serde_json::from_str(&ok(&["status", "--json"])).unwrap()
}

/// N of the daemon's "stopped after N cycles".
fn stopped_after(log: &[String]) -> u64 {
    let l = log
        .iter()
        .find(|l| l.contains("stopped after"))
        .expect("stop line");
    let i = l.find("stopped after ").unwrap() + "stopped after ".len();
    l[i..].split_whitespace().next().unwrap().parse().unwrap()
}

/// "from cycle N" of an accepted reply.
fn from_cycle(out: &str) -> u64 {
    let i = out.find("from cycle ").expect(out) + "from cycle ".len();
    out[i..].split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn finctl_commands_apply_over_vcan_and_rejections_change_nothing() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("commands.toml", &still());
    let emu = Proc::emu(&["--lockstep"]);
    let (dir, log) = finlog("finlog-commands", &["--rotate-mb", "1"]);
    let d = daemon(&cfg, &["--lockstep"]);
    let mut daemon_log = d.lines_until("READY");

    let out = ok(&["set", "--link", "3", "--ks", "35000", "--x0", "1.0"]);
    assert!(
        out.contains("accepted: configuration generation 1"),
        "{out}"
    );
    assert!(
        out.contains("link 3: spring Ks 35000 N/m, x0 1.00 mm"),
        "{out}"
    );
    let spring_from = from_cycle(&out);
    let s = status();
    assert_eq!(s["generation"], 1);
    assert_eq!(s["links"][2]["setpoint"]["ks_n_per_m"], 35000.0);
    assert_eq!(s["links"][2]["setpoint"]["x0_m"], 1e-3);

    refused(&["set", "--link", "3", "--ks", "5e6"], "link 3: ks_n_per_m");
    refused(&["set", "--link", "5", "--ks", "1"], "unknown link 5");
    refused(&["set", "--link", "3", "--x0", "-12"], "link 3: x0_amp_mm");
    refused(&["swim", "--amp-deg", "40,6,0,12"], "swim.amp_deg[0]");
    let s = status();
    assert_eq!(s["generation"], 1, "the rejections changed nothing");
    assert_eq!(s["links"][2]["setpoint"]["ks_n_per_m"], 35000.0);
    assert_eq!(s["links"][0]["setpoint"]["swim_amp_rad"], 0.0);

    let out = ok(&["set", "--link", "2", "--mode", "force", "--force", "-50"]);
    assert!(
        out.contains("generation 2") && out.contains("force -50.0 N"),
        "{out}"
    );
    let s = status();
    assert_eq!(s["links"][1]["mode_name"], "force");
    let out = ok(&["swim", "--freq", "0.5"]);
    assert!(out.contains("generation 3"), "{out}");
    assert_eq!(status()["swim_freq_hz"], 0.5);

    // another user can command nothing
    if unsafe { libc::geteuid() } == 0 {
        let o = as_nobody(
            env!("CARGO_BIN_EXE_finctl"),
            &["set", "--link", "3", "--ks", "1000"],
        );
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(
            text(&o).contains("finforced runs as another user"),
            "{}",
            text(&o)
        );
        assert_eq!(status()["links"][2]["setpoint"]["ks_n_per_m"], 35000.0);
    }

    // the confirmation's bound raised from 100 ms: the emulated VM can stall that long
    let out = ok(&["estop", "--confirm-ms", "5000"]);
    assert!(
        out.contains("E-STOP latched") && out.contains("every valve neutral"),
        "{out}"
    );
    let s = status();
    assert_eq!(
        (s["state_name"].as_str(), s["estop"].as_u64()),
        (Some("e-stop"), Some(1))
    );
    assert!(s["links"].as_array().unwrap().iter().all(|l| l["u"] == 0.0));
    let out = ok(&["reset"]);
    assert!(out.contains("links are healthy"), "{out}");
    assert_eq!(status()["estop"], 0);

    // log enough cycles to rotate a few times, then stop everything (polled with pauses: a
    // tight loop of finctl processes takes the VM's CPU from finlog)
    status_until("3000 cycles past the spring change", |s| {
        s["cycle"].as_u64().unwrap() >= spring_from + 3000
    });
    d.signal(libc::SIGTERM);
    daemon_log.extend(d.lines_until("stopped after"));
    d.wait_success();
    let rejected = daemon_log.iter().filter(|l| l.contains("REJECTED")).count();
    assert_eq!(rejected, 4, "{daemon_log:#?}");
    let decisions = |l: &&String| l.contains("REJECTED") || l.contains(": accepted, generation");
    for l in daemon_log.iter().filter(decisions) {
        assert!(l.contains(" from finctl (pid "), "{l}");
    }
    log.signal(libc::SIGTERM);
    let line = log.expect_line("stopped:");
    log.wait_success();
    emu.stop();
    let files = log_files(&dir);
    assert!(files.len() >= 2, "rotated at 1 MB: {files:?}");
    // (cycle, link 3's Ks) of every logged state: a lock-step run has tens of thousands of
    // them, too many to hold as JSON in the VM's memory
    let mut msgs: Vec<(u64, f64)> = vec![];
    let mut audits = vec![];
    for f in &files {
        let report = finforce::logger::mcap::scan(f, |m| {
            msgs.push((
                m["cycle"].as_u64().unwrap(),
                m["links"][2]["setpoint"]["ks_n_per_m"].as_f64().unwrap(),
            ));
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
        audits.extend(report.audits);
    }
    // every command the daemon decided on is in the files once, with its sender
    let decided = daemon_log.iter().filter(decisions).count();
    assert_eq!(audits.len(), decided, "{audits:#?}");
    assert_eq!(audits.len(), 9, "{audits:#?}");
    for a in &audits {
        assert_eq!(a["from"]["program"], "finctl", "{a}");
        assert!(a["from"]["remote_user"].is_null(), "{a}");
    }
    let refused_ks = audits
        .iter()
        .filter(|a| a["accepted"] == false && a["reason"].as_str().unwrap().contains("ks_n_per_m"));
    assert_eq!(refused_ks.count(), 1, "{audits:#?}");
    // the run's cycles in order across the rotated files, from the first to the daemon's
    // last; every one there or counted as missed (a lock-step daemon waits for a logger that
    // trails, `src/ipc/progress.rs`, so none are expected; one given up after the daemon's
    // --logger-wait-s would count them).
    let cycles: Vec<u64> = msgs.iter().map(|m| m.0).collect();
    assert_eq!(cycles[0], 0);
    assert!(cycles.windows(2).all(|w| w[0] < w[1]), "in order");
    let ran = stopped_after(&daemon_log);
    assert_eq!(
        *cycles.last().unwrap(),
        ran - 1,
        "the daemon's last cycle logged"
    );
    let gaps: u64 = cycles.windows(2).map(|w| w[1] - w[0] - 1).sum();
    assert!(
        line.contains(&format!(" {gaps} missed cycles")),
        "{gaps} missing from the files: {line}"
    );
    assert_eq!(cycles.len() as u64 + gaps, ran);
    // and the spring change from exactly the cycle the reply named
    for &(k, ks) in &msgs {
        let want = if k >= spring_from { 35000.0 } else { 20000.0 };
        assert_eq!(ks, want, "cycle {k}");
    }
}

/// A child killed when the test ends, passed or not (it holds the state service open).
struct Killed(std::process::Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Wait (bounded) until `finctl status --json` satisfies `ok`.
pub(super) fn status_until(what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let end = std::time::Instant::now() + super::WAIT;
    loop {
        let s = status();
        if ok(&s) {
            return s;
        }
        assert!(std::time::Instant::now() < end, "never: {what}: {s}");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

#[test]
fn finctl_attach_on_a_terminal_e_stops_and_resets_by_key_and_prints_status_without_one() {
    use std::io::{Read, Write};
    use std::process::{Command, Stdio};
    let Some(_bus) = vcan() else { return };
    let (emu, d, _cfg) = lockstep_pair("attach.toml");
    // no terminal: status blocks
    let o = finctl(&["attach", "--duration", "1.5", "--interval", "0.5"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        out.matches("finforced: running at cycle").count() >= 2,
        "{out}"
    );
    assert!(
        out.contains("event cycle") && out.contains("attached: running"),
        "{out}"
    );
    assert!(out.contains("samples") && out.contains("missed 0"), "{out}");
    // a terminal (util-linux `script` gives it a pty): keys e, r, q
    let cmd = format!(
        "stty cols 140 rows 40; {} attach --duration 60",
        env!("CARGO_BIN_EXE_finctl")
    );
    let mut tui = Command::new("script")
        .args(["-qec", &cmd, "/dev/null"])
        .env("TERM", "xterm")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("script (util-linux)");
    let mut screen = tui.stdout.take().unwrap();
    let mut keys = tui.stdin.take().unwrap();
    let mut tui = Killed(tui);
    let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = screen.read(&mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    let mut seen = Vec::new();
    let end = std::time::Instant::now() + super::WAIT;
    while !String::from_utf8_lossy(&seen).contains("reset") {
        let tail = String::from_utf8_lossy(&seen[seen.len().saturating_sub(2000)..]).into_owned();
        assert!(std::time::Instant::now() < end, "no screen: {tail:?}");
        if let Ok(b) = rx.recv_timeout(std::time::Duration::from_millis(100)) {
            seen.extend(b);
        }
    }
    keys.write_all(b"e").unwrap();
    keys.flush().unwrap();
    status_until("e-stop by key", |s| s["estop"] == 1);
    keys.write_all(b"r").unwrap();
    keys.flush().unwrap();
    status_until("reset by key", |s| s["estop"] == 0);
    keys.write_all(b"q").unwrap();
    keys.flush().unwrap();
    let st = tui.0.wait().unwrap();
    assert!(st.success(), "finctl attach under script: {st}");
    while let Ok(b) = rx.recv_timeout(std::time::Duration::from_millis(500)) {
        seen.extend(b);
    }
    let screen = String::from_utf8_lossy(&seen);
    assert!(screen.contains("accepted"), "the key's answer on screen");
    assert!(screen.contains("\x1b[?1049l"), "the terminal is restored");
    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
    d.wait_success();
    emu.stop();
}

#[test]
fn the_demo_runs_tunes_logs_and_stops_cleanly() {
    let Some(_bus) = vcan() else { return };
    let o = std::process::Command::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tools/demo-run"))
        .args(["--duration", "3", "--lockstep"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    for want in [
        "finforced READY",
        "accepted: configuration generation 2",
        "link 3: spring Ks 60000 N/m",
        "finforced: running at cycle",
        "last valve commands neutral",
        "the log is in target/demo/",
    ] {
        assert!(out.contains(want), "{want:?} not in:\n{out}");
    }
    let i = out.find("the log is in ").unwrap() + "the log is in ".len();
    let dir = out[i..].split_whitespace().next().unwrap();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let files = log_files(&dir);
    let mcap: Vec<_> = files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "mcap"))
        .collect();
    assert_eq!(mcap.len(), 1, "{files:?}");
    // sample by sample: the demo's seconds at 400 Hz are too many states to hold as JSON in
    // the VM's memory
    let (mut last_generation, mut first, mut last, mut gaps) = (None, None, 0, 0);
    let r = finforce::logger::mcap::scan(mcap[0], |m| {
        last_generation = m["generation"].as_u64();
        let k = m["cycle"].as_u64().unwrap();
        if first.is_some() {
            assert!(k > last, "cycle {k} after {last}: in order");
            gaps += k - last - 1;
        } else {
            first = Some(k);
        }
        last = k;
        std::ops::ControlFlow::Continue(())
    })
    .unwrap();
    assert!(r.samples > 100 && r.damage.is_none(), "{r:?}");
    assert_eq!(last_generation, Some(2));
    // every cycle the daemon ran is in the file or counted as missed, from its first to its
    // last (neutral) one (in lock-step the daemon waits for a logger that trails,
    // `src/ipc/progress.rs`; that nothing is missed at the daemon's real pace is the
    // benchmarks' and the soak's, docs/bench.md)
    let ran = number_before(&out, "stopped after ", " cycles");
    let finlog_line = out
        .lines()
        .find(|l| l.starts_with("demo: stopped: "))
        .unwrap_or_else(|| panic!("finlog's stop line in {out}"));
    let logged = number_before(finlog_line, "demo: stopped: ", " samples");
    let missed = number_before(finlog_line, "), ", " missed cycles");
    assert_eq!((first, last), (Some(0), ran - 1), "{out}");
    assert_eq!((r.samples as u64, gaps), (logged, missed), "{out}");
}

#[test]
fn iceoryx2_files_left_by_root_are_named_as_such_when_no_daemon_runs() {
    let Some(_bus) = vcan() else { return };
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: not checked");
        return;
    }
    // root asks once with no daemon running: iceoryx2's directories are now root's
    let o = finctl(&["status"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("no finforced is running"), "{}", text(&o));
    let o = as_nobody(env!("CARGO_BIN_EXE_finctl"), &["status"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains("belongs to uid 0 and no finforced runs as that user")
            && t.contains("sudo rm -rf /run/finforce/nodes"),
        "{t}"
    );
    assert!(!t.contains("finforced runs as another user"), "{t}");
}

/// Every client slot of `finforce/command` and every view slot taken: `finctl estop` still
/// gets through (by SIGUSR1, and says so; it cannot confirm without a view, and says that
/// too), and the daemon latches it.
#[test]
fn an_e_stop_gets_through_with_every_command_and_view_slot_taken() {
    use finforce::ipc::command_service::{CommandClient, MAX_CLIENTS};
    use finforce::ipc::{Feed, StateSubscriber, MAX_SUBSCRIBERS};
    let Some(_bus) = vcan() else { return };
    let (_emu, d, _cfg) = lockstep_pair("estop-full.toml");
    let clients: Vec<CommandClient> = (0..=MAX_CLIENTS)
        .map_while(|i| CommandClient::open(&format!("filler-command-{i}")).ok())
        .collect();
    assert_eq!(clients.len(), MAX_CLIENTS);
    let views: Vec<StateSubscriber> = (0..=MAX_SUBSCRIBERS)
        .map_while(|i| StateSubscriber::open(&format!("filler-view-{i}"), Feed::View).ok())
        .collect();
    assert!(StateSubscriber::open("one-view-more", Feed::View).is_err());
    let o = finctl(&["estop", "--timeout", "20"]);
    let t = text(&o);
    assert!(t.contains("e-stop sent as SIGUSR1 to finforced"), "{t}");
    assert!(t.contains("no state can confirm it"), "{t}");
    assert_eq!(o.status.code(), Some(2), "{t}");
    d.expect_line("SIGUSR1: E-STOP");
    drop(views);
    drop(clients);
    status_until("the e-stop latched", |s| s["estop"] == 1);
    // with a slot free, the ordinary way, confirmed
    let out = ok(&["estop", "--timeout", "20", "--confirm-ms", "10000"]);
    assert!(out.contains("E-STOP latched (accepted at cycle"), "{out}");
    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
}
