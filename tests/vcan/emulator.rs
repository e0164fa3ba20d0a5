//! The emulator on vcan0: the closed loop across the bus equals the offline run, every fault
//! flag on the wire, the valve watchdog, can-utils both ways, error frames, interface errors.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use can_dbc::{Dbc, MessageId};
use finforce::can::bus::{CanBus, RxEvent, RxFrame};
use finforce::can::codec::{self, alive_of, Msg, Sync, ValveCmd};
use finforce::can::{decode, Frame, Rx, RxError, SocketBus};
use finforce::model::presets;
use finforce::sim::metrics::rms_measured_error;
use finforce::sim::over_can::{drive, LISTEN_IDS};
use finforce::sim::{run_on, scenario};

use super::{vcan, Proc, FINSIM, IFACE, WAIT};

#[test]
fn closed_loop_across_vcan_equals_the_offline_run() {
    let Some(_bus) = vcan() else { return };
    let mut scn = scenario::by_name("spring-1.0hz").unwrap();
    scn.duration_s = 4.0;
    scn.settle_s = 1.0;
    let plant = presets::load(&scn.plant).unwrap();
    let offline = run_on(&scn, &plant).unwrap();
    let emu = Proc::emu(&["--lockstep", "--seed", &scn.seed.to_string()]);
    let mut bus = SocketBus::open(IFACE, &LISTEN_IDS).unwrap();
    let over = drive(&scn, &plant, &mut bus, WAIT).unwrap();
    // a barrier before the stop: the emulator reads its socket in order, so once it answers
    // one more SYNC it has applied the run's last valve commands (a SIGTERM right after
    // `drive` raced them)
    let barrier = Msg::Sync(Sync {
        cycle: 1600,
        period_s: 2.5e-3,
    });
    bus.send(&codec::encode(&barrier, 0).unwrap()).unwrap();
    assert!(
        matches!(
            bus.recv(Instant::now() + WAIT).unwrap(),
            Some(RxEvent::Frame(_))
        ),
        "no answer to the barrier SYNC"
    );
    let summary = emu.stop();
    assert!(
        summary.contains("1601 SYNCs, 3200 valve commands applied"),
        "{summary}"
    );
    assert!(summary.contains("rejected 0 crc / 0 counter / 0 range / 0 other"));
    let (a, b) = (&offline.samples, &over.samples);
    assert_eq!(a.len(), b.len());
    let max_du = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x.u - y.u).abs())
        .fold(0.0, f64::max);
    let max_df = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x.force_meas_n - y.force_meas_n).abs())
        .fold(0.0, f64::max);
    let (ra, rb) = (rms_measured_error(a, 1.0), rms_measured_error(b, 1.0));
    eprintln!(
        "offline vs vcan0: rms {ra:.3} N vs {rb:.3} N, max |du| {max_du:.2e}, max |dF| {max_df} N"
    );
    assert!(max_du < 1e-3 && max_df <= 1.0);
    assert!((ra - rb).abs() < 1e-3 * ra && ra > 1.0);
}

#[test]
fn finsim_drive_runs_a_scenario_across_the_bus() {
    let Some(_bus) = vcan() else { return };
    let emu = Proc::emu(&["--lockstep"]);
    let csv = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("drive.csv");
    // finsim writes over no file: a new one for each run
    let _ = std::fs::remove_file(&csv);
    let out = Command::new(FINSIM)
        .args(["drive", "--iface", IFACE, "--scenario", "spring-0.5hz"])
        .args(["--duration", "1", "--settle", "0.5", "--json", "--csv"])
        .arg(&csv)
        .output()
        .unwrap();
    emu.stop();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["stable"], true);
    assert!(v["rms_error_pct"].as_f64().unwrap() > 0.0);
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count();
    assert_eq!(rows, 1 + 400);
}

/// A bare client: SYNCs, valve commands, and the decoded answers.
struct Client {
    bus: SocketBus,
    cycle: u16,
    /// When the last SYNC was handed to the kernel (CLOCK_REALTIME, as the rx timestamps).
    sync_sent: std::time::SystemTime,
}

impl Client {
    fn new() -> Self {
        let mut bus = SocketBus::open(IFACE, &LISTEN_IDS).unwrap();
        bus.drain().unwrap();
        Self {
            bus,
            cycle: 0,
            sync_sent: std::time::SystemTime::now(),
        }
    }

    /// One cycle: SYNC, gather `expect` answers (or until 0.5 s of quiet when fewer come),
    /// then the valve command `u` if any.
    fn cycle(&mut self, u: Option<f64>, expect: usize) -> Vec<(RxFrame, Result<Rx, RxError>)> {
        let s = Msg::Sync(Sync {
            cycle: self.cycle,
            period_s: 2.5e-3,
        });
        self.sync_sent = std::time::SystemTime::now();
        self.bus.send(&codec::encode(&s, 0).unwrap()).unwrap();
        let mut out = vec![];
        let quiet = if expect < 6 {
            Duration::from_millis(500)
        } else {
            WAIT
        };
        while out.len() < expect {
            match self.bus.recv(Instant::now() + quiet).unwrap() {
                Some(RxEvent::Frame(f)) => out.push((f, decode(&f.frame))),
                Some(RxEvent::Error(e)) => panic!("{e}"),
                None => break,
            }
        }
        if let Some(u) = u {
            for v in ValveCmd::pairs(&[u; 4], &[true; 4]) {
                let f = codec::encode(&Msg::ValveCmd(v), alive_of(self.cycle)).unwrap();
                self.bus.send(&f).unwrap();
            }
        }
        self.cycle = self.cycle.wrapping_add(1);
        out
    }
}

fn valve_status(r: &[(RxFrame, Result<Rx, RxError>)]) -> codec::ValveStatus {
    match of(r, 0x0B0)[0] {
        Ok(Rx {
            msg: Msg::ValveStatus(v),
            ..
        }) => v,
        e => panic!("VALVE_STATUS: {e:?}"),
    }
}

fn of(r: &[(RxFrame, Result<Rx, RxError>)], id: u16) -> Vec<Result<Rx, RxError>> {
    r.iter()
        .filter(|(f, _)| f.frame.id() == id)
        .map(|(_, x)| *x)
        .collect()
}

#[test]
fn every_fault_flag_shows_on_the_wire() {
    let Some(_bus) = vcan() else { return };
    let emu = Proc::emu(&[
        "--lockstep",
        "--fault",
        "drop:link=3,at=0.0125,count=3",
        "--fault",
        "bad-crc:frame=hpu,at=0.005,count=2",
        "--fault",
        "frozen-counter:link=1,at=0.005",
        "--fault",
        "out-of-range:link=4,at=0.005,for=0.0025",
        "--fault",
        "stuck:link=2,at=0.0025",
        "--fault",
        "delay:frame=valve-status,ms=3",
        "--fault",
        "hpu-loss:at=0.02,to-mpa=1,tau=0.01",
        "--fault",
        "silence:at=0.05,for=0.005",
    ]);
    let mut c = Client::new();
    let mut stuck = None;
    for k in 0..30usize {
        let silent = (20..22).contains(&k);
        let expect = if silent || (5..8).contains(&k) { 5 } else { 6 };
        let r = c.cycle(Some(0.05), if silent { 1 } else { expect });
        if silent {
            assert!(r.is_empty(), "cycle {k}: {} frames in silence", r.len());
            continue;
        }
        assert_eq!(r.len(), expect, "cycle {k}");
        // drop: SENSOR_L3 missing in cycles 5..8 only
        assert_eq!(of(&r, 0x103).is_empty(), (5..8).contains(&k), "cycle {k}");
        // bad-crc: HPU_STATUS in cycles 2, 3
        let hpu = of(&r, 0x110)[0];
        assert_eq!(matches!(hpu, Err(RxError::Crc { .. })), (2..4).contains(&k));
        // frozen counter from cycle 2 on
        let s1 = of(&r, 0x101)[0].unwrap();
        assert_eq!(
            s1.alive,
            if k < 2 { alive_of(k as u16) } else { 2 },
            "cycle {k}"
        );
        // out of range in cycle 2 only
        let s4 = of(&r, 0x104)[0];
        assert_eq!(
            matches!(s4, Err(RxError::OutOfRange { .. })),
            k == 2,
            "{s4:?}"
        );
        // stuck from cycle 1 on: the same reading, a live counter
        let s2 = of(&r, 0x102)[0].unwrap();
        assert_eq!(s2.alive, alive_of(k as u16));
        if k >= 1 {
            assert_eq!(*stuck.get_or_insert(s2.msg), s2.msg, "cycle {k}");
        }
        // delay: VALVE_STATUS after every other answer, and at least 3 ms after the SYNC by
        // the kernel's receive timestamp (a lower bound only: nothing here is timed)
        let (last, _) = r.last().unwrap();
        assert_eq!(last.frame.id(), 0x0B0, "cycle {k}");
        let late = last.rx_time.unwrap().duration_since(c.sync_sent).unwrap();
        assert!(late >= Duration::from_millis(3), "cycle {k}: {late:?}");
        // hpu-loss from 20 ms, tau 10 ms: ~1 MPa five time constants later
        if let (
            Ok(Rx {
                msg: Msg::Hpu(h), ..
            }),
            true,
        ) = (hpu, k >= 28)
        {
            assert!(h.supply_pa < 1.1e6, "cycle {k}: {}", h.supply_pa);
        }
    }
    emu.stop();
}

#[test]
fn valve_watchdog_trips_when_commands_stop() {
    let Some(_bus) = vcan() else { return };
    let emu = Proc::emu(&["--lockstep"]);
    let mut c = Client::new();
    for _ in 0..3 {
        c.cycle(Some(0.2), 6);
    }
    assert_eq!(valve_status(&c.cycle(None, 6)).active, [true; 4]);
    for _ in 0..7 {
        assert_eq!(valve_status(&c.cycle(None, 6)).wd_tripped, [false; 4]);
    }
    let s = valve_status(&c.cycle(None, 6));
    assert_eq!((s.wd_tripped, s.active), ([true; 4], [false; 4]));
    c.cycle(Some(0.0), 6);
    assert_eq!(valve_status(&c.cycle(Some(0.0), 6)).active, [true; 4]);
    let summary = emu.stop();
    assert!(summary.contains("2 watchdog trips"), "{summary}");
}

fn cansend(frame: &Frame) {
    let st = Command::new("cansend")
        .args([IFACE, &frame.to_string()])
        .status()
        .expect("cansend (Debian package can-utils; tools/test installs it)");
    assert!(st.success());
}

#[test]
fn cansend_frames_are_understood() {
    let Some(_bus) = vcan() else { return };
    let emu = Proc::emu(&["--lockstep"]);
    let mut bus = SocketBus::open(IFACE, &LISTEN_IDS).unwrap();
    let status = |bus: &mut SocketBus| loop {
        match bus.recv(Instant::now() + WAIT).unwrap() {
            Some(RxEvent::Frame(f)) if f.frame.id() == 0x0B0 => match decode(&f.frame) {
                Ok(Rx {
                    msg: Msg::ValveStatus(v),
                    ..
                }) => return v,
                e => panic!("{e:?}"),
            },
            None => panic!("no VALVE_STATUS"),
            _ => {}
        }
    };
    // SYNC cycle 0, 2.5 ms, in candump notation as a person would type it
    let sync0: Frame = "080#0000C409AD".parse().unwrap();
    assert!(decode(&sync0).is_ok(), "the typed frame is valid");
    cansend(&sync0);
    assert_eq!(status(&mut bus).active, [false; 4]);
    for v in ValveCmd::pairs(&[0.5; 4], &[true; 4]) {
        cansend(&codec::encode(&Msg::ValveCmd(v), 0).unwrap());
    }
    let sync1 = Msg::Sync(Sync {
        cycle: 1,
        period_s: 2.5e-3,
    });
    cansend(&codec::encode(&sync1, 0).unwrap());
    assert_eq!(status(&mut bus).active, [true; 4]);
    let summary = emu.stop();
    assert!(
        summary.contains("2 SYNCs, 2 valve commands applied"),
        "{summary}"
    );
}

/// Decode one signal straight from the DBC's definition (independent of the generated code).
fn dbc_signal(dbc: &Dbc, f: &Frame, name: &str) -> f64 {
    let m = dbc
        .messages
        .iter()
        .find(|m| m.id == MessageId::Standard(f.id()))
        .unwrap();
    let s = m.signals.iter().find(|s| s.name == name).unwrap();
    let mut bytes = [0u8; 8];
    bytes[..f.data().len()].copy_from_slice(f.data());
    let word = u64::from_le_bytes(bytes);
    let raw = (word >> s.start_bit) & ((1u64 << s.size) - 1);
    let signed = s.value_type == can_dbc::ValueType::Signed;
    let v = if signed && raw >> (s.size - 1) == 1 {
        raw as i64 - (1i64 << s.size)
    } else {
        raw as i64
    };
    v as f64 * s.factor + s.offset
}

#[test]
fn candump_of_a_run_decodes_with_the_dbc() {
    let Some(_bus) = vcan() else { return };
    let dbc = Dbc::try_from(include_str!("../../can-dbc/finforce.dbc")).unwrap();
    let emu = Proc::emu(&["--lockstep"]);
    let mut dump = Command::new("candump")
        // a large socket buffer: candump prints slower than a lock-step run sends
        .args(["-L", "-r", "16777216", IFACE])
        .stdout(Stdio::piped())
        .spawn()
        .expect("candump (can-utils)");
    let (tx, lines) = mpsc::channel();
    let out = dump.stdout.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    // candump is listening once it echoes a marker frame
    let mut marker = SocketBus::open(IFACE, &[]).unwrap();
    let end = Instant::now() + WAIT;
    'wait: loop {
        marker.send(&"7FF#".parse().unwrap()).unwrap();
        while let Ok(l) = lines.recv_timeout(Duration::from_millis(200)) {
            if l.contains("7FF#") {
                break 'wait;
            }
        }
        assert!(Instant::now() < end, "candump never started");
    }
    let mut scn = scenario::by_name("spring-1.0hz").unwrap();
    scn.duration_s = 0.25;
    scn.settle_s = 0.0;
    let plant = presets::load(&scn.plant).unwrap();
    let mut bus = SocketBus::open(IFACE, &LISTEN_IDS).unwrap();
    drive(&scn, &plant, &mut bus, WAIT).unwrap();
    marker.send(&"7FF#01".parse().unwrap()).unwrap();
    let mut counts = std::collections::BTreeMap::<u16, usize>::new();
    let mut checked = 0;
    loop {
        let l = lines.recv_timeout(WAIT).expect("candump output");
        if l.contains("7FF#01") {
            break;
        }
        let (t, f) = Frame::parse_candump_line(&l).unwrap();
        if f.id() == 0x7FF {
            continue;
        }
        assert!(t.is_some(), "{l}");
        let rx = decode(&f).unwrap_or_else(|e| panic!("{l}: {e}"));
        *counts.entry(f.id()).or_default() += 1;
        if let Msg::Sensor(s) = rx.msg {
            assert_eq!(dbc_signal(&dbc, &f, "Force"), s.force_n, "{l}");
            let mm = dbc_signal(&dbc, &f, "Position");
            assert!((mm * 1e-3 - s.position_m).abs() < 1e-12, "{l}");
            checked += 1;
        }
        if let Msg::ValveCmd(v) = rx.msg {
            let name = if v.pair == 0 { "Spool1" } else { "Spool3" };
            assert!(
                (dbc_signal(&dbc, &f, name) - v.spool[0]).abs() < 1e-12,
                "{l}"
            );
        }
    }
    let _ = dump.kill();
    let _ = dump.wait();
    emu.stop();
    let want: Vec<(u16, usize)> = [
        0x080, 0x0A0, 0x0A1, 0x0B0, 0x101, 0x102, 0x103, 0x104, 0x110,
    ]
    .into_iter()
    .map(|id| (id, 100))
    .collect();
    assert_eq!(counts.into_iter().collect::<Vec<_>>(), want);
    assert_eq!(checked, 400);
}

#[test]
fn a_missing_or_down_interface_is_reported_as_such() {
    let Some(_bus) = vcan() else { return };
    let run = |iface: &str| {
        let o = Command::new(FINSIM)
            .args(["can", "--iface", iface])
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (code, err) = run("vcan9");
    assert_eq!(code, Some(2));
    assert!(err.contains("CAN interface vcan9 does not exist"), "{err}");
    let ip = |state: &str| {
        let ok = Command::new("ip")
            .args(["link", "set", IFACE, state])
            .status();
        ok.map(|s| s.success()).unwrap_or(false)
    };
    if !ip("down") {
        eprintln!("not allowed to take {IFACE} down here: the down case is not checked");
        return;
    }
    let (code, err) = run(IFACE);
    assert!(ip("up"), "could not bring {IFACE} back up");
    assert_eq!(code, Some(2));
    assert!(err.contains("CAN interface vcan0 is down"), "{err}");
}

#[test]
fn error_frames_are_surfaced_with_their_class() {
    use socketcan::{CanErrorFrame, CanFrame, CanSocket, Socket};
    let Some(_bus) = vcan() else { return };
    let mut bus = SocketBus::open(IFACE, &LISTEN_IDS).unwrap();
    let raw = CanSocket::open(IFACE).unwrap();
    // CAN_ERR_CRTL | CAN_ERR_BUSOFF, as a controller reports going bus-off
    let e = CanErrorFrame::new_error(0x0044, &[0; 8]).unwrap();
    raw.write_frame(&CanFrame::Error(e)).unwrap();
    match bus.recv(Instant::now() + WAIT).unwrap() {
        Some(RxEvent::Error(e)) => {
            assert_eq!(e.class & 0x1FFF_FFFF, 0x0044);
            assert_eq!(e.classes().collect::<Vec<_>>(), ["controller", "bus-off"]);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn real_time_mode_runs_on_the_wall_clock() {
    let Some(_bus) = vcan() else { return };
    let emu = Proc::emu(&[]);
    let mut c = Client::new();
    // commands for two cycles (whether they keep the driver active here depends on how fast
    // this machine is: not asserted)
    c.cycle(Some(0.1), 6);
    c.cycle(Some(0.1), 6);
    // no command for at least 200 ms of wall time (ten times the watchdog's 20 ms), and no
    // SYNC either: the driver trips on its own clock
    std::thread::sleep(Duration::from_millis(200));
    let s = valve_status(&c.cycle(None, 6));
    assert_eq!((s.wd_tripped, s.active), ([true; 4], [false; 4]));
    let summary = emu.stop();
    // the plant advanced with the wall clock: at least the 200 ms slept
    let t: f64 = summary
        .split("stopped at t = ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(t >= 0.2, "{summary}");
    // both command pairs tripped (more trips if this machine was too slow before the silence)
    let trips: u32 = summary
        .split(" watchdog trips")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(trips >= 2, "{summary}");
}
