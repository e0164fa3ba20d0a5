//! The whole system on vcan0: `finsim can --lockstep`, `finforced`, `finlog --rotate-mb 1` and
//! `finctl` as processes. Commands from finctl apply (status and the log show them from the
//! cycle the reply names), rejected ones change nothing and exit 1 with the daemon's reason,
//! another user can command nothing, and the rotated MCAP files hold every cycle.

use std::path::PathBuf;
use std::process::Output;

use serde_json::Value;

use super::daemon::{config_file, daemon, finctl, still};
use super::{vcan, Proc};

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn ok(args: &[&str]) -> String {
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

/// "from cycle N" of an accepted reply.
fn from_cycle(out: &str) -> u64 {
    let i = out.find("from cycle ").expect(out) + "from cycle ".len();
    out[i..].split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn finctl_commands_apply_over_vcan_and_rejections_change_nothing() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("commands.toml", &still());
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("finlog-commands");
    let _ = std::fs::remove_dir_all(&dir);
    let emu = Proc::emu(&["--lockstep"]);
    let log = Proc::spawn(
        env!("CARGO_BIN_EXE_finlog"),
        &["--out", dir.to_str().unwrap(), "--rotate-mb", "1"],
        "subscribed",
    );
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
        let o = std::process::Command::new("setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups"])
            .arg(env!("CARGO_BIN_EXE_finctl"))
            .args(["set", "--link", "3", "--ks", "1000"])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(text(&o).contains("as that user"), "{}", text(&o));
        assert_eq!(status()["links"][2]["setpoint"]["ks_n_per_m"], 35000.0);
    }

    let out = ok(&["estop"]);
    assert!(out.contains("E-STOP latched"), "{out}");
    let s = status();
    assert_eq!(
        (s["state_name"].as_str(), s["estop"].as_u64()),
        (Some("e-stop"), Some(1))
    );
    assert!(s["links"].as_array().unwrap().iter().all(|l| l["u"] == 0.0));
    let out = ok(&["reset"]);
    assert!(out.contains("links are healthy"), "{out}");
    assert_eq!(status()["estop"], 0);

    // log enough cycles to rotate a few times, then stop everything
    while status()["cycle"].as_u64().unwrap() < spring_from + 3000 {}
    d.signal(libc::SIGTERM);
    daemon_log.extend(d.lines_until("stopped after"));
    d.wait_success();
    let rejected = daemon_log.iter().filter(|l| l.contains("REJECTED")).count();
    assert_eq!(rejected, 4, "{daemon_log:#?}");
    log.signal(libc::SIGTERM);
    let line = log.expect_line("stopped:");
    log.wait_success();
    emu.stop();
    assert!(line.contains(" 0 missed"), "{line}");

    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(files.len() >= 2, "rotated at 1 MB: {files:?}");
    let mut msgs = vec![];
    for f in &files {
        msgs.extend(finforce::ipc::log::read(f).unwrap());
    }
    // every cycle of the run, in order, across the rotated files
    assert!(msgs.iter().enumerate().all(|(k, m)| m["cycle"] == k as u64));
    // and the spring change from exactly the cycle the reply named
    for m in &msgs {
        let k = m["cycle"].as_u64().unwrap();
        let ks = m["links"][2]["setpoint"]["ks_n_per_m"].as_f64().unwrap();
        let want = if k >= spring_from { 35000.0 } else { 20000.0 };
        assert_eq!(ks, want, "cycle {k}");
    }
}
