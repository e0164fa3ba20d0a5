//! The control cycle as one function, [`run_cycle`], generic over the bus, the
//! clock and the publisher, and the loop around it, [`run`]: absolute deadlines, overruns
//! counted and skipped (never made up in a burst), configuration swaps and operator requests
//! applied between two cycles, and a final neutral cycle on stop.
//!
//! After an overrun the next cycle knows how many periods were skipped ([`Daemon::skipped`]):
//! the estimators run through the real elapsed time (the observers predict through the gap
//! with the command the valve held), the references and the gate advance by one period, so
//! the reference stays continuous and the valve moves no more than in any cycle
//! (`tests/overrun.rs`).
//!
//! Each cycle: send `SYNC`; collect and check the node frames until all came or the receive
//! deadline passed ([`super::inputs`]); step the fault logic ([`super::fault`]); run every
//! link's controller and gate ([`super::link`]); send both `VALVE_CMD_*` (and the 10 Hz
//! heartbeat); hand the cycle's [`CycleState`] to the publisher. No allocation, no logging,
//! no blocking lock: the loop only counts and hands over.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime};

use super::bus_health::BusHealth;
use super::fault::{Requests, Supervisor};
pub use super::inputs::CycleInput;
use super::inputs::Receiver;
use super::link::LinkState;
pub use super::params::{BuildError, Params};
pub use super::tail::{Commands, TailController};
use super::timing::CycleTiming;
use crate::can::bus::CanBus;
use crate::can::codec::{self, alive_of, DaemonState, Heartbeat, Msg, Sync, ValveCmd};
use crate::contract::LinkMode;
use crate::contract::{
    controller_code, ArcSample, ContactSample, CycleState, IdentSample, LinkSample, LinkSetpoint,
    NO_SCHEDULE, SCHEMA_VERSION,
};
use crate::model::N_LINKS;

/// Heartbeat rate, Hz (`FINFORCED_STATUS`'s `FinRateHz`).
pub const HEARTBEAT_HZ: f64 = 10.0;

/// Where time comes from.
pub trait Clock {
    /// Now (CLOCK_MONOTONIC).
    fn now(&mut self) -> Instant;
    /// Sleep until `t` (absolute).
    fn sleep_until(&mut self, t: Instant);
    /// The receive deadline of a cycle whose SYNC left at `sync`.
    fn receive_deadline(&mut self, sync: Instant, nominal: Duration) -> Instant;
    /// Lock-step: cycles run back to back as fast as the nodes answer (tests, benches); no
    /// schedule, no age check, no overruns.
    fn lockstep(&self) -> bool;
}

/// Lock-step time: no schedule (cycles back to back, paced only on a broken bus); the receive
/// "deadline" only bounds a dead bus.
#[derive(Debug, Clone, Copy)]
pub struct LockstepClock {
    /// Longest wait for the node frames.
    pub timeout: Duration,
}

impl Clock for LockstepClock {
    fn now(&mut self) -> Instant {
        Instant::now()
    }
    /// Called only to pace cycles on a broken bus ([`run`]), where nothing else would.
    fn sleep_until(&mut self, t: Instant) {
        std::thread::sleep(t.saturating_duration_since(Instant::now()));
    }
    fn receive_deadline(&mut self, sync: Instant, _nominal: Duration) -> Instant {
        sync + self.timeout
    }
    fn lockstep(&self) -> bool {
        true
    }
}

/// Where each cycle's state goes (iceoryx2 on the vehicle).
pub trait Publisher {
    /// Hand over one cycle's state; must not block.
    fn publish(&mut self, s: &CycleState);
    /// Lock-step only, before cycle `next`: wait (bounded, and ended as soon as `now` says so)
    /// while a reader that must see every state trails too far (a lock-step daemon never
    /// outruns its logger: `ipc::progress`). A real-time loop never calls it.
    fn keep_pace(&mut self, _next: u64, _now: &dyn Fn() -> bool) {}
}

/// Publishes nothing.
impl Publisher for () {
    fn publish(&mut self, _s: &CycleState) {}
}

/// Keeps every state (tests only: it allocates).
impl Publisher for Vec<CycleState> {
    fn publish(&mut self, s: &CycleState) {
        self.push(*s);
    }
}

/// What other threads ask of the loop, and what it tells them, lock-free.
#[derive(Debug, Default)]
pub struct Control {
    /// Stop after a final neutral cycle.
    pub stop: AtomicBool,
    /// Latch the e-stop (consumed).
    pub estop: AtomicBool,
    /// Reset these links (bit mask, consumed).
    pub reset: AtomicU8,
    /// Cycles run.
    pub cycles: AtomicU64,
    /// Cycles in which every link's inputs were healthy.
    pub healthy_cycles: AtomicU64,
    /// New parameters to apply at the next cycle boundary.
    pub reload: Mutex<Option<Box<Params>>>,
    /// The parameters a reload replaced, to be freed off the control thread. The loop only
    /// takes a reload when this is empty, so it never frees memory itself.
    pub retired: Mutex<Option<Box<Params>>>,
    /// The generation of the parameters in force (set when the loop applies a reload).
    pub applied_gen: AtomicU64,
    /// The first cycle that ran with them.
    pub applied_cycle: AtomicU64,
    /// The latest state and timing, for the main thread (taken with `try_lock` only).
    pub snapshot: Mutex<Snapshot>,
}

impl Control {
    /// Whether the next cycle should come now: a stop, an e-stop or a reset is asked for (a
    /// lock-step wait for the loggers ends on it).
    pub fn wants_a_cycle(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
            || self.estop.load(Ordering::Relaxed)
            || self.reset.load(Ordering::Relaxed) != 0
    }
}

/// What the main thread reads for logging.
#[derive(Debug, Clone, Copy, Default)]
pub struct Snapshot {
    /// Latest cycle.
    pub state: CycleState,
    /// Phase histograms.
    pub timing: CycleTiming,
}

/// The daemon's loop state: the tail controller and the I/O around it.
#[derive(Debug)]
pub struct Daemon {
    tail: TailController,
    rx: Receiver,
    heartbeat_alive: u8,
    heartbeat_every: u64,
    origin: Instant,
    bus: BusHealth,
    /// Periods skipped before the next cycle (an overrun), handed to the estimators.
    gap: u32,
    /// Phase histograms.
    pub timing: CycleTiming,
}

impl Daemon {
    /// A daemon at rest with `params`.
    pub fn new(params: Box<Params>, origin: Instant) -> Self {
        let stuck_cycles = params.config.faults.stuck_cycles;
        // reopen a broken socket about once a second
        let bus = BusHealth::new((1.0 / params.dt).round() as u64);
        Self {
            heartbeat_every: ((1.0 / params.dt) / HEARTBEAT_HZ).round().max(1.0) as u64,
            rx: Receiver::new(stuck_cycles),
            tail: TailController::new(params),
            heartbeat_alive: 0,
            origin,
            bus,
            gap: 0,
            timing: CycleTiming::default(),
        }
    }

    /// The tail controller.
    pub fn tail(&self) -> &TailController {
        &self.tail
    }

    /// The parameters in force.
    pub fn params(&self) -> &Params {
        self.tail.params()
    }

    /// Cycles run.
    pub fn cycles(&self) -> u64 {
        self.tail.cycles()
    }

    /// `periods` periods were skipped before the next cycle (an overrun): its estimators run
    /// through the real elapsed time ([`run`] calls this; tests of overruns may too).
    pub fn skipped(&mut self, periods: u32) {
        self.gap = periods;
    }

    /// Start at cycle `cycle` instead of 0 ([`TailController::skip_to`]).
    pub fn skip_to(&mut self, cycle: u64) {
        self.tail.skip_to(cycle);
    }

    /// The fault logic.
    pub fn supervisor(&self) -> &Supervisor {
        self.tail.supervisor()
    }

    /// Swap in new parameters between two cycles, bumplessly; returns the old ones.
    pub fn apply(&mut self, new: Box<Params>) -> Box<Params> {
        self.rx.stuck_cycles = new.config.faults.stuck_cycles;
        self.tail.apply(new)
    }

    /// One cycle's control on `input` ([`TailController::step`]); a link whose computation
    /// went non-finite is counted beside its input checks.
    pub fn control(&mut self, input: &CycleInput) -> Commands {
        let cmds = self.tail.step(input);
        for n in 0..N_LINKS {
            if cmds.outs[n].non_finite {
                self.rx.count_non_finite(n);
            }
        }
        cmds
    }

    fn state_code(&self, neutral: bool) -> DaemonState {
        let sup = self.tail.supervisor();
        if neutral {
            DaemonState::Stopping
        } else if sup.estop() {
            DaemonState::EStop
        } else if (0..N_LINKS).any(|n| sup.code(n).is_some()) {
            DaemonState::Fault
        } else if !self.tail.ever_healthy() {
            DaemonState::Init
        } else {
            DaemonState::Running
        }
    }

    fn ns(&self, t: Instant) -> u64 {
        u64::try_from(t.saturating_duration_since(self.origin).as_nanos()).unwrap_or(u64::MAX)
    }
}

/// What a cycle tells its caller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleReport {
    /// Every link's inputs were healthy.
    pub healthy: bool,
    /// The state handed to the publisher.
    pub state: CycleState,
}

fn send_or_count<B: CanBus>(d: &mut Daemon, bus: &mut B, f: &crate::can::Frame) -> bool {
    match bus.send(f) {
        Ok(()) => true,
        Err(e) => {
            d.bus.record(e.kind(), d.tail.cycles());
            false
        }
    }
}

/// One control cycle. `scheduled` is when it should have started; `neutral` forces every
/// valve to neutral (the last cycle before exit). A bus error never ends it
/// ([`super::bus_health`]): a SYNC that could not go out is a cycle whose inputs are missing.
pub fn run_cycle<B: CanBus, C: Clock + ?Sized, P: Publisher>(
    d: &mut Daemon,
    bus: &mut B,
    clock: &mut C,
    publ: &mut P,
    req: Requests,
    scheduled: Instant,
    neutral: bool,
) -> CycleReport {
    let t_wake = clock.now();
    let gap = std::mem::take(&mut d.gap);
    let alive = alive_of(d.tail.cycles() as u16);
    let (input, t_sync) = receive(d, bus, clock, (req, gap, neutral));
    let t_in = clock.now();
    let cmds = d.control(&input);
    let t_computed = clock.now();
    send_commands(d, bus, &cmds, alive);
    let state_code = d.state_code(neutral);
    if neutral || cmds.cycle.is_multiple_of(d.heartbeat_every) {
        send_heartbeat(d, bus, state_code);
    }
    let t_sent = clock.now();
    let wake = t_wake.saturating_duration_since(scheduled);
    if !clock.lockstep() {
        d.timing.wake.record(wake);
    }
    d.timing.receive.record(t_in - t_sync);
    d.timing.compute.record(t_computed - t_in);
    d.timing.send.record(t_sent - t_computed);
    let wake = (!clock.lockstep()).then_some(wake);
    let state = fill_state(d, &input, &cmds, state_code, [t_wake, t_in, t_sent], wake);
    publ.publish(&state);
    d.bus.end_cycle(bus, cmds.cycle);
    CycleReport {
        healthy: cmds.healthy,
        state,
    }
}

/// Send SYNC, then collect and check the node frames until all came or the receive deadline
/// passed: the cycle's input, and when SYNC went out.
fn receive<B: CanBus, C: Clock + ?Sized>(
    d: &mut Daemon,
    bus: &mut B,
    clock: &mut C,
    (req, gap, neutral): (Requests, u32, bool),
) -> (CycleInput, Instant) {
    let cycle16 = d.tail.cycles() as u16;
    let sync = Msg::Sync(Sync {
        cycle: cycle16,
        period_s: d.tail.params().dt,
    });
    let sync_frame = codec::encode(&sync, 0).expect("a validated rate encodes");
    let sync_sys = SystemTime::now();
    let synced = send_or_count(d, bus, &sync_frame);
    let p = d.tail.params();
    let t_sync = clock.now();
    // without a SYNC out nothing answers: take only what is queued
    let deadline = if synced {
        clock.receive_deadline(t_sync, p.receive_deadline)
    } else {
        t_sync
    };
    let max_age = (!clock.lockstep()).then_some(p.receive_deadline);
    let alive = alive_of(cycle16);
    let inp =
        d.rx.collect(bus, deadline, alive, sync_sys, max_age, p.hpu_min_pa);
    if let Some(k) = inp.bus_error {
        d.bus.record(k, d.tail.cycles());
    }
    let input = CycleInput {
        sensor: inp.sensor.map(|s| s.map(|s| (s.force_n, s.position_m))),
        supply_pa: inp.hpu.map(|h| h.supply_pa),
        valve_active: inp.valve.map(|v| v.active),
        checks: inp.health,
        req,
        gap,
        neutral,
    };
    (input, t_sync)
}

/// Both `VALVE_CMD_*` frames (a command that cannot be encoded goes out neutral).
fn send_commands<B: CanBus>(d: &mut Daemon, bus: &mut B, cmds: &Commands, alive: u8) {
    let u = cmds.outs.map(|o| o.u);
    for v in ValveCmd::pairs(&u, &cmds.enable) {
        let f = codec::encode(&Msg::ValveCmd(v), alive).unwrap_or_else(|_| {
            let safe = ValveCmd {
                spool: [0.0; 2],
                enable: [false; 2],
                ..v
            };
            codec::encode(&Msg::ValveCmd(safe), alive).expect("neutral encodes")
        });
        send_or_count(d, bus, &f);
    }
}

/// `FINFORCED_STATUS`: the daemon's state, the first latched fault, the links' modes.
fn send_heartbeat<B: CanBus>(d: &mut Daemon, bus: &mut B, state: DaemonState) {
    let sup = d.tail.supervisor();
    let hb = Heartbeat {
        state,
        fault_code: (0..N_LINKS)
            .find_map(|n| sup.code(n))
            .map_or(0, |c| c as u8),
        modes: std::array::from_fn(|n| LinkMode::wire(d.tail.link(n).mode())),
        link_fault: std::array::from_fn(|n| sup.code(n).is_some()),
        contact: d.tail.contact_latched(),
    };
    let f = codec::encode(&Msg::Heartbeat(hb), d.heartbeat_alive).expect("heartbeat encodes");
    d.heartbeat_alive = (d.heartbeat_alive + 1) & 0x0F;
    send_or_count(d, bus, &f);
}

fn fill_state(
    d: &Daemon,
    input: &CycleInput,
    cmds: &Commands,
    code: DaemonState,
    [t_wake, t_in, t_sent]: [Instant; 3],
    wake: Option<Duration>,
) -> CycleState {
    let p = d.tail.params();
    let links = std::array::from_fn(|n| link_sample(d, input, cmds, n));
    CycleState {
        schema: SCHEMA_VERSION,
        state: code as u8,
        estop: u8::from(d.tail.supervisor().estop()),
        hpu_ok: u8::from(input.supply_pa.is_some()),
        valve_enable: (0..N_LINKS).fold(0, |a, n| a | u8::from(cmds.enable[n]) << n),
        cycle: cmds.cycle,
        t_wake_ns: d.ns(t_wake),
        t_inputs_ns: d.ns(t_in),
        t_sent_ns: d.ns(t_sent),
        links,
        supply_pa: d.tail.supply_pa(),
        wake_latency_ns: match wake {
            None => NO_SCHEDULE,
            Some(w) => u64::try_from(w.as_nanos()).unwrap_or(u64::MAX - 1),
        },
        compute_ns: u64::try_from((t_sent - t_in).as_nanos()).unwrap_or(u64::MAX),
        overruns: d.timing.overruns,
        hpu_checks: d.rx.counters.hpu,
        error_frames: d.rx.counters.error_frames,
        valve_status_ok: d.rx.counters.valve.ok,
        bus: d.bus.counts,
        generation: p.generation,
        swim_freq_hz: p.swim.freq_hz,
        period_s: p.dt,
        inputs: input.sample(),
        published_mono_ns: 0,
    }
}

/// Link `n`'s part of the published state.
fn link_sample(d: &Daemon, input: &CycleInput, cmds: &Commands, n: usize) -> LinkSample {
    let p = d.tail.params();
    let o = &cmds.outs[n];
    // the published layout is fixed: zero where arc did not run
    let arc = o.diag.arc.unwrap_or_default();
    let mode = d.tail.link(n).mode();
    let force_mode = matches!(mode, LinkMode::Force | LinkMode::Spring);
    LinkSample {
        mode: mode.code(),
        controller: controller_code(p.links[n].kind),
        fault: d.tail.supervisor().code(n).map_or(0, |c| c as u8),
        gate: o.flags.bits(),
        input_ok: u8::from(input.sensor[n].is_some()),
        _pad: [0; 3],
        force_n: o.meas.0,
        position_m: o.meas.1,
        velocity_m_s: o.v_est,
        load_pressure_pa: o.meas.0 / p.area_m2[n],
        reference: o.reference,
        error_n: if force_mode {
            o.reference - o.meas.0
        } else {
            0.0
        },
        u: o.u,
        s_pa: o.diag.s,
        phi_pa: o.diag.phi,
        checks: d.rx.counters.link[n],
        setpoint: setpoint(p, n),
        arc: ArcSample {
            v_obs_m_s: arc.v,
            disturbance_n_s: arc.dist_n_s,
            rho1: arc.rho[0],
            rho2: arc.rho[1],
            coulomb_n: arc.coulomb_n,
            coupling_n: o.f_couple,
            u_ff: arc.u_ff,
            u_fb: arc.u_fb,
        },
        ident: ident_sample(d.tail.link(n), &p.links[n]),
        power: o.power,
        contact: ContactSample {
            force_n: cmds.contact.force_n[n],
            threshold_n: p.contact.as_ref().map_or(0.0, |c| c.threshold_n[n]),
            beyond: u8::from(cmds.contact.beyond[n]),
            found: u8::from(cmds.contact.found == Some(n)),
            latched: u8::from(cmds.contact_latched[n]),
            armed: u8::from(cmds.contact.armed),
            _pad: [0; 4],
        },
    }
}

fn ident_sample(l: &LinkState, p: &super::link::LinkParams) -> IdentSample {
    let r = l.ident();
    IdentSample {
        status: r.status as u8,
        signal: p.ident.map_or(0, |i| i.cfg.excitation.signal.code()),
        _pad: [0; 6],
        generation: r.generation,
        elapsed_s: r.elapsed_s,
        duration_s: p.ident.map_or(0.0, |i| i.cfg.excitation.duration_s),
        excitation: r.excitation,
        hold_m: r.hold_m.unwrap_or(0.0),
        gain: r.gain,
    }
}

fn setpoint(p: &Params, n: usize) -> LinkSetpoint {
    let l = &p.links[n];
    LinkSetpoint {
        ks_n_per_m: l.spring.ks_n_per_m,
        x0_m: l.spring.x0_m,
        x0_amp_m: l.spring.amp_m,
        x0_freq_hz: l.spring.freq_hz,
        force_n: l.force_wave.offset_n,
        force_amp_n: l.force_wave.amp_n,
        force_freq_hz: l.force_wave.freq_hz,
        force_wave: l.force_wave.shape.code(),
        position_m: l.position_offset_m,
        swim_amp_rad: p.swim.amp_deg[n].to_radians(),
        swim_phase_rad: p.swim.phase_deg[n].to_radians(),
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunSummary {
    /// Cycles run (the final neutral one included).
    pub cycles: u64,
    /// Overruns.
    pub overruns: u64,
    /// The last state.
    pub last: CycleState,
}

/// Apply a pending reload at this cycle boundary, if the previous parameters have been freed.
fn take_reload(d: &mut Daemon, ctl: &Control) {
    let Ok(mut retired) = ctl.retired.try_lock() else {
        return;
    };
    if retired.is_some() {
        return;
    }
    if let Some(new) = ctl.reload.try_lock().ok().and_then(|mut s| s.take()) {
        let generation = new.generation;
        *retired = Some(d.apply(new));
        ctl.applied_cycle.store(d.tail.cycles(), Ordering::Relaxed);
        ctl.applied_gen.store(generation, Ordering::Release);
    }
}

/// Wait for the cycle due at `next`: sleep to it on a schedule; in lock-step keep the period
/// on a failing bus, or else let the publisher pace the cycles.
fn wait_for_cycle<C: Clock + ?Sized, P: Publisher>(
    d: &Daemon,
    clock: &mut C,
    publ: &mut P,
    ctl: &Control,
    next: Instant,
    period: Duration,
) {
    if !clock.lockstep() {
        clock.sleep_until(next);
    } else if d.bus.broken() || d.bus.erred_last_cycle() {
        // in lock-step nothing paces a failing bus: keep the period
        let now = clock.now();
        clock.sleep_until(now + period);
    } else {
        publ.keep_pace(d.tail.cycles(), &|| ctl.wants_a_cycle());
    }
}

/// Hand the cycle's state and the timing to the snapshot, unless a reader holds it.
fn store_snapshot(d: &Daemon, ctl: &Control, rep: &CycleReport) {
    if let Ok(mut s) = ctl.snapshot.try_lock() {
        s.state = rep.state;
        s.timing = d.timing;
    }
}

/// The deadline after `next` (the following period's): past it already (off lock-step), the
/// overrun is counted and the missed periods skipped.
fn next_deadline<C: Clock + ?Sized>(
    d: &mut Daemon,
    clock: &mut C,
    mut next: Instant,
    period: Duration,
) -> Instant {
    let now = clock.now();
    if !clock.lockstep() && now > next {
        let behind = (now - next).as_nanos() / period.as_nanos().max(1) + 1;
        let behind = u32::try_from(behind).unwrap_or(u32::MAX);
        d.timing.overruns = d.timing.overruns.saturating_add(u64::from(behind));
        d.skipped(behind);
        // the skipped periods, or (after an absurd stall) the next period from now
        next = period
            .checked_mul(behind)
            .map_or(now + period, |skip| next + skip);
    }
    next
}

/// The loop: run cycles on absolute deadlines until `ctl.stop` (or `max_cycles`), then one
/// neutral cycle. Overruns are counted and the missed deadlines skipped.
pub fn run<B: CanBus, C: Clock + ?Sized, P: Publisher>(
    d: &mut Daemon,
    bus: &mut B,
    clock: &mut C,
    publ: &mut P,
    ctl: &Control,
    max_cycles: Option<u64>,
) -> RunSummary {
    let period = Duration::from_secs_f64(d.tail.params().dt);
    let mut next = clock.now();
    let mut last = CycleState::default();
    while !ctl.stop.load(Ordering::Relaxed) && max_cycles.is_none_or(|m| d.tail.cycles() < m) {
        take_reload(d, ctl);
        wait_for_cycle(d, clock, publ, ctl, next, period);
        // after the wait: what was asked meanwhile goes into this cycle
        let req = Requests {
            estop: ctl.estop.swap(false, Ordering::Relaxed),
            reset: ctl.reset.swap(0, Ordering::Relaxed),
        };
        let rep = run_cycle(d, bus, clock, publ, req, next, false);
        last = rep.state;
        ctl.cycles.store(d.tail.cycles(), Ordering::Relaxed);
        if rep.healthy {
            ctl.healthy_cycles.fetch_add(1, Ordering::Relaxed);
        }
        if d.tail.cycles().is_multiple_of(d.heartbeat_every) {
            store_snapshot(d, ctl, &rep);
        }
        next = next_deadline(d, clock, next + period, period);
    }
    let now = clock.now();
    let rep = run_cycle(d, bus, clock, publ, Requests::default(), now, true);
    ctl.cycles.store(d.tail.cycles(), Ordering::Relaxed);
    store_snapshot(d, ctl, &rep);
    RunSummary {
        cycles: d.tail.cycles(),
        overruns: d.timing.overruns,
        last: if d.tail.cycles() > 0 { rep.state } else { last },
    }
}
