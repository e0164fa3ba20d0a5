//! "time is honest": the daemon's real loop ([`run`]) on a virtual clock,
//! against the in-process emulator whose plant runs on through every skipped period, with
//! stalls of 1, 3 and 10 periods injected. After each the valve command moves no more than
//! it does in an ordinary cycle (and never beyond the slew limit), the references stay
//! continuous, and the estimators stay honest: the velocity the daemon publishes follows the
//! plant's, the force tracking error does not jump.

use std::cell::Cell;
use std::rc::Rc;
use std::time::{Duration, Instant};

use finforce::can::bus::{BusError, CanBus, RxEvent};
use finforce::can::codec::Msg;
use finforce::can::{decode, Frame};
use finforce::contract::CycleState;
use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run, Clock, Control, Daemon, Params, Publisher};
use finforce::emu::{EmuConfig, Emulator, LocalBus, Watchdog};
use finforce::model::presets;

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");
const PERIOD_S: f64 = 0.0025;
/// Stall after these cycles, by this many whole periods.
const STALLS: [(u64, u32); 3] = [(1200, 1), (1500, 3), (1800, 10)];
const CYCLES: u64 = 2100;

/// CLOCK_MONOTONIC made up: sleeping jumps to the deadline, nothing else passes time.
struct VirtualClock {
    origin: Instant,
    t: Rc<Cell<f64>>,
}

impl Clock for VirtualClock {
    fn now(&mut self) -> Instant {
        self.origin + Duration::from_secs_f64(self.t.get())
    }
    fn sleep_until(&mut self, t: Instant) {
        let at = t.saturating_duration_since(self.origin).as_secs_f64();
        self.t.set(self.t.get().max(at));
    }
    fn receive_deadline(&mut self, sync: Instant, nominal: Duration) -> Instant {
        sync + nominal
    }
    fn lockstep(&self) -> bool {
        false
    }
}

/// Keeps every state; after the cycles of [`STALLS`] the clock jumps, as if that cycle had
/// been held up (preempted, paged in) for so many periods and a half.
struct StallingPublisher {
    t: Rc<Cell<f64>>,
    states: Vec<CycleState>,
}

impl Publisher for StallingPublisher {
    fn publish(&mut self, s: &CycleState) {
        self.states.push(*s);
        if let Some(&(_, k)) = STALLS.iter().find(|(c, _)| *c == s.cycle) {
            self.t.set(self.t.get() + (f64::from(k) + 0.5) * PERIOD_S);
        }
    }
}

/// The emulator's plant follows the virtual clock: the periods no SYNC marked still pass.
/// Records the plant's true rod velocities at each SYNC.
struct TimedBus {
    bus: LocalBus,
    t: Rc<Cell<f64>>,
    last_sync: Option<f64>,
    true_v: Vec<[f64; 4]>,
}

impl CanBus for TimedBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if let Ok(rx) = decode(frame) {
            if let Msg::Sync(_) = rx.msg {
                let now = self.t.get();
                if let Some(last) = self.last_sync {
                    // (the final neutral cycle follows the last at once)
                    let skipped = ((now - last) / PERIOD_S).round().max(1.0) as u32 - 1;
                    self.bus.emulator_mut().skip_periods(skipped, PERIOD_S);
                }
                self.last_sync = Some(now);
                self.bus.send(frame)?;
                let st = self.bus.emulator().plant_state();
                self.true_v.push(std::array::from_fn(|n| st.v(n)));
                return Ok(());
            }
        }
        self.bus.send(frame)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<RxEvent>, BusError> {
        self.bus.recv(deadline)
    }
    fn drain(&mut self) -> Result<usize, BusError> {
        self.bus.drain()
    }
}

struct Run {
    states: Vec<CycleState>,
    true_v: Vec<[f64; 4]>,
    slew_per_cycle: f64,
}

fn run_with_stalls() -> Run {
    // the example with a gentle swim: its full wave pushes link 3's spring into the soft
    // position limit, whose neutral commands would hide what a stall does
    let text = EXAMPLE.replace(
        "amp_deg = [4.0, 6.0, 0.0, 12.0]",
        "amp_deg = [1.0, 1.5, 0.0, 3.0]",
    );
    assert_ne!(text, EXAMPLE);
    let cfg = Config::from_toml(&text, "finforced.toml").unwrap();
    assert_eq!(cfg.rate_hz, 1.0 / PERIOD_S);
    let slew_per_cycle = cfg.safety.slew_per_s * PERIOD_S;
    let emu = Emulator::new(
        presets::load("vcuuv").unwrap(),
        EmuConfig {
            // a 10-period stall is 25 ms: longer than the real driver's 20 ms watchdog, whose
            // trip is a fault of its own (tests/daemon.rs); here the controller is under test
            watchdog: Watchdog {
                syncs: 16,
                ..Watchdog::DEFAULT
            },
            ..EmuConfig::lockstep(1)
        },
    );
    let t = Rc::new(Cell::new(0.0));
    let mut bus = TimedBus {
        bus: LocalBus::new(emu),
        t: t.clone(),
        last_sync: None,
        true_v: vec![],
    };
    let origin = Instant::now();
    let mut clock = VirtualClock {
        origin,
        t: t.clone(),
    };
    let mut publ = StallingPublisher { t, states: vec![] };
    let mut d = Daemon::new(Box::new(Params::build(&cfg).unwrap()), origin);
    let ctl = Control::default();
    let sum = run(&mut d, &mut bus, &mut clock, &mut publ, &ctl, Some(CYCLES));
    let skipped: u64 = STALLS.iter().map(|&(_, k)| u64::from(k)).sum();
    assert_eq!(
        sum.overruns, skipped,
        "the loop counts every skipped period"
    );
    Run {
        states: publ.states,
        true_v: bus.true_v,
        slew_per_cycle,
    }
}

/// The largest change of `f` from one cycle to the next over `cycles`.
fn max_step(
    states: &[CycleState],
    cycles: std::ops::Range<usize>,
    f: impl Fn(&CycleState) -> f64,
) -> f64 {
    cycles
        .map(|c| (f(&states[c]) - f(&states[c - 1])).abs())
        .fold(0.0, f64::max)
}

#[test]
fn skipped_periods_neither_kick_the_valve_nor_break_the_references_or_the_estimates() {
    let r = run_with_stalls();
    let s = &r.states;
    assert!(
        s.iter().all(|st| st.links.iter().all(|l| l.fault == 0)),
        "no fault"
    );
    for &(c, k) in &STALLS {
        let c = c as usize;
        // the first cycle after the stall, and the 40 that follow
        let after = c + 1..c + 41;
        let before = c - 400..c;
        for n in 0..4 {
            let u = |st: &CycleState| st.links[n].u;
            let normal = max_step(s, before.clone(), u);
            let across = max_step(s, after.clone(), u);
            eprintln!(
                "{k} skipped: link {} valve step {across:.4} after, {normal:.4} before",
                n + 1
            );
            assert!(
                across <= r.slew_per_cycle + 1e-12,
                "link {}: {across} beyond the slew limit",
                n + 1
            );
            assert!(
                across <= 1.5 * normal + 0.02,
                "link {} after {k} skipped: valve step {across:.3}, ordinary cycles {normal:.3}",
                n + 1
            );
            // the swim references are functions of the daemon's time base: one period's step;
            // the spring's `-Ks (x - x0)` follows the rod, which moved for k + 1 periods
            let reference = |st: &CycleState| st.links[n].reference;
            let normal = max_step(s, before.clone(), reference);
            let across = max_step(s, after.clone(), reference);
            let (periods, slack) = if n == 2 {
                (f64::from(k + 1), 5.0)
            } else {
                (1.0, 1e-6)
            };
            assert!(
                across <= 1.5 * periods * normal + slack,
                "link {} after {k} skipped: reference step {across:.3e}, ordinary {normal:.3e}",
                n + 1
            );
        }
        // link 3's velocity estimate against the plant's true rod velocity
        let v_err = |range: std::ops::Range<usize>| {
            range
                .map(|i| (s[i].links[2].velocity_m_s - r.true_v[i][2]).abs())
                .fold(0.0, f64::max)
        };
        let (normal, across) = (v_err(before.clone()), v_err(after.clone()));
        eprintln!(
            "{k} skipped: link 3 velocity error {across:.4} m/s after, {normal:.4} m/s before"
        );
        assert!(
            across <= 2.0 * normal + 1e-3,
            "after {k} skipped: velocity error {across:.4} m/s, ordinary {normal:.4} m/s"
        );
        let e = |range: std::ops::Range<usize>| {
            range
                .map(|i| s[i].links[2].error_n.abs())
                .fold(0.0, f64::max)
        };
        let (normal, across) = (e(before), e(after));
        eprintln!("{k} skipped: link 3 force error {across:.1} N after, {normal:.1} N before");
        assert!(
            across <= 2.0 * normal + 5.0,
            "after {k} skipped: force error {across:.1} N, ordinary {normal:.1} N"
        );
    }
}
