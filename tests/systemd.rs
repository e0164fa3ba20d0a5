//! The systemd files in `systemd/`: `systemd-analyze verify` accepts both units (where
//! systemd-analyze exists), and the units, the network files, the example configuration and
//! the Debian package's contents (`[package.metadata.deb]` in Cargo.toml) agree with each
//! other and with the DBC. tests/package/vm-test installs the package itself.

use finforce::contract::LinkMode;
use finforce::daemon::config::Config;
use std::path::PathBuf;
use std::process::Command;

const UNIT: &str = include_str!("../systemd/finforced.service");
const FINLOG_UNIT: &str = include_str!("../systemd/finlog.service");
const BRIDGE_UNIT: &str = include_str!("../systemd/finforce-bridge.service");
const MANIFEST: &str = include_str!("../Cargo.toml");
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
    let text = unit
        .replace("/usr/bin/finforced", env!("CARGO_BIN_EXE_finforced"))
        .replace("/usr/bin/finlog", env!("CARGO_BIN_EXE_finlog"))
        .replace("/usr/bin/finctl", env!("CARGO_BIN_EXE_finctl"));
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

#[test]
fn systemd_analyze_accepts_the_finlog_unit() {
    let Some((ok, err)) = verify("finlog.service", FINLOG_UNIT) else {
        return;
    };
    let ours: Vec<&str> = err.lines().filter(|l| l.contains("finlog")).collect();
    assert!(ok && ours.is_empty(), "{err}");
}

#[test]
fn systemd_analyze_accepts_the_bridge_unit() {
    let Some((ok, err)) = verify("finforce-bridge.service", BRIDGE_UNIT) else {
        return;
    };
    let ours: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("finforce-bridge") && !l.contains("bridge.conf"))
        .collect();
    assert!(ok && ours.is_empty(), "{err}");
}

#[test]
fn the_bridge_unit_runs_finctl_bridge_from_its_conffile_as_the_service_user() {
    assert_eq!(key(BRIDGE_UNIT, "User"), ["finforce"]);
    assert_eq!(
        key(BRIDGE_UNIT, "EnvironmentFile"),
        ["/etc/finforce/bridge.conf"]
    );
    assert_eq!(
        key(BRIDGE_UNIT, "ExecStart"),
        ["/usr/bin/finctl bridge --vehicle ${VEHICLE} $BRIDGE_ARGS"]
    );
    let conf = include_str!("../systemd/bridge.conf");
    assert!(conf
        .lines()
        .any(|l| l.starts_with("VEHICLE=") && l.len() > 8));
    // off and on loopback unless the operator opens it
    assert!(conf.lines().any(|l| l == "BRIDGE_ARGS="));
    assert!(deb_assets()
        .iter()
        .any(|(s, d)| s == "systemd/bridge.conf" && d == "etc/finforce/bridge.conf"));
}

#[test]
fn the_finlog_unit_runs_as_the_service_user_into_var_log_before_the_daemon() {
    assert_eq!(key(FINLOG_UNIT, "User"), ["finforce"]);
    assert_eq!(key(FINLOG_UNIT, "LogsDirectory"), ["finforce"]);
    assert_eq!(
        key(FINLOG_UNIT, "ExecStart"),
        ["/usr/bin/finlog --out /var/log/finforce"]
    );
    assert_eq!(key(FINLOG_UNIT, "Before"), ["finforced.service"]);
    assert_eq!(key(FINLOG_UNIT, "ProtectSystem"), ["strict"]);
    // the same iceoryx2 directory as the daemon's
    assert_eq!(
        key(FINLOG_UNIT, "RuntimeDirectory"),
        key(UNIT, "RuntimeDirectory")
    );
}

/// `[package.metadata.deb]`'s assets: (source, destination).
fn deb_assets() -> Vec<(String, String)> {
    let m: toml::Value = toml::from_str(MANIFEST).unwrap();
    let deb = &m["package"]["metadata"]["deb"];
    deb["assets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            let a = a.as_array().unwrap();
            (
                a[0].as_str().unwrap().to_string(),
                a[1].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

#[test]
fn the_package_ships_what_the_units_run_and_every_source_exists() {
    let assets = deb_assets();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (src, _) in &assets {
        // target/ is built by tools/package; a glob needs one match
        if src.starts_with("target/") {
            continue;
        }
        let (dir, pat) = src.rsplit_once('/').unwrap_or((".", src));
        let found = match pat.strip_prefix('*') {
            Some(ext) => std::fs::read_dir(root.join(dir))
                .unwrap()
                .any(|e| e.unwrap().file_name().to_string_lossy().ends_with(ext)),
            None => root.join(src).is_file(),
        };
        assert!(found, "package asset {src} does not exist");
    }
    let shipped = |dest: &str| {
        assets.iter().any(|(s, d)| {
            d == dest || (d.ends_with('/') && dest.strip_prefix(d.as_str()) == s.rsplit('/').next())
        })
    };
    for bin in ["finforced", "finlog", "finctl", "finsim"] {
        assert!(
            shipped(&format!("usr/bin/{bin}")),
            "usr/bin/{bin} not packaged"
        );
    }
    // every program a unit runs is packaged, and the daemon reads the packaged configuration
    for unit in [UNIT, FINLOG_UNIT, BRIDGE_UNIT] {
        for cmd in key(unit, "ExecStart")
            .into_iter()
            .chain(key(unit, "ExecStartPre"))
        {
            let prog = cmd.trim_start_matches('+').split(' ').next().unwrap();
            assert!(
                prog == "/usr/bin/install" || shipped(&prog[1..]),
                "{prog} is run by a unit but not packaged"
            );
        }
    }
    assert!(shipped("etc/finforce/finforced.toml"));
    assert!(shipped("usr/share/doc/finforce/examples/finforced.toml"));
    // the installed configuration is written by tools/package from the example
    let tool = include_str!("../tools/package");
    assert!(tool.contains("tools/installed-config systemd/finforced.toml"));
}

/// The installed configuration, as tools/installed-config makes it, reads back as finforced
/// reads it: on can0, every link off, nothing refused; everything else the example's.
#[test]
fn the_installed_configuration_moves_nothing() {
    let root = env!("CARGO_MANIFEST_DIR");
    let out = Command::new(format!("{root}/tools/installed-config"))
        .arg(format!("{root}/systemd/finforced.toml"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let installed = Config::from_toml(&text, "installed").unwrap();
    let example = Config::from_toml(EXAMPLE, "example").unwrap();
    assert_eq!(installed.interface, "can0");
    assert!(installed.link.iter().all(|l| l.mode == LinkMode::Off));
    assert_eq!(installed.refuse_swing(), Ok(()));
    assert!(
        installed.advisories().is_empty(),
        "{:?}",
        installed.advisories()
    );
    let mut back = installed.clone();
    back.interface = example.interface.clone();
    for (b, e) in back.link.iter_mut().zip(&example.link) {
        b.mode = e.mode;
        b.allow_past_soft_limit = e.allow_past_soft_limit;
    }
    assert_eq!(back, example);
    // a missing line is named, not skipped
    let bad = std::env::temp_dir().join(format!("finforce-noiface-{}.toml", std::process::id()));
    std::fs::write(&bad, EXAMPLE.replace("interface = \"vcan0\"", "")).unwrap();
    let out = Command::new(format!("{root}/tools/installed-config"))
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("interface = \"vcan0\""));
    std::fs::remove_file(&bad).unwrap();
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
    // iceoryx2's directory is the units' shared runtime directory, never a /tmp path
    for unit in [UNIT, FINLOG_UNIT, BRIDGE_UNIT] {
        assert_eq!(
            key(unit, "RuntimeDirectory"),
            [std::path::Path::new(finforce::ipc::dir::RUNTIME_DIR)
                .file_name()
                .unwrap()
                .to_str()
                .unwrap()]
        );
        assert_eq!(key(unit, "RuntimeDirectoryMode"), ["0750"]);
        assert_eq!(key(unit, "RuntimeDirectoryPreserve"), ["yes"]);
        assert!(!unit.contains("/tmp/iceoryx2"));
        assert_eq!(key(unit, "ReadWritePaths"), ["/dev/shm"]);
    }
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
