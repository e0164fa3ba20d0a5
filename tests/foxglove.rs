//! finlog's Foxglove live view (`finlog --foxglove`, `finforce::ipc::live`) as a process,
//! against an in-test publisher of `finforce/state` (iceoryx2, no CAN needed), watched by an
//! independent client: `tests/foxglove_client.py`, the Python `websockets` package speaking
//! the Foxglove protocol by hand (subscribe, receive, decode, validate against the advertised
//! schema). The samples arrive as published, at the decimated rate, while finlog still logs
//! every one; without `--out` it serves only; bad flags are errors that name them.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use finforce::daemon::cycle::Publisher;
use finforce::ipc::log::read;
use finforce::ipc::{CycleState, StatePublisher, SCHEMA_VERSION};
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
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let e = refused(&["--foxglove", &addr]);
    assert!(e.contains(&addr), "{e}");
}
