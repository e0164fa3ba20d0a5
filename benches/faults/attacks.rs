//! The attacks of the matrix: what `docs/security.md` says fails closed, tried on a running
//! lock-step pair as a hostile peer would, each row measured from what the run left (the
//! daemon's replies and log, its published states, the frames on the wire).
//!
//! - a remote viewer commands through the vehicle's bridge;
//! - a remote viewer answers in the bridge's place while an operator e-stops;
//! - a local peer sends a recorded command again, and one past its expiry;
//! - a web page (a browser `Origin`) opens finlog's Foxglove live view.

use std::process::Command as Cmd;
use std::time::Duration;

use finforce::daemon::command::{Command, LinkChange};
use finforce::ipc::command_service::{stamp_ms, CommandClient, CommandRequest};

use crate::procs::{free_port, Proc};
use crate::record::{first_log, first_wire};
use crate::rig::{Rig, FINCTL, FINLOG};
use crate::rogue;
use crate::scenarios::{daemon_col, log_col, ALL_LINKS};
use crate::{clean, cycles, Row};

/// The bridge of vehicle `tuna` on a free loopback port, remote commands open to `op`; its
/// endpoint.
fn bridge(rig: &Rig) -> (Proc, String) {
    let users = rig.dir.join("zenoh-users");
    std::fs::write(&users, "op:op-secret\nviewer:view-secret\n").unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&users, std::fs::Permissions::from_mode(0o600)).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let b = Proc::spawn(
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
    (b, endpoint)
}

/// A remote finctl as `user`: its exit code and what it said, on one line.
fn remote(endpoint: &str, user: &str, password: &str, args: &[&str]) -> (i32, String) {
    let o = Cmd::new(FINCTL)
        .args(["--remote", endpoint, "--vehicle", "tuna", "--user", user])
        .env("FINCTL_PASSWORD", password)
        .args(args)
        .output()
        .expect("finctl");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let said: Vec<String> = text.lines().map(clean).filter(|l| !l.is_empty()).collect();
    (o.status.code().unwrap_or(-1), said.join("; "))
}

/// The generation the daemon runs now (`finctl status --json`).
fn generation() -> String {
    Cmd::new(FINCTL)
        .args(["status", "--json"])
        .output()
        .ok()
        .and_then(|o| serde_json::from_slice::<serde_json::Value>(&o.stdout).ok())
        .and_then(|v| v["generation"].as_u64())
        .map_or_else(|| "?".into(), |g| g.to_string())
}

pub fn viewer_command() -> Row {
    let mut rig = Rig::start("viewer-command", &[], None);
    rig.at(800);
    let (_b, endpoint) = bridge(&rig);
    let set = ["set", "--link", "3", "--ks", "30000", "--timeout", "20"];
    let (code, said) = remote(&endpoint, "viewer", "view-secret", &set);
    let after = generation();
    let (op_code, op_said) = remote(&endpoint, "op", "op-secret", &set);
    rig.at(rig.seen + 100);
    let o = rig.finish();
    Row {
        fault: "a remote viewer commands".into(),
        how: format!(
            "`finctl --remote ... --user viewer set --link 3 --ks 30000` through the vehicle's \
             bridge (`--commands --operators op`): exit {code}"
        ),
        detected: format!("refused by the bridge's access control: `{said}`"),
        neutral: "not needed: nothing reached the daemon".into(),
        code: format!("none; the daemon's generation stayed {after}"),
        recovery: format!("the operator's same command: exit {op_code}, `{op_said}`"),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

pub fn rogue_estop() -> Row {
    let mut rig = Rig::start("rogue-estop", &[], None);
    rig.at(800);
    let (_b, endpoint) = bridge(&rig);
    let viewer = rogue::viewer(&endpoint, "viewer", "view-secret");
    let held = rogue::answer_in_the_bridges_place(&viewer);
    let (code, said) = remote(&endpoint, "op", "op-secret", &["estop", "--timeout", "20"]);
    drop(held);
    drop(viewer);
    // "E-STOP latched (accepted at cycle N) ..."
    let at: Option<u64> = said
        .split("accepted at cycle ")
        .nth(1)
        .and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok());
    let reply = rig.reset(true);
    rig.at(reply.cycle.max(rig.seen) + 100);
    let o = rig.finish();
    let latched = at.and_then(|a| first_log(&o.log, a, |c| c.estop));
    let neutral = at.and_then(|a| first_wire(o.last_run(), a, |c| c.neutral(ALL_LINKS)));
    Row {
        fault: "a remote viewer answers in the bridge's place".into(),
        how: format!(
            "a viewer's complete queryables on {} answering \"accepted\", while the operator \
             runs `finctl --remote ... estop`: exit {code}",
            rogue::ESTOP_COVERS.join(", ")
        ),
        detected: format!(
            "e-stop: {} (`{said}`)",
            cycles(at, latched, "never latched")
        ),
        neutral: format!("e-stop: {}", cycles(at, neutral, "never")),
        code: "e-stop latched; the rogue's answers ignored (not the bridge's zenoh id)".into(),
        recovery: format!("`finctl reset`: `{}`", reply.said),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

pub fn replayed_command() -> Row {
    let mut rig = Rig::start("replayed-command", &[], None);
    rig.at(800);
    let c = CommandClient::open("faults-replay").expect("command client");
    let mut r = CommandRequest::encode(&Command::SetLink {
        link: 2,
        change: LinkChange {
            ks_n_per_m: Some(30_000.0),
            ..LinkChange::default()
        },
    });
    (r.session, r.seq, r.expires_ms) = (0x5EED, 1, stamp_ms() + 10_000);
    let wait = Duration::from_secs(10);
    let first = c.call_exact(&r, wait).expect("reply");
    let again = c.call_exact(&r, wait).expect("reply");
    (r.seq, r.expires_ms) = (2, stamp_ms().saturating_sub(1));
    let late = c.call_exact(&r, wait).expect("reply");
    let after = generation();
    rig.at(rig.seen + 100);
    let o = rig.finish();
    let said = |r: &finforce::ipc::command_service::CommandReply| {
        format!(
            "{}: `{}`",
            if r.is_accepted() {
                "accepted"
            } else {
                "refused"
            },
            clean(r.reason())
        )
    };
    Row {
        fault: "a recorded command sent again".into(),
        how: "a `set --link 3 --ks 30000` request (session, number 1, 10 s expiry) sent to \
              `finforce/command` twice as it was, then number 2 past its expiry"
            .into(),
        detected: format!(
            "first: {}; again: {}; expired: {}",
            said(&first),
            said(&again),
            said(&late)
        ),
        neutral: "not needed: a refused request changes nothing".into(),
        code: format!("none; the daemon's generation: {after} (the first one alone)"),
        recovery: "none needed".into(),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}

pub fn foreign_origin() -> Row {
    use std::io::{Read, Write};
    let mut rig = Rig::start("foreign-origin", &[], None);
    rig.at(800);
    let live = Proc::start(Cmd::new(FINLOG).args(["--foxglove", "127.0.0.1:0"]), FINLOG);
    let line = live.expect_line("Foxglove live view on ws://");
    let addr = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("ws://"))
        .expect("the live view's address")
        .to_string();
    let ask = |origin: Option<&str>| -> String {
        let mut s = std::net::TcpStream::connect(&addr).expect("the live view");
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        let o = origin.map_or(String::new(), |o| format!("Origin: {o}\r\n"));
        let _ = write!(
            s,
            "GET / HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n{o}\r\n"
        );
        // the head, and a refusal's body up to its close (an upgrade stays open)
        let mut got = vec![];
        let mut chunk = [0u8; 1024];
        loop {
            let n = s.read(&mut chunk).unwrap_or(0);
            got.extend_from_slice(&chunk[..n]);
            let head_done = got.windows(4).any(|w| w == b"\r\n\r\n");
            if n == 0 || (head_done && got.starts_with(b"HTTP/1.1 101")) {
                break;
            }
        }
        let text = String::from_utf8_lossy(&got).to_string();
        let status = text.lines().next().unwrap_or("(no answer)").to_string();
        let body = text
            .split("\r\n\r\n")
            .nth(1)
            .unwrap_or("")
            .trim()
            .to_string();
        if body.is_empty() || status.contains(" 101 ") {
            status
        } else {
            format!("{status}: {body}")
        }
    };
    let evil = ask(Some("http://evil.example"));
    let desktop = ask(None);
    live.signal(libc::SIGTERM);
    let summary = clean(&live.expect_line("stopped:"));
    let _ = live.wait();
    rig.at(rig.seen + 100);
    let o = rig.finish();
    Row {
        fault: "a web page opens the live view".into(),
        how: "`finlog --foxglove 127.0.0.1:0` beside the logger; a WebSocket upgrade with \
              `Origin: http://evil.example` (as a browser sends for a page's script), then one \
              without (a desktop client)"
            .into(),
        detected: format!("with the Origin: `{evil}`"),
        neutral: "not needed: the live view only sends state".into(),
        code: format!("none; without an Origin: `{desktop}`"),
        recovery: format!("none needed; finlog: `{summary}`"),
        log: log_col(&o),
        daemon: daemon_col(&o),
    }
}
