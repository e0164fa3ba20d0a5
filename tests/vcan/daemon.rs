//! finforced as a process on vcan0 against `finsim can`: the spring tracks as offline, fault
//! reactions and resets on the wire, SIGTERM's neutral command and the watchdog after it,
//! configuration errors and SIGHUP reloads. Lock-step wherever a result is asserted.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use finforce::can::bus::{CanBus, RxEvent};
use finforce::can::codec::{self, Heartbeat, Msg, Sync, WireMode};
use finforce::can::{decode, Frame, Rx, SocketBus};
use finforce::model::presets;
use finforce::sim::{run_on, scenario};

use super::{as_nobody, vcan, Proc, Tap, IFACE, WAIT};

const FINFORCED: &str = env!("CARGO_BIN_EXE_finforced");
use super::example::EXAMPLE;

pub(super) fn config_file(name: &str, text: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    std::fs::write(&p, text).unwrap();
    p
}

pub(super) use super::example::still;

pub(super) fn daemon(cfg: &Path, extra: &[&str]) -> Proc {
    let c = cfg.to_str().unwrap();
    let mut a = vec!["--config", c, "--iface", IFACE];
    a.extend_from_slice(extra);
    Proc::spawn(FINFORCED, &a, "running on")
}

/// `finsim can --lockstep` and `finforced --lockstep` on the still example (saved as `name`),
/// once the daemon is READY.
pub(super) fn lockstep_pair(name: &str) -> (Proc, Proc, PathBuf) {
    let cfg = config_file(name, &still());
    let emu = Proc::emu(&["--lockstep"]);
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");
    (emu, d, cfg)
}

/// Per cycle (from the SYNCs in a capture): link `n`'s sensor reading and valve command.
#[derive(Default, Clone, Copy)]
struct Cycle {
    force: [f64; 4],
    position: [f64; 4],
    spool: [f64; 4],
    enable: [bool; 4],
    heartbeat: Option<Heartbeat>,
}

fn cycles(frames: &[Frame]) -> Vec<Cycle> {
    let mut out: Vec<Cycle> = vec![];
    // a capture that starts mid-cycle: from the first SYNC on
    let start = frames
        .iter()
        .position(|f| f.id() == codec::id::SYNC)
        .unwrap_or(0);
    for f in &frames[start..] {
        let Ok(Rx { msg, .. }) = decode(f) else {
            continue;
        };
        match msg {
            Msg::Sync(_) => out.push(Cycle::default()),
            Msg::Sensor(s) => {
                let c = out.last_mut().unwrap();
                c.force[s.link] = s.force_n;
                c.position[s.link] = s.position_m;
            }
            Msg::ValveCmd(v) => {
                let c = out.last_mut().unwrap();
                c.spool[2 * v.pair..2 * v.pair + 2].copy_from_slice(&v.spool);
                c.enable[2 * v.pair..2 * v.pair + 2].copy_from_slice(&v.enable);
            }
            Msg::Heartbeat(h) => out.last_mut().unwrap().heartbeat = Some(h),
            _ => {}
        }
    }
    out
}

#[test]
fn daemon_holds_the_spring_with_the_offline_tracking() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("still.toml", &still());
    let emu = Proc::emu(&["--lockstep", "--seed", "1"]);
    let rec = Tap::start();
    // the reports' run: 20 s, judged after 5 s (a shorter window differs by chance: see
    // tests/daemon.rs, daemon_spring_tracks_as_the_offline_simulator)
    let d = daemon(&cfg, &["--lockstep", "--cycles", "8000"]);
    // 8000 lock-step round trips take a minute or more in the emulated VM: the wait is for
    // the daemon's own word that it finished, bounded only to report a hang
    d.line_within("stopped after 8001 cycles", Duration::from_secs(900))
        .expect("the daemon never said it stopped after its 8000 cycles");
    d.wait_success();
    let frames = rec.finish();
    emu.stop();
    let cyc = cycles(&frames);
    assert_eq!(cyc.len(), 8001);
    let mut scn = scenario::by_name("spring-1.0hz").unwrap();
    // the example configuration's controller
    scn.controller = finforce::control::force::ControllerKind::Arc;
    scn.duration_s = 20.0;
    scn.settle_s = 5.0;
    let off = run_on(&scn, &presets::load(&scn.plant).unwrap()).unwrap();
    // the daemon's reference, from the wire: F_ref = -Ks (x - 4.14 mm sin(2 pi 1 Hz t))
    let f_ref = |k: usize, x: f64| {
        let t = k as f64 * 2.5e-3;
        -20_000.0 * (x - 4.14e-3 * (std::f64::consts::TAU * t).sin())
    };
    let (mut se_off, mut se_d, mut max_du) = (0.0, 0.0, 0.0f64);
    for (k, (o, c)) in off.samples.iter().zip(&cyc).enumerate().skip(2000) {
        se_off += (o.f_ref - o.force_meas_n).powi(2);
        se_d += (f_ref(k, c.position[2]) - c.force[2]).powi(2);
        max_du = max_du.max((o.u - c.spool[2]).abs());
    }
    let (r_off, r_d) = ((se_off / 6000.0).sqrt(), (se_d / 6000.0).sqrt());
    eprintln!(
        "spring over vcan0: offline {r_off:.3} N rms, daemon {r_d:.3} N rms, max |du| {max_du:.2e}"
    );
    // the bound: the daemon over vcan0 and the offline loop agree to 1 %
    assert!((r_d - r_off).abs() < 1e-2 * r_off, "{r_off} {r_d}");
    // arc's observer and adaptation integrate what differs between the two (the valve
    // command's 1/32767 quantisation on the wire, the daemon's fade-in at start): the
    // commands stay within a few hundredths of each other
    assert!(max_du < 0.05, "{max_du}");
    // the last cycle is neutral, announced as Stopping
    let last = cyc.last().unwrap();
    assert_eq!((last.spool, last.enable), ([0.0; 4], [false; 4]));
    assert_eq!(
        last.heartbeat.map(|h| h.state),
        Some(codec::DaemonState::Stopping)
    );
}

/// Read SYNCs until one of cycle `at` or later; its cycle number. Panics after [`WAIT`].
pub(super) fn wait_cycle(syncs: &mut SocketBus, at: u16) -> u16 {
    next_sync(syncs, |cycle, _| cycle >= at)
}

/// The cycle the daemon is in now: that of the first SYNC the kernel received after this
/// call (the socket's backlog of older ones skipped).
fn current_cycle(syncs: &mut SocketBus) -> u16 {
    let now = std::time::SystemTime::now();
    next_sync(syncs, |_, t| t.is_some_and(|t| t >= now))
}

fn next_sync(
    syncs: &mut SocketBus,
    done: impl Fn(u16, Option<std::time::SystemTime>) -> bool,
) -> u16 {
    let end = Instant::now() + WAIT;
    loop {
        assert!(Instant::now() < end, "no such SYNC within {WAIT:?}");
        if let Some(RxEvent::Frame(f)) = syncs.recv(Instant::now() + WAIT).unwrap() {
            if let Ok(Rx {
                msg: Msg::Sync(Sync { cycle, .. }),
                ..
            }) = decode(&f.frame)
            {
                if done(cycle, f.rx_time) {
                    return cycle;
                }
            }
        }
    }
}

/// SIGTERM a running daemon and wait for its exit; the number of cycles it says it ran
/// (the last one neutral).
pub(super) fn stop_daemon(d: Proc) -> usize {
    d.signal(libc::SIGTERM);
    let line = d.expect_line("stopped after");
    d.wait_success();
    line.split("stopped after ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no cycle count in {line:?}"))
}

/// The first cycle from `from` on where link `n`'s enable bit is `want`.
fn first(cyc: &[Cycle], n: usize, from: usize, want: bool) -> Option<usize> {
    (from..cyc.len()).find(|&k| cyc[k].enable[n] == want)
}

#[test]
fn fault_reactions_and_reset_on_the_wire() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("still-faults.toml", &still());
    let emu = Proc::emu(&[
        "--lockstep",
        "--fault",
        "bad-crc:link=3,at=1.0,for=0.1",
        "--fault",
        "frozen-counter:link=1,at=1.5",
        "--fault",
        "out-of-range:link=4,at=2.0,for=0.05",
    ]);
    let rec = Tap::start();
    let mut syncs = SocketBus::open(IFACE, &[codec::id::SYNC]).unwrap();
    // runs until the test stops it: nothing here races the daemon's run length
    let d = daemon(&cfg, &["--lockstep"]);
    // reset (SIGUSR2) once the daemon is past cycle 1000, every fault window long over
    wait_cycle(&mut syncs, 1000);
    d.signal(libc::SIGUSR2);
    let mut cleared = [false; 2];
    while cleared != [true; 2] {
        let l = d.expect_line("fault cleared");
        cleared[0] |= l.contains("link 3:");
        cleared[1] |= l.contains("link 4:");
    }
    // 400 cycles of tracking after the reset, and at least 2400 in all
    let now = current_cycle(&mut syncs);
    wait_cycle(&mut syncs, (now + 400).max(2400));
    let n = stop_daemon(d);
    let cyc = cycles(&rec.finish());
    emu.stop();
    assert_eq!(cyc.len(), n);
    let last = n - 1; // the final neutral cycle
                      // every link drives before the faults
    assert!((1..4).all(|n| cyc[390].enable[n]) && cyc[390].enable[0]);
    // link 3: CRC from t = 1 s (cycle 400/401), neutral within 2 failed cycles
    let off3 = first(&cyc, 2, 300, false).unwrap();
    assert!((400..=403).contains(&off3), "{off3}");
    assert!(cyc[off3..1000]
        .iter()
        .all(|c| !c.enable[2] && c.spool[2] == 0.0));
    // link 1: frozen counter from 1.5 s, never recovers (a reset is refused)
    let off1 = first(&cyc, 0, 300, false).unwrap();
    assert!((600..=604).contains(&off1), "{off1}");
    assert!(cyc[off1..]
        .iter()
        .all(|c| !c.enable[0] && c.spool[0] == 0.0));
    // link 4: out of range from 2 s
    let off4 = first(&cyc, 3, 300, false).unwrap();
    assert!((800..=803).contains(&off4), "{off4}");
    // link 2: never touched (but for the final neutral cycle)
    assert!(cyc[..last].iter().all(|c| c.enable[1]));
    // the reset brought links 3 and 4 back, and the heartbeat says link 1 is still faulted
    let back3 = first(&cyc, 2, off3, true).unwrap();
    let back4 = first(&cyc, 3, off4, true).unwrap();
    assert!(back3 >= 1000 && back4 >= 1000, "{back3} {back4}");
    assert!(cyc[back3..last].iter().all(|c| c.enable[2] && c.enable[3]));
    let hb = cyc[last - 400..last]
        .iter()
        .rev()
        .find_map(|c| c.heartbeat)
        .unwrap();
    assert_eq!(hb.link_fault, [true, false, false, false]);
    assert_eq!(hb.fault_code, 4, "CounterStuck");
}

#[test]
fn sigterm_leaves_neutral_commands_and_the_watchdog_trips_on_the_silence() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("still-term.toml", &still());
    let emu = Proc::emu(&["--lockstep"]);
    let rec = Tap::start();
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");
    d.signal(libc::SIGTERM);
    d.expect_line("last valve commands neutral");
    d.wait_success();
    // silence from the daemon: the nodes see only SYNCs (ours), no valve command; the
    // lock-step watchdog trips after 8 of them
    let mut bus = SocketBus::open(IFACE, &[codec::id::VALVE_STATUS]).unwrap();
    let mut status = vec![];
    for cycle in 0..10u16 {
        let s = Msg::Sync(Sync {
            cycle: 0x8000 + cycle,
            period_s: 2.5e-3,
        });
        bus.send(&codec::encode(&s, 0).unwrap()).unwrap();
        loop {
            match bus.recv(Instant::now() + WAIT).unwrap() {
                Some(RxEvent::Frame(f)) => match decode(&f.frame) {
                    Ok(Rx {
                        msg: Msg::ValveStatus(v),
                        ..
                    }) => {
                        status.push(v);
                        break;
                    }
                    _ => continue,
                },
                None => panic!("no VALVE_STATUS"),
                _ => {}
            }
        }
    }
    let cyc = cycles(&rec.finish());
    let summary = emu.stop();
    // the daemon's last cycle (before our SYNCs): neutral, announced as Stopping
    let fin = &cyc[cyc.len() - 11];
    assert_eq!((fin.spool, fin.enable), ([0.0; 4], [false; 4]));
    assert_eq!(
        fin.heartbeat.map(|h| h.state),
        Some(codec::DaemonState::Stopping)
    );
    assert!(
        status[..8].iter().all(|s| s.wd_tripped == [false; 4]),
        "{status:?}"
    );
    assert_eq!(status[8].wd_tripped, [true; 4], "{status:?}");
    assert!(status.iter().all(|s| s.active == [false; 4]));
    assert!(summary.contains("2 watchdog trips"), "{summary}");
}

#[test]
fn bad_configs_name_their_field_and_a_bad_reload_changes_nothing() {
    let Some(_bus) = vcan() else { return };
    for (old, new, field) in [
        ("rate_hz = 400.0", "rate_hz = 40.0", "rate_hz"),
        ("priority = 80", "priority = 100", "rt.priority"),
        ("x0_amp_mm = 4.14", "x0_amp_mm = 40.0", "link 3: x0_amp_mm"),
        ("[safety]", "[safety]\nfoo = 1", "unknown field `foo`"),
    ] {
        let p = config_file("bad.toml", &EXAMPLE.replace(old, new));
        let o = std::process::Command::new(FINFORCED)
            .args(["--config", p.to_str().unwrap(), "--check-config"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{new}");
        assert!(err.contains(field), "{new}: {err}");
    }
    let (emu, d, cfg) = lockstep_pair("reload.toml");
    let mut hb = SocketBus::open(IFACE, &[codec::id::FINFORCED_STATUS]).unwrap();
    let next_heartbeat = |hb: &mut SocketBus| loop {
        match hb.recv(Instant::now() + WAIT).unwrap() {
            Some(RxEvent::Frame(f)) => match decode(&f.frame) {
                Ok(Rx {
                    msg: Msg::Heartbeat(h),
                    ..
                }) => return h,
                r => panic!("{r:?}"),
            },
            None => panic!("no heartbeat"),
            _ => {}
        }
    };
    std::fs::write(&cfg, still().replace("rate_hz = 400.0", "rate_hz = 4.0")).unwrap();
    d.signal(libc::SIGHUP);
    let l = d.expect_line("SIGHUP");
    assert!(l.contains("REJECTED") && l.contains("rate_hz"), "{l}");
    // valid values a running loop cannot take: refused whole, naming the key
    for (old, new, key) in [
        (
            "rate_hz = 400.0",
            "rate_hz = 200.0",
            "rate_hz cannot change on reload",
        ),
        (
            "priority = 80",
            "priority = 70",
            "rt.priority cannot change on reload",
        ),
    ] {
        std::fs::write(&cfg, still().replace(old, new)).unwrap();
        d.signal(libc::SIGHUP);
        let l = d.expect_line("SIGHUP");
        assert!(l.contains("REJECTED") && l.contains(key), "{l}");
    }
    hb.drain().unwrap();
    // heartbeats after the rejection: nothing changed
    for _ in 0..3 {
        assert_eq!(next_heartbeat(&mut hb).modes[3], WireMode::Position);
    }
    // a good reload: link 4 off, visible in the heartbeat and the valve command
    let text = still();
    let i = text.rfind("mode = \"position\"").unwrap();
    let off = format!("{}mode = \"off\"{}", &text[..i], &text[i + 17..]);
    std::fs::write(&cfg, off).unwrap();
    let rec = Tap::start();
    d.signal(libc::SIGHUP);
    d.expect_line("configuration reloaded");
    let end = Instant::now() + WAIT;
    while next_heartbeat(&mut hb).modes[3] != WireMode::Off {
        assert!(Instant::now() < end, "the reload never took effect");
    }
    let h = next_heartbeat(&mut hb);
    let want = [
        WireMode::Position,
        WireMode::Position,
        WireMode::Spring,
        WireMode::Off,
    ];
    assert_eq!(h.modes, want);
    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
    d.wait_success();
    let cyc = cycles(&rec.finish());
    emu.stop();
    // the cycle before the final neutral one: link 4 off, link 3 still driving
    let c = &cyc[cyc.len() - 2];
    assert!(!c.enable[3] && c.enable[2]);
}

#[test]
fn refused_real_time_names_the_limit_to_raise() {
    let Some(_bus) = vcan() else { return };
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: cannot drop to an unprivileged user here; not checked");
        return;
    }
    let cfg = config_file("nobody.toml", &still());
    std::fs::set_permissions(&cfg, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
    let as_nobody = |extra: &[&str]| {
        let mut a = vec!["--config", cfg.to_str().unwrap(), "--cycles", "40"];
        a.extend_from_slice(extra);
        as_nobody(FINFORCED, &a)
    };
    let o = as_nobody(&[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("LimitRTPRIO") || err.contains("LimitMEMLOCK"),
        "names the limit: {err}"
    );
    assert!(err.contains("--allow-non-rt"), "{err}");
    // allowed: it warns once, loudly, and goes on (here it then stops at the shared memory,
    // which root's earlier daemons own: another user may not attach, as it should be)
    let emu = Proc::emu(&[]);
    let o = as_nobody(&["--allow-non-rt"]);
    emu.stop();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches("NOT REAL-TIME").count(), 1, "{err}");
    assert!(err.contains("running on"), "{err}");
    assert!(o.status.success() || err.contains("as that user"), "{err}");
}

pub(super) fn finctl(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_finctl"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn finctl_attaches_to_the_running_daemon_and_only_as_its_user() {
    let Some(_bus) = vcan() else { return };
    let (emu, d, _cfg) = lockstep_pair("finctl.toml");
    let o = finctl(&["status", "--json"]);
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["schema"], finforce::ipc::SCHEMA_VERSION);
    assert_eq!(v["links"][2]["mode_name"], "spring");
    assert_eq!(v["links"][2]["controller_name"], "arc");
    assert_eq!(v["links"][0]["mode_name"], "position");
    assert!(v["cycle"].as_u64().unwrap() > 0);
    let o = finctl(&["hz", "--seconds", "1"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && out.contains("Hz"), "{out}");
    // another user can neither read the state nor attach
    if unsafe { libc::geteuid() } == 0 {
        let o = as_nobody(env!("CARGO_BIN_EXE_finctl"), &["status"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("as that user"), "{err}");
    }
    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
    d.wait_success();
    emu.stop();
    let o = finctl(&["status"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("no finforced is running"), "{err}");
}

#[test]
fn finlog_records_every_cycle_and_follows_a_daemon_restart() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("finlog.toml", &still());
    let emu = Proc::emu(&["--lockstep"]);
    let (dir, log) = finlog("finlog-vcan", &[]);
    let rec = Tap::start();
    for run in 0..2 {
        let d = daemon(&cfg, &["--lockstep", "--cycles", "600"]);
        log.expect_line("attached");
        d.expect_line("stopped after 601 cycles");
        d.wait_success();
        if run == 0 {
            log.expect_line("waiting for finforced");
        }
    }
    // at once: what finlog has not written yet is still queued, and a stop writes it
    log.signal(libc::SIGTERM);
    let line = log.expect_line("stopped:");
    log.wait_success();
    let wire = cycles(&rec.finish());
    emu.stop();
    assert!(
        line.contains("1202 samples") && line.contains(" 0 missed"),
        "{line}"
    );
    assert!(line.contains("1 daemon restart"), "{line}");
    let files = log_files(&dir);
    let msgs = finforce::logger::mcap::read(&files[0]).unwrap();
    assert_eq!(msgs.len(), 1202);
    // the logged state is what went over the wire: link 3's load cell, cycle by cycle
    let logged: Vec<f64> = msgs
        .iter()
        .map(|m| m["links"][2]["force_n"].as_f64().unwrap())
        .collect();
    let on_wire: Vec<f64> = wire.iter().map(|c| c.force[2]).collect();
    assert_eq!(logged.len(), on_wire.len());
    assert_eq!(logged, on_wire);
    assert!(msgs[..601]
        .iter()
        .enumerate()
        .all(|(k, m)| m["cycle"] == k as u64));
}

/// `finlog --out DIR extra...` into a fresh `DIR` under the target's temporary directory.
pub(super) fn finlog(name: &str, extra: &[&str]) -> (PathBuf, Proc) {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    let mut a = vec!["--out", dir.to_str().unwrap()];
    a.extend_from_slice(extra);
    let p = Proc::spawn(env!("CARGO_BIN_EXE_finlog"), &a, "subscribed");
    (dir, p)
}

/// The files finlog wrote, in order.
pub(super) fn log_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
}

/// iceoryx2's files of this user.
fn iox_files() -> Vec<String> {
    let mut v = vec![];
    let root = finforce::ipc::dir::dir().unwrap();
    let (nodes, services) = (root.join("nodes"), root.join("services"));
    for d in [
        "/dev/shm",
        nodes.to_str().unwrap(),
        services.to_str().unwrap(),
    ] {
        if let Ok(rd) = std::fs::read_dir(d) {
            for e in rd.flatten() {
                let n = e.file_name().to_string_lossy().into_owned();
                // iceoryx2's global management segment (one per version and user) stays by
                // design, after clean exits too: not a resource of ours
                if n.ends_with(".global_mgmt") {
                    continue;
                }
                if n.starts_with("iox2_") || d != "/dev/shm" {
                    v.push(format!("{d}/{n}"));
                }
            }
        }
    }
    v
}

#[test]
fn a_daemon_killed_with_sigkill_restarts_and_leaves_nothing_stale() {
    let Some(_bus) = vcan() else { return };
    let (emu, d, cfg) = lockstep_pair("sigkill.toml");
    d.signal(libc::SIGKILL);
    drop(d);
    // the dead daemon's publisher must not block the next one (the service admits one)
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");
    let o = finctl(&["status", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
    d.wait_success();
    emu.stop();
    // a fresh node cleans what the killed one left; then nothing of ours remains
    let o = finctl(&["status"]);
    assert_eq!(o.status.code(), Some(2));
    let left = iox_files();
    assert!(left.is_empty(), "stale iceoryx2 resources: {left:?}");
}

#[test]
fn killing_finlog_and_finctl_mid_run_leaves_the_loop_untouched() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("kill-clients.toml", &still());
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("finlog-kill");
    let _ = std::fs::remove_dir_all(&dir);
    let emu = Proc::emu(&["--lockstep"]);
    let rec = Tap::start();
    let mut syncs = SocketBus::open(IFACE, &[codec::id::SYNC]).unwrap();
    // runs until the test stops it: nothing here races the daemon's run length
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");
    let log = Proc::spawn(
        env!("CARGO_BIN_EXE_finlog"),
        &["--out", dir.to_str().unwrap()],
        "subscribed",
    );
    let mut echo = std::process::Command::new(env!("CARGO_BIN_EXE_finctl"))
        .arg("echo")
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    wait_cycle(&mut syncs, 1000);
    log.signal(libc::SIGKILL);
    echo.kill().unwrap();
    echo.wait().unwrap();
    drop(log);
    wait_cycle(&mut syncs, 1500);
    // restarted, they attach again
    let log = Proc::spawn(
        env!("CARGO_BIN_EXE_finlog"),
        &["--out", dir.to_str().unwrap()],
        "subscribed",
    );
    log.expect_line("attached");
    let o = finctl(&["status", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let n = stop_daemon(d);
    log.signal(libc::SIGTERM);
    let line = log.expect_line("stopped:");
    log.wait_success();
    emu.stop();
    assert!(line.contains(" 0 missed"), "{line}");
    // the daemon's cycles on the wire: every one of them, in order, through the kills
    let frames = rec.finish();
    let sync_cycles: Vec<u16> = frames
        .iter()
        .filter_map(|f| match decode(f) {
            Ok(Rx {
                msg: Msg::Sync(s), ..
            }) => Some(s.cycle),
            _ => None,
        })
        .collect();
    assert!(n > 1500, "{n}");
    assert_eq!(sync_cycles, (0..n as u16).collect::<Vec<u16>>());
    // and no link faulted meanwhile
    let all = cycles(&frames);
    assert!(all
        .iter()
        .all(|c| c.heartbeat.is_none_or(|h| h.link_fault == [false; 4])));
}

#[test]
fn a_lock_step_daemon_waits_for_a_stopped_finlog_and_the_log_has_every_cycle() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("stopped-finlog.toml", &still());
    let emu = Proc::emu(&["--lockstep"]);
    let (dir, log) = finlog("finlog-stopped", &[]);
    // runs until the test stops it; the logger's wait is far longer than this test
    let d = daemon(&cfg, &["--lockstep", "--logger-wait-s", "3600"]);
    log.expect_line("attached");
    // a logger that takes nothing (stopped): the daemon waits for it at half its buffer
    log.signal(libc::SIGSTOP);
    let line = d.expect_line("waits for the logger");
    let held = super::number_before(&line, "cycle ", " waits");
    assert!(held > finforce::ipc::progress::HOLD_LAG, "{line}");
    // opened now (the held cycle's SYNC is not sent yet), so that no backlog of a thousand
    // SYNCs overflows the socket's buffer
    let mut syncs = SocketBus::open(IFACE, &[codec::id::SYNC]).unwrap();
    // an e-stop does not wait for the logger: the held cycle runs at once
    let o = finctl(&["estop"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(wait_cycle(&mut syncs, held as u16), held as u16);
    log.signal(libc::SIGCONT);
    // it reads again, and the daemon goes on: well past a buffer's worth more
    let buffer = finforce::ipc::STATE_BUFFER as u64;
    wait_cycle(&mut syncs, u16::try_from(held + 2 * buffer).unwrap());
    let n = stop_daemon(d);
    log.signal(libc::SIGTERM);
    let line = log.expect_line("stopped:");
    log.wait_success();
    emu.stop();
    // every cycle the daemon ran is in the log, none missed
    assert!(line.contains(&format!(" {n} samples in ")), "{n}: {line}");
    assert!(line.contains(" 0 missed cycles"), "{line}");
    assert_eq!(log_files(&dir).len(), 1, "{line}");
}

/// With `finforce/command` held by another server (the service admits one), finforced never
/// starts its loop: it exits non-zero naming the service, and no valve is ever enabled.
#[test]
fn a_daemon_without_its_command_service_never_enables_a_valve() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("no-desk.toml", &still());
    let emu = Proc::emu(&["--lockstep"]);
    let rec = Tap::start();
    let holder = finforce::ipc::command_service::CommandServer::create().unwrap();
    let c = cfg.to_str().unwrap();
    let d = Proc::start(
        std::process::Command::new(FINFORCED).args(["--config", c, "--iface", IFACE, "--lockstep"]),
        FINFORCED,
    );
    let e = d.expect_line("finforce/command");
    assert!(e.contains("no valve was enabled"), "{e}");
    let status = d.wait();
    assert_eq!(status.code(), Some(2), "{status}");
    drop(holder);
    let cyc = cycles(&rec.finish());
    assert!(
        cyc.iter().all(|c| c.enable == [false; 4]),
        "a valve was enabled"
    );
    emu.stop();
}
