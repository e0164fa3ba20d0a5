//! Supervision over zenoh on loopback (127.0.0.1 only): `finctl bridge` beside a lock-step
//! `finforced` on vcan0, and a remote `finctl --remote` as another machine would run it:
//! list, status and attach as locally; commands refused without credentials, refused for a
//! viewer, accepted for an operator through the daemon's own validation (a bad value gets the
//! daemon's reason), the e-stop for anyone; the bridge killed shows as a lost link in the
//! remote view while the daemon runs on.

use std::io::{BufRead, BufReader};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;

use serde_json::Value;

use super::daemon::{finctl, lockstep_pair};
use super::procs::free_port;
use super::{vcan, Proc, WAIT};

const FINCTL: &str = env!("CARGO_BIN_EXE_finctl");

/// The longest wait for an answer that must come (`--timeout`, s): the VM under software
/// emulation runs the daemon, the emulator, the relay, the bridge and finctl on two slow cores.
/// A bound on an event, never a pace: the answer ends the wait.
const SLOW: &str = "20";

/// A remote e-stop that waits as long for its answer and for the state that shows it.
const ESTOP: [&str; 5] = ["estop", "--timeout", SLOW, "--confirm-ms", "10000"];

/// `finctl --remote ENDPOINT [--vehicle tuna] [--user U, password P] ARGS`.
fn remote(endpoint: &str, user: Option<(&str, &str)>, args: &[&str]) -> Output {
    let mut c = Command::new(FINCTL);
    c.args(["--remote", endpoint]);
    if !args.contains(&"list") {
        c.args(["--vehicle", "tuna"]);
    }
    if let Some((u, p)) = user {
        c.args(["--user", u]).env("FINCTL_PASSWORD", p);
    }
    c.args(args).output().unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn a_remote_finctl_watches_and_commands_through_the_bridge_and_sees_it_go() {
    let Some(_bus) = vcan() else { return };
    let (_emu, d, _cfg) = lockstep_pair("remote.toml");
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("remote");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let users = dir.join("users");
    std::fs::write(&users, "op:op-secret\nviewer:view-secret\n").unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&users, std::fs::Permissions::from_mode(0o600)).unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let bridge = Proc::spawn(
        FINCTL,
        &[
            "bridge",
            "--vehicle",
            "tuna",
            "--listen",
            &endpoint,
            "--commands",
            "--users",
            users.to_str().unwrap(),
            "--operators",
            "op",
        ],
        "bridge for vehicle tuna",
    );
    let op = Some(("op", "op-secret"));
    let viewer = Some(("viewer", "view-secret"));

    // without credentials, or with a wrong password: refused at the connection
    for who in [None, Some(("op", "wrong"))] {
        let o = remote(&endpoint, who, &["status"]);
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        let says = if who.is_some() {
            "refused user op: check the password"
        } else {
            "refused this client"
        };
        assert!(text(&o).contains(says), "{}", text(&o));
    }

    // list and status, as locally
    let o = remote(&endpoint, viewer, &["list"]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("tuna: bridge up, finforced running"), "{out}");
    let o = remote(&endpoint, viewer, &["status", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let s: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(s["cycle"].as_u64().unwrap() > 0);
    assert_eq!(s["links"][2]["mode_name"], "spring");

    // a viewer may not command; an operator's command meets the daemon's validation
    let o = remote(&endpoint, viewer, &["set", "--link", "3", "--ks", "30000"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("no command rights"), "{}", text(&o));
    let o = remote(
        &endpoint,
        op,
        &["set", "--link", "3", "--ks=-5", "--timeout", SLOW],
    );
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("rejected by finforced"), "{}", text(&o));
    // the daemon's log names the operator, and the bridge that forwarded it
    let l = d.expect_line("REJECTED");
    assert!(
        l.contains("from remote user \"op\" via finctl (pid "),
        "{l}"
    );
    let o = remote(
        &endpoint,
        op,
        &["set", "--link", "3", "--ks", "30000", "--timeout", SLOW],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("accepted"), "{}", text(&o));
    // the daemon runs with it (seen locally)
    let o = finctl(&["status", "--json"]);
    let s: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["links"][2]["setpoint"]["ks_n_per_m"], 30000.0);
    // the e-stop works for a viewer too, and the reset for the operator; a viewer that
    // answers "accepted" in the bridge's place, on every key that includes the e-stop's,
    // swallows none: the daemon latches it
    let rogue = super::rogue::viewer(&endpoint, "viewer", "view-secret");
    let held = super::rogue::answer_in_the_bridges_place(&rogue);
    let o = remote(&endpoint, op, &ESTOP);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("E-STOP latched"), "{}", text(&o));
    assert!(!text(&o).contains("swallowed"), "{}", text(&o));
    drop(held);
    drop(rogue);
    let o = remote(&endpoint, op, &["reset", "--timeout", SLOW]);
    assert!(o.status.success(), "{}", text(&o));
    let o = remote(&endpoint, viewer, &ESTOP);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("E-STOP latched"), "{}", text(&o));
    let o = remote(&endpoint, op, &["reset", "--timeout", SLOW]);
    assert!(o.status.success(), "{}", text(&o));

    // a remote attach (no terminal: a block each interval), then the bridge dies
    let mut attach = Command::new(FINCTL)
        .args([
            "--remote",
            &endpoint,
            "--vehicle",
            "tuna",
            "--user",
            "viewer",
        ])
        .env("FINCTL_PASSWORD", "view-secret")
        .args(["attach", "--interval", "0.5"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel();
    let out = attach.stdout.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    // within WAIT in all, however many other lines come
    let until = |what: &str| {
        let end = std::time::Instant::now() + WAIT;
        loop {
            let left = end.saturating_duration_since(std::time::Instant::now());
            let l = rx
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("the remote attach never said {what:?}"));
            if l.contains(what) {
                return l;
            }
        }
    };
    until("finforced: ");
    let cycle_before = finctl_cycle();
    bridge.signal(libc::SIGKILL);
    let lost = until("LINK LOST to vehicle tuna");
    assert!(lost.contains("the vehicle runs on"), "{lost}");
    // the daemon is unaffected
    let cycle_after = finctl_cycle();
    assert!(
        cycle_after > cycle_before,
        "{cycle_before} -> {cycle_after}"
    );
    let _ = attach.kill();
    let _ = attach.wait();
    let o = remote(&endpoint, viewer, &["status"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
}

/// The daemon's cycle, from a local status.
fn finctl_cycle() -> u64 {
    let o = finctl(&["status", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let s: Value = serde_json::from_slice(&o.stdout).unwrap();
    s["cycle"].as_u64().unwrap()
}

#[test]
fn remote_commands_are_off_unless_the_bridge_opens_them_and_need_authentication() {
    let Some(_bus) = vcan() else { return };
    let (_emu, d, _cfg) = lockstep_pair("remote-off.toml");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // --commands without authentication is refused at start
    let o = finctl(&[
        "bridge",
        "--vehicle",
        "tuna",
        "--listen",
        &endpoint,
        "--commands",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("--commands needs zenoh authentication"),
        "{}",
        text(&o)
    );
    let _bridge = Proc::spawn(
        FINCTL,
        &["bridge", "--vehicle", "tuna", "--listen", &endpoint],
        "bridge for vehicle tuna",
    );
    let o = remote(
        &endpoint,
        None,
        &["set", "--link", "3", "--ks", "30000", "--timeout", SLOW],
    );
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        text(&o).contains("remote commands are off on vehicle tuna"),
        "{}",
        text(&o)
    );
    // the e-stop always
    let o = remote(&endpoint, None, &ESTOP);
    assert!(o.status.success(), "{}", text(&o));
    // an unknown vehicle is named
    let o = Command::new(FINCTL)
        .args(["--remote", &endpoint, "--vehicle", "marlin", "status"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("vehicle marlin"), "{}", text(&o));
    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
}
