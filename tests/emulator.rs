//! The emulator's nodes in-process ([`LocalBus`]): the loop over the DBC reproduces the
//! offline loop, the valve watchdog trips and recovers, and every fault flag shows on the
//! wire as what it says. The same behaviour across a real vcan0 is `tests/vcan.rs`.

use std::time::{Duration, Instant};

use finforce::can::bus::{CanBus, RxEvent};
use finforce::can::codec::{self, alive_of, Msg, Sync, ValveCmd};
use finforce::can::{decode, Frame, Rx, RxError};
use finforce::emu::{EmuConfig, Emulator, FaultSpec, LocalBus, Watchdog};
use finforce::model::presets;
use finforce::sim::metrics::rms_measured_error;
use finforce::sim::over_can::drive;
use finforce::sim::{run_on, scenario};

fn emulator(seed: u64, faults: &[&str]) -> Emulator {
    let faults = faults
        .iter()
        .map(|f| f.parse::<FaultSpec>().unwrap())
        .collect();
    Emulator::new(
        presets::load("vcuuv").unwrap(),
        EmuConfig {
            lockstep: true,
            seed,
            faults,
            watchdog: Watchdog::DEFAULT,
        },
    )
}

#[test]
fn loop_over_the_dbc_reproduces_the_offline_loop() {
    let mut scn = scenario::by_name("spring-1.0hz").unwrap();
    scn.duration_s = 6.0;
    scn.settle_s = 1.0;
    let plant = presets::load(&scn.plant).unwrap();
    let offline = run_on(&scn, &plant).unwrap();
    let mut bus = LocalBus::new(emulator(scn.seed, &[]));
    let over = drive(&scn, &plant, &mut bus, Duration::from_secs(1)).unwrap();
    assert_eq!(over.samples.len(), offline.samples.len());
    let (a, b) = (&offline.samples, &over.samples);
    let mut max_du = 0.0f64;
    let mut max_df = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        max_du = max_du.max((x.u - y.u).abs());
        max_df = max_df.max((x.force_meas_n - y.force_meas_n).abs());
    }
    let ra = rms_measured_error(a, scn.settle_s);
    let rb = rms_measured_error(b, scn.settle_s);
    println!("max du {max_du:.3e} max dF {max_df:.3} N, rms {ra:.3} vs {rb:.3} N");
    // the valve command is sent in steps of 1/32767, the load cell's 0.5 N steps are exact
    // in the DBC's 0.25 N: the runs differ by the command's rounding only
    assert!(max_du < 1e-3, "{max_du}");
    assert!(max_df <= 1.0, "{max_df}");
    assert!((ra - rb).abs() < 1e-3 * ra, "{ra} {rb}");
    assert!(ra > 1.0, "the comparison is not trivial: {ra}");
}

/// A minimal client of the nodes: one SYNC, every answer decoded.
struct Client {
    bus: LocalBus,
    cycle: u16,
}

impl Client {
    fn new(faults: &[&str]) -> Self {
        Self {
            bus: LocalBus::new(emulator(7, faults)),
            cycle: 0,
        }
    }

    /// SYNC, then the answers by identifier.
    fn sync(&mut self) -> Vec<(u16, Result<Rx, RxError>)> {
        let s = Msg::Sync(Sync {
            cycle: self.cycle,
            period_s: 2.5e-3,
        });
        self.bus.send(&codec::encode(&s, 0).unwrap()).unwrap();
        let mut out = vec![];
        while let Some(RxEvent::Frame(f)) = self.bus.recv(Instant::now()).unwrap() {
            out.push((f.frame.id(), decode(&f.frame)));
        }
        out
    }

    fn command(&mut self, u: f64) {
        for v in ValveCmd::pairs(&[u; 4], &[true; 4]) {
            let f = codec::encode(&Msg::ValveCmd(v), alive_of(self.cycle)).unwrap();
            self.bus.send(&f).unwrap();
        }
    }

    /// One full cycle with command `u` (or none).
    fn cycle(&mut self, u: Option<f64>) -> Vec<(u16, Result<Rx, RxError>)> {
        let r = self.sync();
        if let Some(u) = u {
            self.command(u);
        }
        self.cycle = self.cycle.wrapping_add(1);
        r
    }

    fn valve_status(r: &[(u16, Result<Rx, RxError>)]) -> codec::ValveStatus {
        r.iter()
            .find_map(|(_, x)| match x {
                Ok(Rx {
                    msg: Msg::ValveStatus(v),
                    ..
                }) => Some(*v),
                _ => None,
            })
            .expect("VALVE_STATUS")
    }
}

#[test]
fn every_sync_is_answered_with_six_valid_frames() {
    let mut c = Client::new(&[]);
    for k in 0..20u16 {
        let r = c.cycle(Some(0.0));
        let mut ids: Vec<u16> = r.iter().map(|(i, _)| *i).collect();
        ids.sort();
        assert_eq!(ids, [0x0B0, 0x101, 0x102, 0x103, 0x104, 0x110]);
        for (_, x) in &r {
            assert_eq!(x.as_ref().unwrap().alive, alive_of(k));
        }
    }
}

#[test]
fn valve_watchdog_trips_after_eight_silent_syncs_and_recovers() {
    let mut c = Client::new(&[]);
    let r = c.cycle(None);
    // not armed before the first command: neutral, not tripped
    assert_eq!(Client::valve_status(&r).active, [false; 4]);
    assert_eq!(Client::valve_status(&r).wd_tripped, [false; 4]);
    c.cycle(Some(0.3));
    assert_eq!(
        c.bus.emulator().applied(),
        [0.3_f64; 4].map(|u| (u * 32767.0).round() / 32767.0)
    );
    for _ in 0..8 {
        let r = c.cycle(None);
        assert_eq!(Client::valve_status(&r).wd_tripped, [false; 4]);
    }
    let r = c.cycle(None);
    let st = Client::valve_status(&r);
    assert_eq!((st.wd_tripped, st.active), ([true; 4], [false; 4]));
    assert_eq!(c.bus.emulator().applied(), [0.0; 4]);
    assert_eq!(c.bus.emulator().stats().watchdog_trips, 2);
    c.cycle(Some(0.1));
    let st = Client::valve_status(&c.cycle(Some(0.1)));
    assert_eq!((st.wd_tripped, st.active), ([false; 4], [true; 4]));
}

#[test]
fn a_command_with_a_stale_counter_does_not_feed_the_watchdog() {
    let mut c = Client::new(&[]);
    c.cycle(Some(0.2));
    for _ in 0..10 {
        c.sync();
        // always cycle 1's counter: frozen after the first, then never this cycle's
        for v in ValveCmd::pairs(&[0.2; 4], &[true; 4]) {
            let f = codec::encode(&Msg::ValveCmd(v), alive_of(1)).unwrap();
            c.bus.send(&f).unwrap();
        }
        c.cycle = c.cycle.wrapping_add(1);
    }
    let st = Client::valve_status(&c.cycle(None));
    assert_eq!(st.wd_tripped, [true; 4]);
    assert!(c.bus.emulator().stats().rx_counter >= 16);
}

fn errors_of(r: &[(u16, Result<Rx, RxError>)], id: u16) -> Vec<Result<Rx, RxError>> {
    r.iter()
        .filter(|(i, _)| *i == id)
        .map(|(_, x)| *x)
        .collect()
}

#[test]
fn drop_rate_and_burst() {
    let mut c = Client::new(&["drop:link=2,rate=0.5", "drop:link=3,at=0.0125,count=3"]);
    let mut seen2 = 0;
    let mut seen3 = vec![];
    for _ in 0..200 {
        let r = c.cycle(Some(0.0));
        seen2 += errors_of(&r, 0x102).len();
        seen3.push(errors_of(&r, 0x103).len());
    }
    assert!((70..130).contains(&seen2), "{seen2} of 200 with rate 0.5");
    // at = 5 periods: cycles 5, 6, 7 lost, all others there
    let lost: Vec<usize> = (0..200).filter(|&k| seen3[k] == 0).collect();
    assert_eq!(lost, [5, 6, 7]);
}

#[test]
fn bad_crc_frozen_counter_out_of_range() {
    let mut c = Client::new(&[
        "bad-crc:frame=hpu,at=0.005,count=2",
        "frozen-counter:link=1,at=0.005",
        "out-of-range:link=4,at=0.005,for=0.0025",
    ]);
    let rs: Vec<_> = (0..6).map(|_| c.cycle(Some(0.0))).collect();
    for (k, r) in rs.iter().enumerate() {
        let hpu = errors_of(r, 0x110);
        let s1 = errors_of(r, 0x101);
        let s4 = errors_of(r, 0x104);
        match k {
            0 | 1 => {
                assert!(hpu[0].is_ok() && s1[0].is_ok() && s4[0].is_ok());
            }
            _ => {
                assert_eq!(matches!(hpu[0], Err(RxError::Crc { .. })), k < 4, "{k}");
                // frozen at cycle 2's counter
                assert_eq!(s1[0].unwrap().alive, 2, "{k}");
                let oor = matches!(
                    s4[0],
                    Err(RxError::OutOfRange {
                        signal: "Force",
                        ..
                    })
                );
                assert_eq!(oor, k == 2, "{k}: {:?}", s4[0]);
            }
        }
    }
}

#[test]
fn stuck_sensor_repeats_its_reading_with_a_live_counter() {
    let mut c = Client::new(&["stuck:link=3,at=0.0025"]);
    let mut readings = vec![];
    for _ in 0..50 {
        let r = c.cycle(Some(0.05));
        let rx = errors_of(&r, 0x103)[0].unwrap();
        let Msg::Sensor(s) = rx.msg else { panic!() };
        readings.push((rx.alive, s.force_n, s.position_m));
    }
    assert!(readings[1..]
        .iter()
        .all(|r| (r.1, r.2) == (readings[1].1, readings[1].2)));
    assert!(readings.windows(2).all(|w| w[1].0 == (w[0].0 + 1) % 16));
    // the piston really moves meanwhile (u = 0.05 on every link)
    let x = c.bus.emulator().plant_state().x(2);
    assert!((x - readings[1].2).abs() > 1e-4, "{x}");
}

#[test]
fn silence_and_hpu_loss() {
    let mut c = Client::new(&[
        "silence:at=0.01,for=0.005",
        "hpu-loss:at=0.02,to-mpa=1,tau=0.05",
    ]);
    let mut counts = vec![];
    let mut supply = vec![];
    for _ in 0..200 {
        let r = c.cycle(Some(0.0));
        counts.push(r.len());
        if let Some(Ok(Rx {
            msg: Msg::Hpu(h), ..
        })) = errors_of(&r, 0x110).first()
        {
            supply.push(h.supply_pa);
        }
    }
    assert_eq!(&counts[3..7], &[6, 0, 0, 6]);
    assert!(supply[0] > 8.0e6, "{}", supply[0]);
    // 0.5 s after the loss, ten time constants: at 1 MPa
    assert!(
        (supply.last().unwrap() - 1.0e6).abs() < 0.05e6,
        "{:?}",
        supply.last()
    );
}

#[test]
fn delayed_frames_carry_their_delay() {
    let mut e = emulator(1, &["delay:link=2,ms=3"]);
    let s = codec::encode(
        &Msg::Sync(Sync {
            cycle: 0,
            period_s: 2.5e-3,
        }),
        0,
    )
    .unwrap();
    let reply = e.on_frame(&s, 0.0).unwrap();
    for out in reply.into_iter().flatten() {
        let want = if out.frame.id() == 0x102 { 3e-3 } else { 0.0 };
        assert_eq!(out.delay_s, want, "{}", out.frame);
    }
    // a frame that is not ours is counted, not fatal
    assert!(e.on_frame(&Frame::new(0x0A0, &[1]).unwrap(), 0.0).is_none());
    assert_eq!(e.stats().rx_other, 1);
}
