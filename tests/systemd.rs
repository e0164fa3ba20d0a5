//! The systemd files in `systemd/`: `systemd-analyze verify` accepts the unit (where
//! systemd-analyze exists), and the unit, the network files and the example configuration
//! agree with each other and with the DBC.

use std::path::PathBuf;
use std::process::Command;

const UNIT: &str = include_str!("../systemd/finforced.service");
const CAN0: &str = include_str!("../systemd/can0.network");
const DBC: &str = include_str!("../can-dbc/finforce.dbc");
const EXAMPLE: &str = include_str!("../systemd/finforced.toml");

/// `systemd-analyze verify` on `unit` (with ExecStart pointing at the built binary); its
/// stderr, or `None` where systemd-analyze is not installed.
fn verify(name: &str, unit: &str) -> Option<(bool, String)> {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        // tools/test installs it and sets FINFORCE_REQUIRE_TOOLS: there a missing tool fails
        assert!(
            std::env::var_os("FINFORCE_REQUIRE_TOOLS").is_none(),
            "systemd-analyze (Debian package systemd) is not installed"
        );
        eprintln!("!!!! systemd-analyze not installed: unit files not verified !!!!");
        return None;
    }
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("units");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    let text = unit.replace("/usr/local/bin/finforced", env!("CARGO_BIN_EXE_finforced"));
    std::fs::write(&path, text).unwrap();
    let o = Command::new("systemd-analyze")
        .args(["verify", "--man=no"])
        .arg(&path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    Some((o.status.success(), err))
}

#[test]
fn systemd_analyze_accepts_the_unit() {
    let Some((ok, err)) = verify("finforced.service", UNIT) else {
        return;
    };
    let ours: Vec<&str> = err.lines().filter(|l| l.contains("finforced")).collect();
    assert!(ok && ours.is_empty(), "{err}");
    // and the check is not vacuous: a broken copy is refused
    let (ok, err) = verify("broken.service", &UNIT.replace("Type=notify", "Type=notfy")).unwrap();
    assert!(!ok || err.contains("notfy"), "{err}");
}

fn key<'a>(text: &'a str, k: &str) -> Vec<&'a str> {
    text.lines()
        .filter_map(|l| l.strip_prefix(k).and_then(|r| r.strip_prefix('=')))
        .collect()
}

#[test]
fn the_unit_is_a_notify_service_with_watchdog_rt_limits_and_hardening() {
    assert_eq!(key(UNIT, "Type"), ["notify"]);
    assert_eq!(key(UNIT, "WatchdogSec").len(), 1);
    assert_eq!(key(UNIT, "User"), ["finforce"]);
    assert_eq!(key(UNIT, "LimitMEMLOCK"), ["infinity"]);
    assert_eq!(
        key(UNIT, "AmbientCapabilities"),
        ["CAP_SYS_NICE CAP_IPC_LOCK"]
    );
    for k in ["NoNewPrivileges", "ProtectHome", "ProtectKernelModules"] {
        assert_eq!(key(UNIT, k), ["yes"], "{k}");
    }
    assert_eq!(key(UNIT, "ProtectSystem"), ["strict"]);
    // LimitRTPRIO covers the example's SCHED_FIFO priority
    let rtprio: u32 = key(UNIT, "LimitRTPRIO")[0].parse().unwrap();
    let prio: u32 = key(EXAMPLE, "priority ")[0].trim().parse().unwrap();
    assert!(rtprio >= prio, "{rtprio} < {prio}");
    // /tmp/iceoryx2 exists, the service user's, before the sandbox makes it writable
    let pre = key(UNIT, "ExecStartPre");
    assert!(
        pre.iter().any(|c| c.starts_with('+')
            && c.contains("-o finforce")
            && c.ends_with("/tmp/iceoryx2")),
        "{pre:?}"
    );
    let rw = key(UNIT, "ReadWritePaths");
    assert!(rw[0].split(' ').any(|p| p == "/tmp/iceoryx2"), "{rw:?}");
    // the configuration path is the documented one
    assert!(key(UNIT, "ExecStart")[0].contains("--config /etc/finforce/finforced.toml"));
}

#[test]
fn can0_runs_at_the_dbc_bit_rate() {
    // BA_ "Baudrate" 1000000;
    assert!(DBC.contains("BA_ \"Baudrate\" 1000000;"));
    assert_eq!(key(CAN0, "BitRate"), ["1M"]);
    assert_eq!(key(CAN0, "Name"), ["can0"]);
    assert!(UNIT.contains("sys-subsystem-net-devices-can0.device"));
}
