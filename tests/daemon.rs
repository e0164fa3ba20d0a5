//! The daemon's loop in-process against the lock-step emulator ([`LocalBus`]): tracking equal
//! to the offline simulator's, and each emulator fault answered by the documented reaction.
//! Across a real vcan0 and as a process: `tests/vcan.rs`.

use std::time::{Duration, Instant};

#[path = "support/example.rs"]
mod example;

use finforce::can::codec::Msg;
use finforce::can::decode;
use finforce::contract::CycleState;
use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run, run_cycle, Control, Daemon, LockstepClock, Params};
use finforce::daemon::fault::{FaultCode, Requests};
use finforce::emu::{EmuConfig, Emulator, FaultSpec, LocalBus, Watchdog};
use finforce::model::presets;
use finforce::sim::{run_on, scenario};

use example::EXAMPLE;

/// The example configuration with the neighbours held still (as `finsim run`'s scenarios).
fn still_config() -> Config {
    Config::from_toml(&example::still(), "test").unwrap()
}

fn emulator(seed: u64, faults: &[&str]) -> Emulator {
    Emulator::new(
        presets::load("vcuuv").unwrap(),
        EmuConfig {
            lockstep: true,
            seed,
            faults: faults
                .iter()
                .map(|f| f.parse::<FaultSpec>().unwrap())
                .collect(),
            watchdog: Watchdog::DEFAULT,
        },
    )
}

fn run_daemon(cfg: &Config, faults: &[&str], cycles: u64) -> (Vec<CycleState>, LocalBus) {
    let mut bus = LocalBus::new(emulator(1, faults));
    bus.record = true;
    let mut d = Daemon::new(Box::new(Params::build(cfg).unwrap()), Instant::now());
    let mut clock = LockstepClock {
        timeout: Duration::from_millis(1),
    };
    let mut states: Vec<CycleState> = vec![];
    let ctl = Control::default();
    run(
        &mut d,
        &mut bus,
        &mut clock,
        &mut states,
        &ctl,
        Some(cycles),
    );
    (states, bus)
}

#[test]
fn daemon_spring_tracks_as_the_offline_simulator() {
    let mut scn = scenario::by_name("spring-1.0hz").unwrap();
    // the example configuration's controller
    scn.controller = finforce::control::force::ControllerKind::Arc;
    // the reports' run: 20 s, judged after 5 s. Two runs of a noisy closed loop that differ
    // by a rounding drift apart, so the RMS errors of a short window differ by chance: over
    // 5 s after 3 s they were 1.3 % apart, over 15 s after 5 s 0.5 %, over 75 s 0.2 %
    scn.duration_s = 20.0;
    scn.settle_s = 5.0;
    let plant = presets::load(&scn.plant).unwrap();
    let off = run_on(&scn, &plant).unwrap();
    let (states, _) = run_daemon(&still_config(), &[], 8000);
    let settle = 2000;
    let mut se_off = 0.0;
    let mut se_d = 0.0;
    let mut max_du = 0.0f64;
    for (o, st) in off.samples.iter().zip(&states).skip(settle) {
        let s = &st.links[2];
        se_off += (o.f_ref - o.force_meas_n).powi(2);
        se_d += (s.reference - s.force_n).powi(2);
        max_du = max_du.max((o.u - s.u).abs());
    }
    let n = (8000 - settle) as f64;
    let (r_off, r_d) = ((se_off / n).sqrt(), (se_d / n).sqrt());
    println!("offline {r_off:.3} N, daemon {r_d:.3} N, max du {max_du:.2e}");
    // the daemon soft-starts (its commands fade in over 0.25 s) and rounds its commands to
    // the wire's 1/32767, which arc's observer and adaptation carry on: the two agree to 1 %
    // (the bound) and their commands within a few hundredths
    assert!((r_d - r_off).abs() < 1e-2 * r_off, "{r_off} {r_d}");
    assert!(max_du < 0.05, "{max_du}");
}

/// The daemon's cycle driven by hand, with the emulator in lock-step behind a LocalBus.
struct Rig {
    d: Daemon,
    bus: LocalBus,
    clock: LockstepClock,
    states: Vec<CycleState>,
}

impl Rig {
    fn new(cfg: &Config, faults: &[&str]) -> Self {
        let mut bus = LocalBus::new(emulator(1, faults));
        bus.record = true;
        Self {
            d: Daemon::new(Box::new(Params::build(cfg).unwrap()), Instant::now()),
            bus,
            clock: LockstepClock {
                timeout: Duration::from_millis(1),
            },
            states: vec![],
        }
    }

    fn step(&mut self, req: Requests) -> CycleState {
        let now = Instant::now();
        let r = run_cycle(
            &mut self.d,
            &mut self.bus,
            &mut self.clock,
            &mut self.states,
            req,
            now,
            false,
        );
        self.bus.trace.retain(|f| matches!(f.id(), 0x0A0 | 0x0A1));
        r.state
    }

    fn run(&mut self, cycles: usize) {
        for _ in 0..cycles {
            self.step(Requests::default());
        }
    }

    /// The last valve command for link `n` on the wire: (spool, enabled).
    fn wire(&self, n: usize) -> (f64, bool) {
        let want = if n < 2 { 0x0A0 } else { 0x0A1 };
        let f = self
            .bus
            .trace
            .iter()
            .rev()
            .find(|f| f.id() == want)
            .unwrap();
        match decode(f).unwrap().msg {
            Msg::ValveCmd(v) => (v.spool[n % 2], v.enable[n % 2]),
            m => panic!("{m:?}"),
        }
    }

    /// First cycle at which link `n` reports a fault.
    fn fault_cycle(&self, n: usize) -> Option<(usize, u8)> {
        self.states
            .iter()
            .position(|s| s.links[n].fault != 0)
            .map(|k| (k, self.states[k].links[n].fault))
    }
}

/// Each fault starts at t = 1 s (cycle 400); its reaction must come within the documented
/// number of cycles, and the link's valve command on the wire is neutral from then on.
#[test]
fn each_emulator_fault_gets_its_documented_reaction() {
    let cfg = still_config();
    let fail = cfg.faults.input_fail_cycles as usize;
    let stuck = cfg.faults.stuck_cycles as usize;
    let cases: [(&str, &[usize], FaultCode, usize); 10] = [
        (
            "drop:link=3,at=1.0,count=2",
            &[2],
            FaultCode::SensorMissing,
            fail,
        ),
        ("bad-crc:link=2,at=1.0", &[1], FaultCode::BadCrc, fail),
        // the first frozen frame still carries its own cycle's counter
        (
            "frozen-counter:link=1,at=1.0",
            &[0],
            FaultCode::CounterStuck,
            fail + 1,
        ),
        (
            "out-of-range:link=4,at=1.0",
            &[3],
            FaultCode::OutOfRange,
            fail,
        ),
        (
            "stuck:link=3,at=1.0",
            &[2],
            FaultCode::SensorStuck,
            stuck + 1,
        ),
        (
            "silence:at=1.0",
            &[0, 1, 2, 3],
            FaultCode::SensorMissing,
            fail,
        ),
        (
            "bad-crc:frame=hpu,at=1.0",
            &[0, 1, 2, 3],
            FaultCode::HpuLowPressure,
            fail,
        ),
        // the valve driver supervised: its status missing, corrupt or frozen faults every link
        (
            "drop:frame=valve-status,at=1.0,count=5",
            &[0, 1, 2, 3],
            FaultCode::ValveDriverSilent,
            fail,
        ),
        (
            "bad-crc:frame=valve-status,at=1.0",
            &[0, 1, 2, 3],
            FaultCode::ValveDriverSilent,
            fail,
        ),
        (
            "frozen-counter:frame=valve-status,at=1.0",
            &[0, 1, 2, 3],
            FaultCode::ValveDriverSilent,
            fail + 1,
        ),
    ];
    for (spec, links, code, within) in cases {
        let mut rig = Rig::new(&cfg, &[spec]);
        rig.run(400 + within + 60);
        for &n in links {
            let (k, c) = rig
                .fault_cycle(n)
                .unwrap_or_else(|| panic!("{spec}: no fault"));
            assert_eq!(c, code as u8, "{spec}: link {}", n + 1);
            // t = 1 s is SYNC 400 or 401 by the emulator's accumulated float time
            assert!((400..=401 + within).contains(&k), "{spec}: at cycle {k}");
            assert_eq!(rig.wire(n), (0.0, false), "{spec}: neutral on the wire");
            assert!(
                rig.states[k..].iter().all(|s| s.links[n].u == 0.0),
                "{spec}"
            );
        }
        for n in (0..4).filter(|n| !links.contains(n)) {
            assert_eq!(
                rig.fault_cycle(n),
                None,
                "{spec}: link {} unaffected",
                n + 1
            );
            assert!(rig.wire(n).1, "{spec}: link {} still driving", n + 1);
        }
    }
}

#[test]
fn one_lost_frame_is_tolerated() {
    let mut rig = Rig::new(&still_config(), &["drop:link=3,at=1.0,count=1"]);
    rig.run(600);
    assert_eq!(rig.fault_cycle(2), None);
    assert_eq!(rig.states[401].links[2].checks.missing, 1);
}

#[test]
fn hpu_pressure_loss_faults_every_link() {
    let mut rig = Rig::new(&still_config(), &["hpu-loss:at=1.0,to-mpa=1,tau=0.05"]);
    rig.run(700);
    let below = rig.states.iter().position(|s| s.supply_pa < 5.0e6).unwrap();
    for n in 0..4 {
        let (k, c) = rig.fault_cycle(n).unwrap();
        assert_eq!(c, FaultCode::HpuLowPressure as u8);
        assert!((below..=below + 2).contains(&k), "{k} vs {below}");
        assert_eq!(rig.wire(n), (0.0, false));
    }
}

#[test]
fn a_reset_brings_the_link_back_only_once_the_fault_has_cleared() {
    let mut rig = Rig::new(&still_config(), &["bad-crc:link=3,at=1.0,for=0.1"]);
    rig.run(420);
    assert_eq!(rig.states[419].links[2].fault, FaultCode::BadCrc as u8);
    let reset = Requests {
        estop: false,
        reset: 1 << 2,
    };
    // during the fault: refused
    let s = rig.step(reset);
    assert_eq!(s.links[2].fault, FaultCode::BadCrc as u8);
    rig.run(100);
    assert_eq!(
        rig.wire(2),
        (0.0, false),
        "latched although the inputs are good again"
    );
    let s = rig.step(reset);
    assert_eq!(s.links[2].fault, 0);
    rig.run(200);
    let (u, en) = rig.wire(2);
    assert!(en && u != 0.0, "driving again: {u}");
}

#[test]
fn estop_neutralises_every_link_until_a_full_reset() {
    let mut rig = Rig::new(&still_config(), &[]);
    rig.run(100);
    let s = rig.step(Requests {
        estop: true,
        reset: 0,
    });
    assert_eq!(s.estop, 1);
    for n in 0..4 {
        assert_eq!(rig.wire(n), (0.0, false));
    }
    rig.run(10);
    rig.step(Requests {
        estop: false,
        reset: 0x0F,
    });
    rig.run(100);
    assert!((0..4).all(|n| rig.wire(n).1));
}

#[test]
fn a_swim_change_mid_run_keeps_the_position_references_continuous() {
    let cfg = Config::from_toml(EXAMPLE, "test").unwrap();
    let mut rig = Rig::new(&cfg, &[]);
    rig.run(437);
    let mut faster = cfg.clone();
    faster.swim.freq_hz = 2.0;
    faster.swim.amp_deg = [6.0, 3.0, 0.0, 10.0];
    rig.d.apply(Box::new(Params::build(&faster).unwrap()));
    rig.run(800);
    // each link's largest step across the change is that of a continuous wave; the wave's
    // phase jumping to the new frequency's would step by millimetres
    let step = |k: usize, n: usize| {
        (rig.states[k + 1].links[n].reference - rig.states[k].links[n].reference).abs()
    };
    for n in [0, 1, 3] {
        let max_over = |r: std::ops::Range<usize>| r.map(|k| step(k, n)).fold(0.0, f64::max);
        // the swing before (1 Hz) and after (2 Hz), from their steady steps A w dt
        let w = std::f64::consts::TAU;
        let (a1, a2) = (
            max_over(100..430) / (w * 2.5e-3),
            max_over(800..1230) / (2.0 * w * 2.5e-3),
        );
        // the new frequency at once, the amplitude ramping: at most the larger swing at 2 Hz
        let bound = 1.05 * a1.max(a2) * 2.0 * w * 2.5e-3;
        let across = max_over(430..800);
        assert!(
            across <= bound,
            "link {}: {across} m across the change, at most {bound} m",
            n + 1
        );
    }
}

#[test]
fn a_second_spring_change_during_the_blend_starts_from_the_blended_reference() {
    let cfg = still_config();
    let mut rig = Rig::new(&cfg, &[]);
    rig.run(800);
    let mut stiffer = cfg.clone();
    stiffer.link[2].ks_n_per_m = 40_000.0;
    stiffer.link[2].x0_mm = 2.0;
    let mut softer = cfg.clone();
    softer.link[2].ks_n_per_m = 5_000.0;
    softer.link[2].x0_mm = -2.0;
    rig.d.apply(Box::new(Params::build(&stiffer).unwrap()));
    // a quarter of the way through the first blend (0.25 s = 100 cycles), the second
    rig.run(25);
    rig.d.apply(Box::new(Params::build(&softer).unwrap()));
    rig.run(400);
    let step =
        |k: usize| (rig.states[k + 1].links[2].reference - rig.states[k].links[2].reference).abs();
    let max_over = |r: std::ops::Range<usize>| r.map(step).fold(0.0, f64::max);
    let (before, across) = (max_over(400..799), max_over(799..1200));
    eprintln!(
        "spring reference: largest step {across:.2} N across two changes, {before:.2} N before"
    );
    // each blend moves the reference by at most |F_new - F_old| / 100 per cycle (a few N
    // here); restarting the second one from the first's target would step by tens of N
    assert!(
        across <= before + 3.0,
        "{across} N across the changes, {before} N before"
    );
    assert!(rig.states.iter().all(|s| s.links[2].fault == 0));
}

/// The still example with every link but link 3 off and link 3 running an experiment that
/// then returns to its spring.
fn experiment_config(duration_s: f64) -> Config {
    let mut cfg = still_config();
    for n in [0, 1, 3] {
        cfg.link[n].mode = finforce::contract::LinkMode::Off;
    }
    let exp = finforce::daemon::ident::IdentConfig::from_excitation(
        finforce::control::excitation::ExcitationConfig {
            duration_s,
            ..Default::default()
        },
    );
    finforce::sim::ident_run::with_experiment(&cfg, 2, exp)
}

#[test]
fn an_experiment_drives_the_valve_then_returns_to_the_spring() {
    use finforce::contract::IdentStatus;
    let mut rig = Rig::new(&experiment_config(2.0), &[]);
    rig.run(400);
    let s = rig.states.last().unwrap();
    assert_eq!(s.links[2].mode, 4, "ident");
    assert_eq!(s.links[2].ident.status, IdentStatus::Running as u8);
    // the command is the excitation on the hold, within the amplitude and the hold's share
    assert!(rig
        .states
        .iter()
        .any(|s| s.links[2].ident.excitation.abs() > 0.02));
    let (u, en) = rig.wire(2);
    assert!(en && u.abs() < 0.4, "{u}");
    rig.run(500);
    let s = rig.states.last().unwrap();
    assert_eq!(s.links[2].ident.status, IdentStatus::Done as u8);
    assert_eq!(s.links[2].mode, 3, "back in its spring");
    assert!(rig.wire(2).1);
}

#[test]
fn a_fault_ends_an_experiment_neutral_and_a_reset_brings_the_spring_back() {
    use finforce::contract::IdentStatus;
    let mut rig = Rig::new(&experiment_config(20.0), &["bad-crc:link=3,at=2.0,for=0.1"]);
    rig.run(900);
    let s = rig.states.last().unwrap();
    assert_eq!(s.links[2].fault, FaultCode::BadCrc as u8);
    assert_eq!(
        s.links[2].ident.status,
        IdentStatus::AbortedFault as u8,
        "{}",
        IdentStatus::from_code(s.links[2].ident.status)
            .unwrap()
            .name()
    );
    assert_eq!(rig.wire(2), (0.0, false), "neutral");
    // ended within the cycles the fault logic takes to latch
    let at = rig
        .states
        .iter()
        .position(|s| s.links[2].ident.status == IdentStatus::AbortedFault as u8)
        .unwrap();
    let (latched, _) = rig.fault_cycle(2).unwrap();
    assert!(at <= latched + 1, "ended at {at}, latched at {latched}");
    rig.step(Requests {
        estop: false,
        reset: 1 << 2,
    });
    rig.run(200);
    let s = rig.states.last().unwrap();
    assert_eq!(
        (s.links[2].fault, s.links[2].mode),
        (0, 3),
        "the spring again, no experiment"
    );
    assert!(rig.wire(2).1);
}

#[test]
fn a_neighbour_whose_sensor_fails_leaves_the_spring_tracking() {
    // link 3's spring on arc with the coupling feedforward (the whole-chain observer, fed by
    // every link's load cell and DVRT); link 4's sensor frames stop for good at 2 s: the link
    // faults, and the chain's model of it is stale. The spring must not notice.
    let cycles = 3200;
    let rms = |states: &[CycleState]| {
        let tail = &states[1600..];
        let se: f64 = tail
            .iter()
            .map(|s| (s.links[2].reference - s.links[2].force_n).powi(2))
            .sum();
        (se / tail.len() as f64).sqrt()
    };
    let (clean, _) = run_daemon(&still_config(), &[], cycles);
    let (failed, _) = run_daemon(
        &still_config(),
        &["drop:link=4,at=2.0,count=1000000"],
        cycles,
    );
    let last = failed.last().unwrap();
    assert_ne!(last.links[3].fault, 0, "link 4 faulted");
    assert_eq!(last.links[2].fault, 0, "link 3 runs on");
    let (a, b) = (rms(&clean), rms(&failed));
    println!(
        "link 3's spring from 4 s: {a:.3} N without the fault, {b:.3} N with link 4's sensor gone"
    );
    // measured 1.25 N clean, 1.31 N with link 4 gone (the load cell's 1 N is in both): the
    // spring holds within a fifth of the clean run
    assert!(b < 1.2 * a, "{a} {b}");
}

/// The largest cycle-to-cycle step of link `n`'s valve command and of its measured rod force
/// over cycles `r` of `states`.
fn largest_steps(states: &[CycleState], n: usize, r: std::ops::Range<usize>) -> (f64, f64) {
    r.map(|k| {
        let (a, b) = (&states[k].links[n], &states[k + 1].links[n]);
        ((b.u - a.u).abs(), (b.force_n - a.force_n).abs())
    })
    .fold((0.0, 0.0), |(u, f), (du, df)| (u.max(du), f.max(df)))
}

#[test]
fn a_link_changes_between_position_mode_and_a_spring_on_the_swim_wave_without_a_step() {
    use finforce::contract::LinkMode;
    use finforce::control::spring::RestPoint;
    // the example's wave with link 3 on it too, in position mode
    let mut cfg = Config::from_toml(EXAMPLE, "test").unwrap();
    cfg.swim.amp_deg[2] = 8.0;
    cfg.link[2].mode = LinkMode::Position;
    let mut spring = cfg.clone();
    let l = &mut spring.link[2];
    l.mode = LinkMode::Spring;
    l.x0 = RestPoint::Swim;
    l.ks_n_per_m = 40_000.0;
    (l.x0_mm, l.x0_amp_mm, l.x0_freq_hz) = (0.0, 0.0, 0.0);
    let mut stiffer = spring.clone();
    stiffer.link[2].ks_n_per_m = 80_000.0;
    let mut rig = Rig::new(&cfg, &[]);
    rig.run(1200);
    for next in [&spring, &stiffer, &cfg] {
        rig.d.apply(Box::new(Params::build(next).unwrap()));
        rig.run(800);
    }
    let s = &rig.states;
    // each mode's own largest steps once settled (arc's friction switch steps the command at
    // every reversal of the rod), against the steps in the 40 cycles after each change
    let settled = |end: usize| largest_steps(s, 2, end - 400..end - 1);
    let (position, spring_40k, spring_80k) = (settled(1199), settled(1999), settled(2799));
    let after_position_again = largest_steps(s, 2, 3200..3599);
    for (what, at, (old, new)) in [
        (
            "position -> spring on the wave",
            1199,
            (position, spring_40k),
        ),
        ("a stiffer spring", 1999, (spring_40k, spring_80k)),
        (
            "spring -> position",
            2799,
            (spring_80k, after_position_again),
        ),
    ] {
        let (du, df) = largest_steps(s, 2, at..at + 40);
        let (u_lim, f_lim) = (1.5 * old.0.max(new.0), 1.5 * old.1.max(new.1));
        eprintln!(
            "{what}: largest steps {du:.4} of u and {df:.1} N across it (each mode's own: \
             {:.4} / {:.4}, {:.1} / {:.1} N)",
            old.0, new.0, old.1, new.1
        );
        assert!(du <= u_lim, "{what}: u steps by {du}, at most {u_lim}");
        assert!(
            df <= f_lim,
            "{what}: force steps by {df} N, at most {f_lim}"
        );
    }
    assert!(s.iter().all(|st| st.links.iter().all(|l| l.fault == 0)));
}
