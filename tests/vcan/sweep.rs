//! On the vehicle's side: `finctl sweep` against `finforced --lockstep` and
//! `finsim can --lockstep` over vcan0. Each point is an ordinary validated `finctl set`; the
//! figures are averaged over whole periods of the spring's reference on the daemon's clock;
//! the link's spring goes back afterwards, also when the daemon refuses a point.

use serde_json::Value;

use super::daemon::{finctl, lockstep_pair};
use super::vcan;

fn text(o: &std::process::Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Link 3's spring setpoint now: (Ks, amplitude mm, frequency).
fn spring() -> (f64, f64, f64) {
    let o = finctl(&["status", "--json"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    let sp = &v["links"][2]["setpoint"];
    (
        sp["ks_n_per_m"].as_f64().unwrap(),
        sp["x0_amp_m"].as_f64().unwrap() * 1e3,
        sp["x0_freq_hz"].as_f64().unwrap(),
    )
}

/// A sweep whose reader goes away after its first point: it stops quietly (exit 0, as a
/// pipe's writer does) and puts the spring back, also when its last lines were already out.
fn closed_stdout_mid_sweep() {
    use std::io::BufRead;
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_finctl"))
        .args([
            "sweep",
            "--link",
            "3",
            "--ks",
            "15000:30000:2",
            "--freq",
            "1:2:2",
            "--settle",
            "0.5",
            "--periods",
            "1",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    // the two header lines, then the first point's
    let mut seen = String::new();
    for _ in 0..3 {
        out.read_line(&mut seen).unwrap();
    }
    assert!(
        seen.lines().count() == 3 && seen.contains("15000"),
        "{seen}"
    );
    drop(out);
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("could not put"), "{err}");
}

#[test]
fn finctl_sweep_steps_the_spring_through_validated_sets_and_puts_it_back() {
    let Some(_bus) = vcan() else { return };
    let (emu, d, _cfg) = lockstep_pair("sweep.toml");
    let before = spring();
    assert_eq!(before, (20000.0, 4.14, 1.0));
    let csv = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("finctl-sweep.csv");
    let _ = std::fs::remove_file(&csv);
    let o = finctl(&[
        "sweep",
        "--link",
        "3",
        "--ks",
        "15000:30000:2",
        "--freq",
        "1:2:2",
        "--settle",
        "0.5",
        "--periods",
        "2",
        "--out",
        csv.to_str().unwrap(),
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    assert!(
        out.contains("link 3 back to Ks 20000 N/m, x0 4.14 mm at 1.00 Hz"),
        "{out}"
    );
    let rows: Vec<Vec<String>> = std::fs::read_to_string(&csv)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert_eq!(rows.len(), 4, "{rows:?}");
    for (r, (ks, f)) in rows.iter().zip([
        (15000.0, 1.0),
        (15000.0, 2.0),
        (30000.0, 1.0),
        (30000.0, 2.0),
    ]) {
        let num = |i: usize| r[i].parse::<f64>().unwrap();
        assert_eq!((num(0), num(1)), (ks, f), "{r:?}");
        // tracking %, mean mechanical W, hydraulic W, efficiency; 2 periods each
        assert!(num(2).is_finite() && num(2) < 50.0, "{r:?}");
        assert!(num(6) > 0.0 && (0.0..1.0).contains(&num(7)), "{r:?}");
        assert_eq!(num(8), 2.0, "{r:?}");
    }
    assert_eq!(spring(), before);

    // a point the daemon refuses (above safety.ks_max_n_per_m): the sweep stops there, says
    // why, and the spring goes back
    let o = finctl(&[
        "sweep",
        "--link",
        "3",
        "--ks",
        "15000:500000:2",
        "--freq",
        "1",
        "--settle",
        "0.5",
        "--periods",
        "1",
    ]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{out}{err}");
    assert!(
        err.contains("rejected by finforced") && err.contains("ks_n_per_m"),
        "{err}"
    );
    assert!(out.contains("link 3 back to Ks 20000"), "{out}");
    assert_eq!(spring(), before);

    // stdout closed mid-sweep (`| head -3`): the sweep stops at its next line and the spring
    // goes back; stdout that cannot be written at all (a full disk): exit 2 before any point
    // is sent, the spring untouched
    closed_stdout_mid_sweep();
    assert_eq!(spring(), before);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_finctl"))
        .args(["sweep", "--link", "3", "--ks", "15000", "--freq", "2"])
        .stdout(std::fs::File::create("/dev/full").unwrap())
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("No space left") && !err.contains("put back"),
        "{err}"
    );
    assert_eq!(spring(), before);

    // a link that is not a spring, a bad axis: named, nothing sent
    let o = finctl(&["sweep", "--link", "1", "--ks", "1000", "--freq", "1"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o).1.contains("link 1 is in position mode"),
        "{:?}",
        text(&o)
    );
    let o = finctl(&["sweep", "--link", "3", "--ks", "1000:10", "--freq", "1"]);
    assert!(
        text(&o).1.contains("--ks 1000:10: expected FROM:TO:N"),
        "{:?}",
        text(&o)
    );
    let o = finctl(&["sweep", "--link", "7", "--ks", "1000", "--freq", "1"]);
    assert!(
        text(&o).1.contains("--link 7: 1 (tail root) to 4"),
        "{:?}",
        text(&o)
    );
    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
    d.wait_success();
    emu.stop();
}
