//! finlog as a process against an in-test publisher of `finforce/state` (iceoryx2 works on
//! any Linux host; no CAN needed): every sample in the MCAP file, no gaps, values as
//! published, readable by an independent reader (Python `mcap`), exportable to CSV; after
//! SIGKILL everything but the last chunk still reads. With the daemon across vcan0:
//! `tests/vcan/`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use finforce::daemon::cycle::Publisher;
use finforce::ipc::{CycleState, StatePublisher, SCHEMA_VERSION};
use finforce::logger::mcap::read;

#[allow(dead_code)]
#[path = "support/procs.rs"]
mod procs;
use procs::Proc;

const FINLOG: &str = env!("CARGO_BIN_EXE_finlog");

fn sample(k: u64) -> CycleState {
    let mut s = CycleState {
        schema: SCHEMA_VERSION,
        cycle: k,
        t_wake_ns: k * 2_500_000,
        ..CycleState::default()
    };
    s.links[2].force_n = 0.25 * k as f64;
    s.links[2].mode = 3;
    s
}

fn start(dir: &Path) -> Proc {
    Proc::start(
        Command::new(FINLOG).args(["--out", dir.to_str().unwrap()]),
        FINLOG,
    )
}

/// At 1 kHz, 2.5 times the daemon's rate, paced as a lock-step daemon is (never more than
/// half the subscriber's buffer ahead of finlog's reports, so a loaded machine loses nothing).
fn publish(p: &mut StatePublisher, range: std::ops::Range<u64>) {
    for k in range {
        p.keep_pace(k, &|| false);
        p.publish(&sample(k));
        std::thread::sleep(Duration::from_millis(1));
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

fn python_mcap_count(file: &Path) -> Option<usize> {
    let code = "import sys\nfrom mcap.reader import make_reader\n\
                r = make_reader(open(sys.argv[1], 'rb'))\n\
                print(sum(1 for _ in r.iter_messages(topics=['/finforce/state'])))";
    let o = Command::new("python3")
        .args(["-c", code])
        .arg(file)
        .output()
        .ok()?;
    if !o.status.success() {
        let err = String::from_utf8_lossy(&o.stderr);
        if err.contains("No module named 'mcap'") {
            // tools/test installs it and sets FINFORCE_REQUIRE_TOOLS: there a missing tool fails
            assert!(
                std::env::var_os("FINFORCE_REQUIRE_TOOLS").is_none(),
                "the Python mcap reader is not installed (pip install mcap==1.6.0)"
            );
            eprintln!("!!!! Python mcap not installed (pip install mcap): independent reader skipped !!!!");
            return None;
        }
        panic!("python mcap reader refused {}: {err}", file.display());
    }
    String::from_utf8_lossy(&o.stdout).trim().parse().ok()
}

/// One test, serially: the service admits a single publisher.
#[test]
fn finlog_keeps_every_sample_and_survives_sigkill() {
    let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("finlog");
    let _ = std::fs::remove_dir_all(&base);
    let mut p = StatePublisher::create().unwrap();
    p.pace_loggers(Duration::from_secs(30)).unwrap();

    // a clean run, finished by SIGTERM
    let dir = base.join("clean");
    let c = start(&dir);
    c.expect_line("subscribed");
    publish(&mut p, 0..1500);
    // then a burst, and the stop at once: what finlog has not written yet is still queued,
    // and a stop writes it
    for k in 1500..2000 {
        p.publish(&sample(k));
    }
    // cycles that never come (a logger past its buffer sees the same): said as they go
    publish(&mut p, 2010..2020);
    let gap = c.expect_line("missed before cycle");
    assert!(
        gap.contains("10 cycle(s) missed before cycle 2010 (10 in all)"),
        "{gap}"
    );
    c.signal(libc::SIGTERM);
    let line = c.expect_line("stopped:");
    c.wait_success();
    assert!(
        line.contains("2010 samples") && line.contains(" 10 missed"),
        "{line}"
    );
    let f = files(&dir);
    assert_eq!(f.len(), 1);
    let msgs = read(&f[0]).unwrap();
    assert_eq!(msgs.len(), 2010);
    for (k, m) in msgs.iter().take(2000).enumerate() {
        assert_eq!(m["cycle"], k as u64);
        assert_eq!(m["links"][2]["force_n"], 0.25 * k as f64);
    }
    assert_eq!(msgs[7]["links"][2]["mode_name"], "spring");
    assert_eq!(msgs[2000]["cycle"], 2010);
    if let Some(n) = python_mcap_count(&f[0]) {
        assert_eq!(n, 2010, "the independent reader");
    }
    let csv = dir.join("out.csv");
    let o = Command::new(FINLOG)
        .args([
            "export",
            f[0].to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 2011);
    assert!(text.lines().next().unwrap().contains("links.2.force_n"));

    // SIGKILL mid-run: all but the last chunk can still be read
    let dir = base.join("killed");
    let c = start(&dir);
    c.expect_line("subscribed");
    publish(&mut p, 2020..5020);
    // killed once 2000 samples are on disk, whatever the machine's speed
    let end = std::time::Instant::now() + Duration::from_secs(30);
    while files(&dir)
        .first()
        .and_then(|f| read(f).ok())
        .is_none_or(|m| m.len() < 2000)
    {
        assert!(
            std::time::Instant::now() < end,
            "2000 samples never written"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    c.kill();
    let f = files(&dir);
    let msgs = read(&f[0]).unwrap();
    assert!(msgs.len() >= 2000, "only {} of 3000 readable", msgs.len());
    // a new subscriber first gets the service's history sample (the last one, 2019)
    let first = msgs[0]["cycle"].as_u64().unwrap();
    assert!(first == 2019 || first == 2020, "{first}");
    assert!(msgs
        .iter()
        .enumerate()
        .all(|(i, m)| m["cycle"] == first + i as u64));
}
