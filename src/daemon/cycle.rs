//! The control cycle (issue #4) as one function, [`run_cycle`], generic over the bus, the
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
use super::config::LinkMode;
use super::fault::{Requests, Supervisor};
pub use super::inputs::CycleInput;
use super::inputs::Receiver;
use super::link::{Feedforward, LinkInput, LinkOut, LinkState, BLEND_S};
pub use super::params::{BuildError, Params};
use super::timing::CycleTiming;
use crate::can::bus::CanBus;
use crate::can::codec::{self, alive_of, DaemonState, Heartbeat, Msg, Sync, ValveCmd};
use crate::contract::{
    controller_code, ArcSample, CycleState, IdentSample, LinkSample, LinkSetpoint, NO_SCHEDULE,
    SCHEMA_VERSION,
};
use crate::control::coupling::{CouplingOut, CouplingState};
use crate::control::inverse::LinkMotion;
use crate::control::swim::SwimWave;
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

/// Where each cycle's state goes (iceoryx2 in issue #5).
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

/// The daemon's loop state.
#[derive(Debug)]
pub struct Daemon {
    params: Box<Params>,
    links: [LinkState; N_LINKS],
    sup: Supervisor,
    rx: Receiver,
    tracking: [bool; N_LINKS],
    cycle: u64,
    t: f64,
    heartbeat_alive: u8,
    heartbeat_every: u64,
    supply_pa: f64,
    coupling: CouplingState,
    ever_healthy: bool,
    origin: Instant,
    bus: BusHealth,
    /// The valve enables sent last cycle (what the driver's `active` bits must confirm).
    enabled: [bool; N_LINKS],
    /// Links whose computation went non-finite last cycle.
    non_finite: [bool; N_LINKS],
    /// The running swim wave (bumpless across changes).
    swim: SwimWave,
    /// Periods skipped before the next cycle (an overrun), handed to the estimators.
    gap: u32,
    /// Phase histograms.
    pub timing: CycleTiming,
}

impl Daemon {
    /// A daemon at rest with `params`.
    pub fn new(params: Box<Params>, origin: Instant) -> Self {
        let links = std::array::from_fn(|n| LinkState::new(&params.links[n]));
        let stuck_cycles = params.config.faults.stuck_cycles;
        // reopen a broken socket about once a second
        let bus = BusHealth::new((1.0 / params.dt).round() as u64);
        let swim = SwimWave::new(params.swim, BLEND_S);
        Self {
            sup: Supervisor::new(params.faults),
            heartbeat_every: ((1.0 / params.dt) / HEARTBEAT_HZ).round().max(1.0) as u64,
            links,
            params,
            rx: Receiver::new(stuck_cycles),
            tracking: [false; N_LINKS],
            cycle: 0,
            t: 0.0,
            heartbeat_alive: 0,
            supply_pa: f64::NAN,
            coupling: CouplingState::default(),
            ever_healthy: false,
            origin,
            bus,
            enabled: [false; N_LINKS],
            non_finite: [false; N_LINKS],
            swim,
            gap: 0,
            timing: CycleTiming::default(),
        }
    }

    /// The parameters in force.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Cycles run.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// `periods` periods were skipped before the next cycle (an overrun): its estimators run
    /// through the real elapsed time ([`run`] calls this; tests of overruns may too).
    pub fn skipped(&mut self, periods: u32) {
        self.gap = periods;
    }

    /// Start at cycle `cycle` instead of 0, the time and the swim wave advanced through the
    /// cycles before it as the loop advances them (replay of a log that starts mid-run; the
    /// estimators and the fault logic still start fresh).
    pub fn skip_to(&mut self, cycle: u64) {
        let dt = self.params.dt;
        for _ in self.cycle..cycle {
            self.t += dt;
            self.swim.advance(dt);
        }
        self.cycle = self.cycle.max(cycle);
    }

    /// The fault logic.
    pub fn supervisor(&self) -> &Supervisor {
        &self.sup
    }

    /// Swap in new parameters between two cycles, bumplessly; returns the old ones.
    pub fn apply(&mut self, new: Box<Params>) -> Box<Params> {
        for n in 0..N_LINKS {
            self.links[n].retune(&new.links[n], new.generation);
        }
        self.swim.retarget(new.swim);
        self.sup.set_params(new.faults);
        self.rx.stuck_cycles = new.config.faults.stuck_cycles;
        std::mem::replace(&mut self.params, new)
    }

    fn state_code(&self, neutral: bool) -> DaemonState {
        if neutral {
            DaemonState::Stopping
        } else if self.sup.estop() {
            DaemonState::EStop
        } else if (0..N_LINKS).any(|n| self.sup.code(n).is_some()) {
            DaemonState::Fault
        } else if !self.ever_healthy {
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

/// Position mode's inverse-dynamics feedforward for every link (zero unless a link runs
/// position mode over the force loop): links in position mode move on their swim references,
/// the others are held where they were last measured, accelerating as the coupling's load
/// observers estimate (0 without the coupling feedforward).
pub fn position_feedforward(
    p: &Params,
    links: &[LinkState; N_LINKS],
    swim: &SwimWave,
    acc: [f64; N_LINKS],
) -> [Feedforward; N_LINKS] {
    let over_force =
        |n: usize| links[n].mode() == LinkMode::Position && p.links[n].position.is_some();
    if !(0..N_LINKS).any(over_force) {
        return [Feedforward::default(); N_LINKS];
    }
    let dt = p.dt;
    let motion = std::array::from_fn(|n| {
        if links[n].mode() == LinkMode::Position {
            LinkMotion::Reference {
                at: [0.0, dt, 2.0 * dt].map(|a| swim.angle_ahead(n, a)),
                offset_m: p.links[n].position_offset_m,
            }
        } else {
            LinkMotion::Measured {
                x_m: links[n].last_meas().1,
                acc: acc[n],
            }
        }
    });
    p.inverse.feedforward(&motion, dt)
}

/// What one cycle's control decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Commands {
    /// The cycle it ran (the counter before it advanced).
    pub cycle: u64,
    /// Per link: the command and its diagnostics.
    pub outs: [LinkOut; N_LINKS],
    /// Per link: the valve enabled.
    pub enable: [bool; N_LINKS],
    /// Every link's inputs were healthy.
    pub healthy: bool,
}

impl Daemon {
    /// One cycle's control on `input`: the fault logic, the coupling, every link's controller
    /// and gate, the swim wave; then the cycle counter and the time advance. No I/O, no clock,
    /// no allocation: a logged input gives the same commands bit for bit.
    pub fn control(&mut self, input: &CycleInput) -> Commands {
        let mut health = input.checks;
        health.tracking = self.tracking;
        health.non_finite = std::mem::take(&mut self.non_finite);
        if let Some(active) = input.valve_active {
            health.spool_inactive = std::array::from_fn(|n| self.enabled[n] && !active[n]);
        }
        let _transitions = self.sup.step(&health, input.req);
        let healthy = health.link.iter().all(Option::is_none) && health.hpu.is_none();
        self.ever_healthy |= healthy;
        if let Some(pa) = input.supply_pa {
            self.supply_pa = pa;
        }
        let f_couple = self.coupling_forces(input);
        let p = &*self.params;
        let ff = position_feedforward(p, &self.links, &self.swim, self.coupling.acc());
        let mut outs = [LinkOut::default(); N_LINKS];
        let mut enable = [false; N_LINKS];
        for n in 0..N_LINKS {
            let allowed = self.sup.allowed(n) && !input.neutral;
            let li = LinkInput {
                t: self.t,
                meas: input.sensor[n],
                allowed,
                supply_pa: self.supply_pa,
                f_couple: f_couple.force_n[n],
                load: f_couple.load.map(|l| l[n]),
                gap: input.gap,
                ff: ff[n],
            };
            outs[n] = self.links[n].step(&p.links[n], &self.swim, n, li, p.dt);
            let mode = self.links[n].mode();
            let force_mode = matches!(mode, LinkMode::Force | LinkMode::Spring);
            self.tracking[n] = outs[n].flags.tracking && force_mode && allowed;
            enable[n] = allowed && mode != LinkMode::Off && !outs[n].non_finite;
            self.non_finite[n] = outs[n].non_finite;
            if outs[n].non_finite {
                self.rx.count_non_finite(n);
            }
        }
        self.enabled = enable;
        self.swim.advance(p.dt);
        let cycle = self.cycle;
        self.cycle += 1;
        self.t += p.dt;
        Commands {
            cycle,
            outs,
            enable,
            healthy,
        }
    }

    /// The force the neighbours' accelerations put on each link (zero without the coupling
    /// feedforward), and the whole-chain observer's estimates; a link whose frame failed counts
    /// with its last reading. While any link's frame is missing (a lost frame, a failed check,
    /// a faulted sensor) the chain's estimates are not handed on: its model of that link is
    /// stale, and each `arc` runs on its own observer, which kept running (measured with link
    /// 4's sensor gone, link 3's spring 1.31 N RMS, 1.34 N on the stale chain, 1.26 N clean).
    fn coupling_forces(&mut self, input: &CycleInput) -> CouplingOut {
        let Some(c) = &self.params.coupling else {
            return CouplingOut::default();
        };
        let meas = std::array::from_fn(|n| input.sensor[n].unwrap_or(self.links[n].last_meas()));
        let force = meas.map(|m| m.0);
        let pos = meas.map(|m| m.1);
        let mut out = c.step(&mut self.coupling, &force, &pos, input.gap);
        if input.sensor.iter().any(Option::is_none) {
            out.load = None;
        }
        out
    }
}

fn send_or_count<B: CanBus>(d: &mut Daemon, bus: &mut B, f: &crate::can::Frame) -> bool {
    match bus.send(f) {
        Ok(()) => true,
        Err(e) => {
            d.bus.record(e.kind(), d.cycle);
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
    let p = &*d.params;
    let dt = p.dt;
    let cycle16 = d.cycle as u16;
    let alive = alive_of(cycle16);
    let sync = Msg::Sync(Sync {
        cycle: cycle16,
        period_s: dt,
    });
    let sync_frame = codec::encode(&sync, 0).expect("a validated rate encodes");
    let sync_sys = SystemTime::now();
    let synced = send_or_count(d, bus, &sync_frame);
    let p = &*d.params;
    let t_sync = clock.now();
    // without a SYNC out nothing answers: take only what is queued
    let deadline = if synced {
        clock.receive_deadline(t_sync, p.receive_deadline)
    } else {
        t_sync
    };
    let max_age = (!clock.lockstep()).then_some(p.receive_deadline);
    let inp =
        d.rx.collect(bus, deadline, alive, sync_sys, max_age, p.hpu_min_pa);
    if let Some(k) = inp.bus_error {
        d.bus.record(k, d.cycle);
    }
    let t_in = clock.now();
    let input = CycleInput {
        sensor: inp.sensor.map(|s| s.map(|s| (s.force_n, s.position_m))),
        supply_pa: inp.hpu.map(|h| h.supply_pa),
        valve_active: inp.valve.map(|v| v.active),
        checks: inp.health,
        req,
        gap,
        neutral,
    };
    let cmds = d.control(&input);
    let t_computed = clock.now();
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
    let state_code = d.state_code(neutral);
    if neutral || cmds.cycle.is_multiple_of(d.heartbeat_every) {
        let hb = Heartbeat {
            state: state_code,
            fault_code: (0..N_LINKS)
                .find_map(|n| d.sup.code(n))
                .map_or(0, |c| c as u8),
            modes: std::array::from_fn(|n| LinkMode::wire(d.links[n].mode())),
            link_fault: std::array::from_fn(|n| d.sup.code(n).is_some()),
        };
        let f = codec::encode(&Msg::Heartbeat(hb), d.heartbeat_alive).expect("heartbeat encodes");
        d.heartbeat_alive = (d.heartbeat_alive + 1) & 0x0F;
        send_or_count(d, bus, &f);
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

fn fill_state(
    d: &Daemon,
    input: &CycleInput,
    cmds: &Commands,
    code: DaemonState,
    [t_wake, t_in, t_sent]: [Instant; 3],
    wake: Option<Duration>,
) -> CycleState {
    let p = &d.params;
    let links = std::array::from_fn(|n| {
        let o = &cmds.outs[n];
        let mode = d.links[n].mode();
        let force_mode = matches!(mode, LinkMode::Force | LinkMode::Spring);
        LinkSample {
            mode: mode.code(),
            controller: controller_code(p.links[n].kind),
            fault: d.sup.code(n).map_or(0, |c| c as u8),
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
                v_obs_m_s: o.diag.arc.v,
                disturbance_n_s: o.diag.arc.dist_n_s,
                rho1: o.diag.arc.rho[0],
                rho2: o.diag.arc.rho[1],
                coulomb_n: o.diag.arc.coulomb_n,
                coupling_n: o.f_couple,
                u_ff: o.diag.arc.u_ff,
                u_fb: o.diag.arc.u_fb,
            },
            ident: ident_sample(&d.links[n], &p.links[n]),
            power: o.power.into(),
        }
    });
    CycleState {
        schema: SCHEMA_VERSION,
        state: code as u8,
        estop: u8::from(d.sup.estop()),
        hpu_ok: u8::from(input.supply_pa.is_some()),
        valve_enable: (0..N_LINKS).fold(0, |a, n| a | u8::from(cmds.enable[n]) << n),
        cycle: cmds.cycle,
        t_wake_ns: d.ns(t_wake),
        t_inputs_ns: d.ns(t_in),
        t_sent_ns: d.ns(t_sent),
        links,
        supply_pa: d.supply_pa,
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

fn ident_sample(l: &LinkState, p: &super::link::LinkParams) -> IdentSample {
    let r = l.ident();
    IdentSample {
        status: r.status as u8,
        signal: p.ident.map_or(0, |i| i.cfg.signal.code()),
        _pad: [0; 6],
        generation: r.generation,
        elapsed_s: r.elapsed_s,
        duration_s: p.ident.map_or(0.0, |i| i.cfg.duration_s),
        excitation: r.excitation,
        hold_m: r.hold_m.unwrap_or(0.0),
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
        ctl.applied_cycle.store(d.cycle, Ordering::Relaxed);
        ctl.applied_gen.store(generation, Ordering::Release);
    }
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
    let period = Duration::from_secs_f64(d.params.dt);
    let mut next = clock.now();
    let mut last = CycleState::default();
    while !ctl.stop.load(Ordering::Relaxed) && max_cycles.is_none_or(|m| d.cycle < m) {
        take_reload(d, ctl);
        if !clock.lockstep() {
            clock.sleep_until(next);
        } else if d.bus.broken() || d.bus.erred_last_cycle() {
            // in lock-step nothing paces a failing bus: keep the period
            let now = clock.now();
            clock.sleep_until(now + period);
        } else {
            publ.keep_pace(d.cycle, &|| ctl.wants_a_cycle());
        }
        // after the wait: what was asked meanwhile goes into this cycle
        let req = Requests {
            estop: ctl.estop.swap(false, Ordering::Relaxed),
            reset: ctl.reset.swap(0, Ordering::Relaxed),
        };
        let rep = run_cycle(d, bus, clock, publ, req, next, false);
        last = rep.state;
        ctl.cycles.store(d.cycle, Ordering::Relaxed);
        if rep.healthy {
            ctl.healthy_cycles.fetch_add(1, Ordering::Relaxed);
        }
        if d.cycle.is_multiple_of(d.heartbeat_every) {
            if let Ok(mut s) = ctl.snapshot.try_lock() {
                s.state = rep.state;
                s.timing = d.timing;
            }
        }
        next += period;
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
    }
    let now = clock.now();
    let rep = run_cycle(d, bus, clock, publ, Requests::default(), now, true);
    ctl.cycles.store(d.cycle, Ordering::Relaxed);
    if let Ok(mut s) = ctl.snapshot.try_lock() {
        s.state = rep.state;
        s.timing = d.timing;
    }
    RunSummary {
        cycles: d.cycle,
        overruns: d.timing.overruns,
        last: if d.cycle > 0 { rep.state } else { last },
    }
}
