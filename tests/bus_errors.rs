//! Bus errors never end the loop, in-process: the daemon's own `run_cycle`
//! against the lock-step emulator behind a bus that fails on command. Each error is counted
//! by kind, the cycle's inputs are missing and the fault logic takes the links down, a broken
//! socket is reopened about once a second, and after the bus is back a reset brings the links
//! back. Across a real vcan0 (interface down and up, deleted and re-added): `tests/vcan`.

use std::time::{Duration, Instant};

use finforce::can::bus::{BusError, CanBus, IfName, RxEvent};
use finforce::can::Frame;
use finforce::contract::CycleState;
use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run_cycle, Daemon, LockstepClock, Params};
use finforce::daemon::fault::{FaultCode, Requests};
use finforce::emu::{EmuConfig, Emulator, LocalBus, Watchdog};
use finforce::model::presets;

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");

/// How the bus fails.
#[derive(Clone, Copy, PartialEq)]
enum Failure {
    None,
    /// `ENETDOWN` on every send and receive.
    Down,
    /// `ENOBUFS` on every send.
    QueueFull,
}

/// The in-process emulator behind a bus that fails on command and counts reopens.
struct Flaky {
    inner: LocalBus,
    failure: Failure,
    reopens: u32,
}

fn iface() -> IfName {
    IfName::new("vcan0").unwrap()
}

impl CanBus for Flaky {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        match self.failure {
            Failure::None => self.inner.send(frame),
            Failure::Down => Err(BusError::InterfaceDown { iface: iface() }),
            Failure::QueueFull => Err(BusError::TxQueueFull { iface: iface() }),
        }
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<RxEvent>, BusError> {
        match self.failure {
            Failure::Down => Err(BusError::InterfaceDown { iface: iface() }),
            _ => self.inner.recv(deadline),
        }
    }

    fn drain(&mut self) -> Result<usize, BusError> {
        self.inner.drain()
    }

    fn reopen(&mut self) -> Result<(), BusError> {
        self.reopens += 1;
        match self.failure {
            Failure::Down => Err(BusError::InterfaceDown { iface: iface() }),
            _ => Ok(()),
        }
    }
}

struct Rig {
    d: Daemon,
    bus: Flaky,
    clock: LockstepClock,
    states: Vec<CycleState>,
}

impl Rig {
    fn new() -> Self {
        let text = EXAMPLE.replace(
            "amp_deg = [4.0, 6.0, 0.0, 12.0]",
            "amp_deg = [0.0, 0.0, 0.0, 0.0]",
        );
        let cfg = Config::from_toml(&text, "test").unwrap();
        let emu = Emulator::new(
            presets::load("vcuuv").unwrap(),
            EmuConfig {
                lockstep: true,
                seed: 1,
                faults: vec![],
                watchdog: Watchdog::DEFAULT,
            },
        );
        Self {
            d: Daemon::new(Box::new(Params::build(&cfg).unwrap()), Instant::now()),
            bus: Flaky {
                inner: LocalBus::new(emu),
                failure: Failure::None,
                reopens: 0,
            },
            clock: LockstepClock {
                timeout: Duration::from_millis(1),
            },
            states: vec![],
        }
    }

    fn step(&mut self, req: Requests) -> CycleState {
        let now = Instant::now();
        run_cycle(
            &mut self.d,
            &mut self.bus,
            &mut self.clock,
            &mut self.states,
            req,
            now,
            false,
        )
        .state
    }

    fn run(&mut self, cycles: usize) -> CycleState {
        let mut s = CycleState::default();
        for _ in 0..cycles {
            s = self.step(Requests::default());
        }
        s
    }
}

const RESET_ALL: Requests = Requests {
    estop: false,
    reset: 0x0F,
};

#[test]
fn an_interface_down_for_a_while_faults_the_links_and_a_reset_brings_them_back() {
    let mut rig = Rig::new();
    let s = rig.run(400);
    assert!(s.links.iter().all(|l| l.fault == 0), "healthy before");
    assert_eq!(s.bus.errors(), 0);

    rig.bus.failure = Failure::Down;
    let s = rig.run(1000);
    // the loop ran every cycle, the links faulted on their missing inputs, valves neutral
    assert_eq!(s.cycle, 1399);
    assert!(
        s.links
            .iter()
            .all(|l| l.fault == FaultCode::SensorMissing as u8 && l.u == 0.0),
        "{:?}",
        s.links.map(|l| (l.fault, l.u))
    );
    // the SYNC and the valve and heartbeat frames refused every cycle: counted, by kind
    assert!(s.bus.interface_down >= 1000, "{:?}", s.bus);
    assert_eq!((s.bus.tx_queue_full, s.bus.other), (0, 0));
    assert_eq!(s.bus.broken, 1);
    // reopened once a second (400 cycles), from a second after the failure: at +400, +800
    assert_eq!(rig.bus.reopens, 2);
    assert_eq!((s.bus.reopened, s.bus.reopen_failed), (0, 2));

    rig.bus.failure = Failure::None;
    let s = rig.run(10);
    assert_eq!(s.bus.broken, 0, "the first clean cycle clears it");
    assert!(
        s.links.iter().all(|l| l.fault != 0),
        "latched until a reset"
    );
    rig.step(RESET_ALL);
    let s = rig.run(200);
    assert!(
        s.links.iter().all(|l| l.fault == 0 && l.input_ok == 1),
        "{:?}",
        s.links.map(|l| l.fault)
    );
    assert_eq!(rig.bus.reopens, 2);
}

#[test]
fn a_full_transmit_queue_is_counted_and_needs_no_reopen() {
    let mut rig = Rig::new();
    rig.run(400);
    rig.bus.failure = Failure::QueueFull;
    let s = rig.run(600);
    assert_eq!(s.cycle, 999);
    // no SYNC went out: nothing answered, the links faulted as missing
    assert!(s
        .links
        .iter()
        .all(|l| l.fault == FaultCode::SensorMissing as u8));
    assert!(s.bus.tx_queue_full >= 600, "{:?}", s.bus);
    assert_eq!((s.bus.interface_down, s.bus.broken), (0, 0));
    assert_eq!(rig.bus.reopens, 0);
    rig.bus.failure = Failure::None;
    rig.run(5);
    rig.step(RESET_ALL);
    let s = rig.run(200);
    assert!(s.links.iter().all(|l| l.fault == 0));
}
