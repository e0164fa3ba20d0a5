//! finlog's Foxglove live view (`finlog --foxglove`, `finforce::logger::foxglove`) as a process,
//! against an in-test publisher of `finforce/state` (iceoryx2, no CAN needed), watched by an
//! independent client: `tests/foxglove_client.py`, the Python `websockets` package speaking
//! the Foxglove protocol by hand (subscribe, receive, decode, validate against the advertised
//! schema). The samples arrive as published, at the decimated rate, while finlog still logs
//! every one; without `--out` it serves only; bad flags are errors that name them.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use finforce::daemon::cycle::Publisher;
use finforce::ipc::{CycleState, StatePublisher, SCHEMA_VERSION};
use finforce::logger::mcap::read;
use serde_json::Value;

#[allow(dead_code)]
#[path = "support/procs.rs"]
mod procs;
use procs::Proc;

const FINLOG: &str = env!("CARGO_BIN_EXE_finlog");
const CLIENT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/foxglove_client.py");
const WAIT: Duration = Duration::from_secs(60);

fn sample(k: u64) -> CycleState {
    let mut s = CycleState {
        schema: SCHEMA_VERSION,
        cycle: k,
        period_s: 1.0 / 400.0,
        t_wake_ns: k * 2_500_000,
        ..CycleState::default()
    };
    s.links[2].force_n = 0.25 * k as f64;
    s.links[2].mode = 3;
    s
}

/// Whether the client's Python packages are there (a loud skip otherwise, a failure where
/// tools/test installed them).
fn client_ready() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import websockets, jsonschema"])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var_os("FINFORCE_REQUIRE_TOOLS").is_none(),
            "Python websockets/jsonschema not installed (pip install websockets jsonschema)"
        );
        eprintln!(
            "!!!! Python websockets or jsonschema missing: the Foxglove client is skipped !!!!"
        );
    }
    ok
}

struct Run {
    samples: Vec<Value>,
    client: Value,
    finlog_summary: String,
}

/// finlog with `args` (its live view on a free loopback port), the client for `count` samples
/// while `p` publishes from cycle `*k` on at the daemon's rate, then SIGTERM.
fn run(p: &mut StatePublisher, k: &mut u64, args: &[&str], count: usize) -> Run {
    run_as(p, k, args, count, "foxglove.sdk.v1")
}

/// [`run`] with a client that offers `subprotocol` alone.
fn run_as(
    p: &mut StatePublisher,
    k: &mut u64,
    args: &[&str],
    count: usize,
    subprotocol: &str,
) -> Run {
    let finlog = Proc::start(Command::new(FINLOG).args(args), FINLOG);
    let line = finlog.expect_line("Foxglove live view on ws://");
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .unwrap()
        .to_string();
    assert!(url.starts_with("ws://127.0.0.1:"), "{line}");
    assert!(line.contains("this machine only"), "{line}");
    finlog.expect_line("subscribed to finforce/state");
    let mut client = Proc::start(
        Command::new("python3")
            .arg(CLIENT)
            .arg(&url)
            .arg("/finforce/state")
            .arg(count.to_string())
            .arg(subprotocol)
            .stdout(Stdio::piped()),
        CLIENT,
    );
    // its report is read as it comes (a report bigger than the pipe would block it)
    let mut stdout = client.child().stdout.take().unwrap();
    let report = std::thread::spawn(move || {
        let mut out = String::new();
        std::io::Read::read_to_string(&mut stdout, &mut out).map(|_| out)
    });
    client.expect_line("subscribed");
    // publish until the client has its samples (its own 60 s bound ends it otherwise)
    let end = Instant::now() + WAIT * 2;
    let status = loop {
        p.publish(&sample(*k));
        *k += 1;
        if let Some(st) = client.child().try_wait().unwrap() {
            break st;
        }
        assert!(Instant::now() < end, "the client never finished");
        std::thread::sleep(Duration::from_micros(2500));
    };
    let out = report.join().unwrap().unwrap();
    assert!(status.success(), "the client failed ({status}): {out}");
    finlog.signal(libc::SIGTERM);
    let finlog_summary = finlog.expect_line("stopped:");
    finlog.wait_success();
    let client: Value = serde_json::from_str(out.trim()).unwrap();
    Run {
        samples: client["samples"].as_array().unwrap().clone(),
        client,
        finlog_summary,
    }
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    v
}

/// finlog's CPU, by hand (`cargo test --release --test foxglove -- --ignored --nocapture`):
/// logging only, then with a client at 50 Hz and at the full rate, 4000 cycles each at the
/// daemon's pace. Not in tools/test: it measures, it asserts nothing about the figures.
#[test]
#[ignore]
fn live_view_cpu() {
    if !client_ready() {
        return;
    }
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("foxglove-cpu");
    let _ = std::fs::remove_dir_all(&dir);
    let mut p = StatePublisher::create().unwrap();
    let mut k = 0;
    let out = |n: &str| dir.join(n).to_str().unwrap().to_string();
    // logging only: the same pace, no live view
    let finlog = Proc::start(Command::new(FINLOG).args(["--out", &out("a")]), FINLOG);
    finlog.expect_line("subscribed to finforce/state");
    for _ in 0..4000 {
        p.publish(&sample(k));
        k += 1;
        std::thread::sleep(Duration::from_micros(2500));
    }
    finlog.signal(libc::SIGTERM);
    let line = finlog.expect_line("stopped:");
    finlog.wait_success();
    let mut rows = vec![("logging only", line)];
    for (what, hz, n) in [
        ("+ live view, 50 Hz", "50", 500),
        ("+ live view, 400 Hz", "400", 4000),
    ] {
        let r = run(
            &mut p,
            &mut k,
            &[
                "--out",
                &out(hz),
                "--foxglove",
                "127.0.0.1:0",
                "--foxglove-hz",
                hz,
            ],
            n,
        );
        rows.push((what, r.finlog_summary));
    }
    for (what, line) in rows {
        let cpu = line
            .split("; ")
            .find(|f| f.starts_with("cpu "))
            .unwrap_or("?");
        println!("finlog {what}: {cpu}");
    }
}

/// One test, serially: the service admits a single publisher.
#[test]
fn foxglove_clients_get_the_logged_samples_decimated_and_validated() {
    if !client_ready() {
        return;
    }
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("foxglove");
    let _ = std::fs::remove_dir_all(&dir);
    let mut p = StatePublisher::create().unwrap();
    let mut k = 0;

    // the default 50 Hz beside the files
    let r = run(
        &mut p,
        &mut k,
        &["--out", dir.to_str().unwrap(), "--foxglove", "127.0.0.1:0"],
        25,
    );
    assert_eq!(r.client["server"], "finforce finlog");
    assert_eq!(r.client["topic"], "/finforce/state");
    assert_eq!(r.client["schema_name"], "finforce.CycleState");
    assert_eq!(r.samples.len(), 25);
    let cycles: Vec<u64> = r
        .samples
        .iter()
        .map(|s| s["cycle"].as_u64().unwrap())
        .collect();
    for s in &r.samples {
        // as published
        let c = s["cycle"].as_u64().unwrap();
        assert_eq!(s["force3"], 0.25 * c as f64, "{s}");
    }
    // 400 Hz to 50 Hz: every 8th cycle, the first of each 20 ms slot
    for w in cycles.windows(2) {
        assert_eq!(w[1] - w[0], 8, "{cycles:?}");
        assert_eq!(w[1] % 8, 0, "{cycles:?}");
    }
    // stamped with the wall clock of receipt, in order
    let t: Vec<u64> = r
        .samples
        .iter()
        .map(|s| s["log_time"].as_u64().unwrap())
        .collect();
    assert!(t.windows(2).all(|w| w[0] <= w[1]), "{t:?}");
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    assert!(
        now - t[0] < 600_000_000_000,
        "log time {} vs now {now}",
        t[0]
    );
    // and the log still has every sample
    assert!(
        r.finlog_summary.contains(" 0 missed"),
        "{}",
        r.finlog_summary
    );
    assert!(
        r.finlog_summary.contains("live view: "),
        "{}",
        r.finlog_summary
    );
    let logged = read(&files(&dir)[0]).unwrap();
    let first = logged[0]["cycle"].as_u64().unwrap();
    assert!(logged
        .iter()
        .enumerate()
        .all(|(i, m)| m["cycle"] == first + i as u64));
    assert!(logged.len() as u64 + first >= *cycles.last().unwrap());

    // live view only, at the daemon's full rate: every cycle, no files
    let r = run(
        &mut p,
        &mut k,
        &["--foxglove", "127.0.0.1:0", "--foxglove-hz", "400"],
        100,
    );
    assert!(
        r.finlog_summary.contains("no files"),
        "{}",
        r.finlog_summary
    );
    let cycles: Vec<u64> = r
        .samples
        .iter()
        .map(|s| s["cycle"].as_u64().unwrap())
        .collect();
    assert!(cycles.windows(2).all(|w| w[1] == w[0] + 1), "{cycles:?}");

    // a client that speaks the protocol's older name (Lichtblick, PlotJuggler) gets the same
    let r = run_as(
        &mut p,
        &mut k,
        &["--foxglove", "127.0.0.1:0", "--foxglove-hz", "400"],
        20,
        "foxglove.websocket.v1",
    );
    assert_eq!(r.client["topic"], "/finforce/state");
    assert_eq!(r.samples.len(), 20);
}

/// A WebSocket upgrade request to `addr` by hand, with `extra` header lines: the response's
/// status line and head, and the connection (open while the server keeps it).
fn upgrade(addr: &str, extra: &[&str]) -> (String, std::net::TcpStream) {
    use std::io::{BufRead, BufReader, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(WAIT)).unwrap();
    let mut req = format!(
        "GET / HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
    );
    for h in extra {
        req.push_str(h);
        req.push_str("\r\n");
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut head = String::new();
    loop {
        let mut l = String::new();
        if r.read_line(&mut l).unwrap() == 0 || l == "\r\n" {
            break;
        }
        head.push_str(&l);
    }
    // a refusal's body, for the message it names
    if !head.starts_with("HTTP/1.1 101") {
        let mut body = String::new();
        let _ = std::io::Read::read_to_string(&mut r, &mut body);
        head.push_str(&body);
    }
    (head, s)
}

/// A request with a browser's Origin that the operator did not allow is refused (403), one
/// client more than `--foxglove-max-clients` is refused (503) and admitted once a slot is
/// free, an allowed Origin is admitted, and a client that offers only the protocol's older
/// name hears it back: each before a byte reaches the Foxglove server.
#[test]
fn the_live_view_refuses_foreign_origins_and_one_client_too_many() {
    let finlog = Proc::start(
        Command::new(FINLOG).args([
            "--foxglove",
            "127.0.0.1:0",
            "--foxglove-max-clients",
            "1",
            "--foxglove-origin",
            "https://app.foxglove.dev",
        ]),
        FINLOG,
    );
    let line = finlog.expect_line("Foxglove live view on ws://");
    let addr = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("ws://"))
        .unwrap()
        .to_string();
    let sdk = "Sec-WebSocket-Protocol: foxglove.sdk.v1";
    let (head, _) = upgrade(&addr, &[sdk, "Origin: http://evil.example"]);
    assert!(head.starts_with("HTTP/1.1 403"), "{head}");
    assert!(
        head.contains("--foxglove-origin http://evil.example"),
        "{head}"
    );
    let (head, first) = upgrade(&addr, &[sdk]);
    assert!(head.starts_with("HTTP/1.1 101"), "{head}");
    let (head, _) = upgrade(&addr, &[sdk, "Origin: https://app.foxglove.dev"]);
    assert!(head.starts_with("HTTP/1.1 503"), "{head}");
    assert!(head.contains("--foxglove-max-clients 1"), "{head}");
    drop(first);
    // the slot frees once the server has seen the first one go: wait for that event
    let end = Instant::now() + WAIT;
    let (head, second) = loop {
        let (head, s) = upgrade(&addr, &[sdk, "Origin: https://app.foxglove.dev"]);
        if !head.starts_with("HTTP/1.1 503") || Instant::now() > end {
            break (head, s);
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(head.starts_with("HTTP/1.1 101"), "{head}");
    drop(second);
    let end = Instant::now() + WAIT;
    let head = loop {
        let (head, s) = upgrade(&addr, &["Sec-WebSocket-Protocol: foxglove.websocket.v1"]);
        drop(s);
        if !head.starts_with("HTTP/1.1 503") || Instant::now() > end {
            break head;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(head.starts_with("HTTP/1.1 101"), "{head}");
    assert!(
        head.to_ascii_lowercase()
            .contains("sec-websocket-protocol: foxglove.websocket.v1"),
        "{head}"
    );
    finlog.signal(libc::SIGTERM);
    let summary = finlog.expect_line("stopped:");
    finlog.wait_success();
    assert!(summary.contains(" refused"), "{summary}");
    let refused: u64 = summary
        .split(", ")
        .find_map(|p| p.strip_suffix(" refused"))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("{summary}"));
    // the 403, the 503, and any 503 while the slot was freeing
    assert!(refused >= 2, "{summary}");
}

fn refused(args: &[&str]) -> String {
    let o = Command::new(FINLOG).args(args).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{args:?}");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn bad_live_view_flags_are_errors_that_name_them() {
    let e = refused(&["--foxglove", "localhost"]);
    assert!(e.contains("--foxglove localhost: not an IP:port"), "{e}");
    let e = refused(&["--foxglove", "127.0.0.1:0", "--foxglove-hz", "0"]);
    assert!(e.contains("--foxglove-hz 0"), "{e}");
    let e = refused(&["--foxglove", "127.0.0.1:0", "--foxglove-hz", "5000"]);
    assert!(e.contains("--foxglove-hz 5000"), "{e}");
    let e = refused(&["--out", "/nonexistent-never", "--foxglove-hz", "50"]);
    assert!(e.contains("add --foxglove"), "{e}");
    // beyond loopback only when the user says it is unauthenticated
    let e = refused(&["--foxglove", "0.0.0.0:0"]);
    assert!(
        e.contains("--foxglove 0.0.0.0:0") && e.contains("--foxglove-unauthenticated"),
        "{e}"
    );
    let e = refused(&["--out", "/nonexistent-never", "--foxglove-unauthenticated"]);
    assert!(e.contains("add --foxglove IP:PORT"), "{e}");
    let e = refused(&[]);
    assert!(
        e.contains("--out DIR is required") && e.contains("--foxglove"),
        "{e}"
    );
    let e = refused(&[
        "--foxglove",
        "127.0.0.1:0",
        "--foxglove-origin",
        "app.foxglove.dev",
    ]);
    assert!(e.contains("--foxglove-origin app.foxglove.dev"), "{e}");
    let e = refused(&["--foxglove", "127.0.0.1:0", "--foxglove-max-clients", "0"]);
    assert!(e.contains("--foxglove-max-clients 0"), "{e}");
    let e = refused(&["--out", "/nonexistent-never", "--foxglove-max-clients", "3"]);
    assert!(e.contains("add --foxglove"), "{e}");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let e = refused(&["--foxglove", &addr]);
    assert!(e.contains(&addr), "{e}");
}
