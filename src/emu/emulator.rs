//! The vehicle's CAN nodes around a simulated plant: sensor nodes, HPU node and valve driver
//! (`can-dbc/finforce.dbc`). On each `SYNC` the nodes sample and answer with `SENSOR_L1..L4`,
//! `HPU_STATUS` and `VALVE_STATUS`; each valid `VALVE_CMD_*` moves the spools.
//!
//! Lock-step: the plant advances exactly the SYNC's period per SYNC (zero-order hold of the
//! last valid command), so a loop across the bus is as deterministic as the offline one: the
//! sensor noise comes from the same seeded generator in the same order as in `finsim run`.
//! Real time: the I/O loop calls [`Emulator::advance`] with the wall clock.
//!
//! Valve-driver watchdog: no valid command for a pair of spools for 20 ms (8 SYNCs in
//! lock-step) puts every spool to neutral, flagged in `VALVE_STATUS` until valid commands
//! resume. Pure: no I/O, no clock; the emulator's time is an input.

use std::io::Write as _;

use super::injection::{FaultKind, FaultSpec, Target};
use crate::can::codec::{
    self, alive_of, check_alive, Hpu, Msg, Sensor, SensorStatus, Sync, ValveCmd, ValveStatus,
};
use crate::can::{decode, Frame, RxError};
use crate::model::hpu::HpuParams;
use crate::model::sensors::Rng;
use crate::model::{Measurement, PlantParams, PlantState, N_LINKS};

/// Frames the nodes send per SYNC.
pub const REPLY_FRAMES: usize = N_LINKS + 2;
/// DBC range limits the sensor nodes clip to (and flag as overload).
const FORCE_RANGE_N: f64 = 4000.0;
const POSITION_RANGE_M: f64 = 0.025;
const SUPPLY_RANGE_PA: f64 = 20.0e6;
/// What an out-of-range fault sends.
const FORCE_OOR_N: f64 = 5000.0;
const SUPPLY_OOR_PA: f64 = 25.0e6;
/// Largest plant step in real-time mode, s.
const MAX_STEP_S: f64 = 1.0e-3;
/// Real-time mode: most simulated time one [`Emulator::advance`] integrates; beyond this
/// the plant holds its state over the excess and [`EmuStats::lost_s`] counts it, so a machine
/// too slow for the plant still answers every SYNC.
const MAX_CATCH_UP_S: f64 = 0.010;

/// Valve-driver watchdog limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Watchdog {
    /// Real-time mode: longest time without a valid command, s.
    pub timeout_s: f64,
    /// Lock-step mode: most SYNCs without a valid command.
    pub syncs: u32,
}

impl Watchdog {
    /// 20 ms, or 8 SYNCs at 400 Hz.
    pub const DEFAULT: Self = Self {
        timeout_s: 0.020,
        syncs: 8,
    };
}

/// How the emulator runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EmuConfig {
    /// Advance one period per SYNC instead of with the wall clock.
    pub lockstep: bool,
    /// Sensor-noise seed (as `finsim run --seed`).
    pub seed: u64,
    /// Injected faults.
    pub faults: Vec<FaultSpec>,
    /// Valve-driver watchdog.
    pub watchdog: Watchdog,
}

impl EmuConfig {
    /// Lock-step, no faults, the default watchdog, noise seeded with `seed`.
    pub fn lockstep(seed: u64) -> Self {
        Self {
            lockstep: true,
            seed,
            faults: vec![],
            watchdog: Watchdog::DEFAULT,
        }
    }
}

/// Counters, for the exit summary and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EmuStats {
    /// SYNCs answered.
    pub syncs: u64,
    /// Valid valve commands applied.
    pub valve_cmds: u64,
    /// Valve commands rejected: CRC.
    pub rx_crc: u64,
    /// Rejected: alive counter frozen or unexpected.
    pub rx_counter: u64,
    /// Rejected: value out of range.
    pub rx_range: u64,
    /// Rejected: unknown identifier or wrong length.
    pub rx_other: u64,
    /// Frames sent.
    pub sent: u64,
    /// Frames suppressed by `drop` or `silence` faults.
    pub suppressed: u64,
    /// Frames altered by a fault.
    pub faulted: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Periods in which a piston hit its end stop.
    pub end_stop_periods: u64,
    /// The plant integration diverged.
    pub diverged: bool,
    /// Real-time mode: wall time the plant could not keep up with and skipped, s.
    pub lost_s: f64,
    /// Periods in which a contact pushed on the tail (the plant's truth).
    pub contact_periods: u64,
    /// The largest normal force of any contact, N.
    pub contact_peak_n: f64,
    /// Rows the contact log could not take (it stops at the first).
    pub contact_log_errors: u64,
}

/// One frame to send, possibly late.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outgoing {
    /// The frame.
    pub frame: Frame,
    /// Send this much later, s.
    pub delay_s: f64,
}

/// The nodes' answer to one SYNC.
pub type Reply = [Option<Outgoing>; REPLY_FRAMES];

#[derive(Debug, Clone, Copy, Default)]
struct FaultState {
    used: u32,
    frozen_alive: Option<u8>,
    stuck: Option<Msg>,
}

/// A contact log's sink.
struct ContactLog(Box<dyn std::io::Write + Send>);

impl Drop for ContactLog {
    fn drop(&mut self) {
        let _ = self.0.flush();
    }
}

impl std::fmt::Debug for ContactLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ContactLog")
    }
}

/// The emulated vehicle.
#[derive(Debug)]
pub struct Emulator {
    plant: PlantParams,
    st: PlantState,
    sensor_rng: Rng,
    fault_rng: Rng,
    cfg: EmuConfig,
    fstate: Vec<FaultState>,
    cmd: [f64; N_LINKS],
    enable: [bool; N_LINKS],
    armed: [bool; 2],
    missed: [u32; 2],
    last_valid_s: [f64; 2],
    last_cmd_alive: [Option<u8>; 2],
    tripped: [bool; 2],
    t: f64,
    started: bool,
    cycle_alive: Option<u8>,
    stats: EmuStats,
    /// Where each period's contact forces go (CSV), when asked for.
    contact_log: Option<ContactLog>,
}

impl Emulator {
    /// An emulator around `plant` at its initial state.
    pub fn new(plant: PlantParams, cfg: EmuConfig) -> Self {
        let st = plant.initial_state();
        Self {
            sensor_rng: Rng::new(cfg.seed),
            fault_rng: Rng::new(cfg.seed ^ 0x5EED_FA17),
            fstate: vec![FaultState::default(); cfg.faults.len()],
            plant,
            st,
            cfg,
            cmd: [0.0; N_LINKS],
            enable: [false; N_LINKS],
            armed: [false; 2],
            missed: [0; 2],
            last_valid_s: [0.0; 2],
            last_cmd_alive: [None; 2],
            tripped: [false; 2],
            t: 0.0,
            started: false,
            cycle_alive: None,
            stats: EmuStats::default(),
            contact_log: None,
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> EmuStats {
        self.stats
    }

    /// Emulator time since the first SYNC, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The plant state (for tests and the exit summary).
    pub fn plant_state(&self) -> &PlantState {
        &self.st
    }

    /// The spool commands the valve driver applies now.
    pub fn applied(&self) -> [f64; N_LINKS] {
        std::array::from_fn(|n| {
            let p = n / 2;
            if self.armed[p] && !self.any_tripped() && self.enable[n] {
                self.cmd[n]
            } else {
                0.0
            }
        })
    }

    fn any_tripped(&self) -> bool {
        self.tripped.iter().any(|&t| t)
    }

    /// A frame arrived at emulator-independent wall time `now_s` (used in real-time mode).
    /// Returns the nodes' answer when it was a SYNC.
    pub fn on_frame(&mut self, frame: &Frame, now_s: f64) -> Option<Reply> {
        match decode(frame) {
            Ok(rx) => match rx.msg {
                Msg::Sync(s) => Some(self.on_sync(s, now_s)),
                Msg::ValveCmd(v) => {
                    self.on_valve_cmd(frame.id(), &v, rx.alive, now_s);
                    None
                }
                _ => None,
            },
            Err(e) => {
                self.count_rx_error(&e);
                None
            }
        }
    }

    fn count_rx_error(&mut self, e: &RxError) {
        match e {
            RxError::Crc { .. } => self.stats.rx_crc += 1,
            RxError::CounterFrozen { .. } | RxError::CounterUnexpected { .. } => {
                self.stats.rx_counter += 1
            }
            RxError::OutOfRange { .. } => self.stats.rx_range += 1,
            RxError::UnknownId { .. } | RxError::Length { .. } => self.stats.rx_other += 1,
        }
    }

    fn on_valve_cmd(&mut self, id: u16, v: &ValveCmd, alive: u8, now_s: f64) {
        let p = v.pair;
        let last = self.last_cmd_alive[p].replace(alive);
        let Some(expected) = self.cycle_alive else {
            self.stats.rx_counter += 1;
            return;
        };
        if let Err(e) = check_alive(id, alive, expected, last) {
            self.count_rx_error(&e);
            return;
        }
        self.cmd[2 * p..2 * p + 2].copy_from_slice(&v.spool);
        self.enable[2 * p..2 * p + 2].copy_from_slice(&v.enable);
        self.armed[p] = true;
        self.missed[p] = 0;
        self.last_valid_s[p] = now_s;
        self.tripped[p] = false;
        self.stats.valve_cmds += 1;
    }

    /// Lock-step mode: `periods` periods of `period_s` pass without a SYNC (the daemon overran):
    /// the plant runs on under the commands the driver applies, and the watchdog counts each as
    /// a period without a valid command, as the driver's 20 ms timer would.
    pub fn skip_periods(&mut self, periods: u32, period_s: f64) {
        if !self.cfg.lockstep || !self.started {
            return;
        }
        for _ in 0..periods {
            self.step_plant(period_s);
            self.count_missed_period();
        }
    }

    /// Real-time mode: integrate the plant up to wall time `now_s` (from the first SYNC on).
    pub fn advance(&mut self, now_s: f64) {
        if self.cfg.lockstep || !self.started {
            return;
        }
        let behind = now_s - self.t;
        if behind > MAX_CATCH_UP_S {
            self.stats.lost_s += behind - MAX_CATCH_UP_S;
            self.t = now_s - MAX_CATCH_UP_S;
        }
        self.check_watchdog_time(now_s);
        while now_s - self.t > 1e-9 {
            let h = (now_s - self.t).min(MAX_STEP_S);
            self.step_plant(h);
        }
    }

    /// Real-time mode: the watchdog runs on the wall clock (when commands arrived), not on the
    /// plant's time, which may lag on a slow machine.
    fn check_watchdog_time(&mut self, now_s: f64) {
        for p in 0..2 {
            if self.armed[p] && !self.tripped[p] {
                let late = now_s - self.last_valid_s[p] > self.cfg.watchdog.timeout_s;
                if late {
                    self.trip(p);
                }
            }
        }
    }

    /// Lock-step: one more period without a valid command for each armed pair.
    fn count_missed_period(&mut self) {
        for p in 0..2 {
            if self.armed[p] {
                self.missed[p] += 1;
                if self.missed[p] > self.cfg.watchdog.syncs && !self.tripped[p] {
                    self.trip(p);
                }
            }
        }
    }

    fn trip(&mut self, p: usize) {
        self.tripped[p] = true;
        self.stats.watchdog_trips += 1;
    }

    /// Write every period's contact forces (the plant's truth, never sent on the bus) to
    /// `w` as CSV: `t_s` and one column per contact, N. A write that fails stops the log and
    /// is counted in [`EmuStats::contact_log_errors`].
    pub fn log_contacts_to(&mut self, mut w: Box<dyn std::io::Write + Send>) {
        let cols: Vec<String> = (0..self.plant.contacts.0.len())
            .map(|i| format!(",contact{i}_n"))
            .collect();
        match writeln!(w, "t_s{}", cols.concat()) {
            Ok(()) => self.contact_log = Some(ContactLog(w)),
            Err(_) => self.stats.contact_log_errors += 1,
        }
    }

    fn log_contacts(&mut self) {
        if self.plant.contacts.is_empty() {
            return;
        }
        let forces: Vec<f64> = self.plant.contact_forces(&self.st).collect();
        let peak = forces.iter().fold(0.0f64, |a, f| a.max(f.abs()));
        self.stats.contact_peak_n = self.stats.contact_peak_n.max(peak);
        self.stats.contact_periods += u64::from(peak > 0.0);
        if let Some(ContactLog(w)) = &mut self.contact_log {
            let row: String = forces.iter().map(|f| format!(",{f:.3}")).collect();
            // flushed every 40 periods, and when the emulator is dropped
            let flush = self.stats.syncs.is_multiple_of(40);
            let wrote =
                writeln!(w, "{:.4}{row}", self.t)
                    .and_then(|()| if flush { w.flush() } else { Ok(()) });
            if wrote.is_err() {
                self.stats.contact_log_errors += 1;
                self.contact_log = None;
            }
        }
    }

    fn step_plant(&mut self, dt: f64) {
        let u = self.applied();
        let rep = self.plant.step(&mut self.st, &u, dt);
        self.t += dt;
        self.log_contacts();
        if rep.end_stop.iter().any(|&h| h) {
            self.stats.end_stop_periods += 1;
        }
        self.stats.diverged |= rep.diverged;
        if rep.diverged {
            self.st = self.plant.initial_state();
        }
        self.apply_hpu_loss(dt);
    }

    fn apply_hpu_loss(&mut self, dt: f64) {
        let t = self.t;
        let loss = self.cfg.faults.iter().find_map(|f| match f.kind {
            FaultKind::HpuLoss { to_pa, tau_s } if f.window_contains(t) => Some((to_pa, tau_s)),
            _ => None,
        });
        if let Some((to, tau)) = loss {
            let h = &mut self.st.hpu;
            h.p_pa = to + (h.p_pa - to) * (-dt / tau).exp();
            h.transient_pa = 0.0;
            h.pump_on = false;
            h.pump_failed = true;
        }
    }

    fn on_sync(&mut self, s: Sync, now_s: f64) -> Reply {
        if self.cfg.lockstep {
            if self.started {
                self.step_plant(s.period_s);
            }
        } else {
            self.advance(now_s);
        }
        if !self.started {
            self.started = true;
            self.t = if self.cfg.lockstep { 0.0 } else { now_s };
        }
        self.stats.syncs += 1;
        self.cycle_alive = Some(alive_of(s.cycle));
        if self.cfg.lockstep {
            self.count_missed_period();
        } else {
            self.check_watchdog_time(now_s);
        }
        let meas = self.plant.measure(&self.st, &mut self.sensor_rng);
        self.reply(&meas, alive_of(s.cycle))
    }

    /// The messages the nodes would send, before faults.
    fn messages(&self, meas: &Measurement) -> [(Target, Msg); REPLY_FRAMES] {
        let sensor = |n: usize| {
            let f = meas.force_n[n];
            let x = meas.position_m[n];
            Msg::Sensor(Sensor {
                link: n,
                force_n: f.clamp(-FORCE_RANGE_N, FORCE_RANGE_N),
                position_m: x.clamp(-POSITION_RANGE_M, POSITION_RANGE_M),
                status: SensorStatus {
                    force_overload: f.abs() > FORCE_RANGE_N,
                    position_overload: x.abs() > POSITION_RANGE_M,
                    ..SensorStatus::OK
                },
            })
        };
        let pump_on = match self.plant.hpu {
            HpuParams::Constant { .. } => true,
            HpuParams::BangBang { .. } => self.st.hpu.pump_on,
        };
        // one pair's trip puts all four spools to neutral: every one of them says so
        let tripped = [self.any_tripped(); N_LINKS];
        let u = self.applied();
        let active = std::array::from_fn(|n| {
            self.armed[n / 2] && !self.any_tripped() && self.enable[n] && u[n].is_finite()
        });
        [
            (Target::Link(0), sensor(0)),
            (Target::Link(1), sensor(1)),
            (Target::Link(2), sensor(2)),
            (Target::Link(3), sensor(3)),
            (
                Target::Hpu,
                Msg::Hpu(Hpu {
                    supply_pa: meas.supply_pa.clamp(0.0, SUPPLY_RANGE_PA),
                    pump_on,
                    pressure_valid: true,
                }),
            ),
            (
                Target::ValveStatus,
                Msg::ValveStatus(ValveStatus {
                    wd_tripped: tripped,
                    active,
                }),
            ),
        ]
    }

    fn reply(&mut self, meas: &Measurement, alive: u8) -> Reply {
        let msgs = self.messages(meas);
        let t = self.t;
        let silent = self
            .cfg
            .faults
            .iter()
            .any(|f| f.kind == FaultKind::Silence && f.window_contains(t));
        let mut out: Reply = [None; REPLY_FRAMES];
        for (i, (target, msg)) in msgs.into_iter().enumerate() {
            if silent {
                self.stats.suppressed += 1;
                continue;
            }
            out[i] = self.faulted_frame(target, msg, alive);
            match out[i] {
                Some(_) => self.stats.sent += 1,
                None => self.stats.suppressed += 1,
            }
        }
        out
    }

    /// Apply every active fault on `target` to one message; `None` when dropped.
    fn faulted_frame(&mut self, target: Target, mut msg: Msg, mut alive: u8) -> Option<Outgoing> {
        let t = self.t;
        let (mut drop, mut bad_crc, mut unchecked, mut delay_s) = (false, false, false, 0.0);
        let mut hit = false;
        for (f, fs) in self.cfg.faults.iter().zip(self.fstate.iter_mut()) {
            let spent = f.count.is_some_and(|c| fs.used >= c);
            if !f.hits(target) || !f.window_contains(t) || spent {
                continue;
            }
            match f.kind {
                FaultKind::Drop { rate } => {
                    if rate >= 1.0 || self.fault_rng.uniform() < rate {
                        drop = true;
                    } else {
                        continue;
                    }
                }
                FaultKind::BadCrc => bad_crc = true,
                FaultKind::FrozenCounter => alive = *fs.frozen_alive.get_or_insert(alive),
                FaultKind::Stuck => msg = *fs.stuck.get_or_insert(msg),
                FaultKind::OutOfRange => {
                    unchecked = true;
                    match &mut msg {
                        Msg::Sensor(s) => s.force_n = FORCE_OOR_N,
                        Msg::Hpu(h) => h.supply_pa = SUPPLY_OOR_PA,
                        _ => {}
                    }
                }
                FaultKind::Delay { delay_s: d } => delay_s = d,
                FaultKind::Silence | FaultKind::HpuLoss { .. } => continue,
            }
            fs.used += 1;
            hit = true;
        }
        if hit {
            self.stats.faulted += 1;
        }
        if drop {
            return None;
        }
        let mut frame = if unchecked {
            codec::encode_unchecked(&msg, alive)
        } else {
            codec::encode(&msg, alive).unwrap_or_else(|_| codec::encode_unchecked(&msg, alive))
        };
        if bad_crc {
            let d = frame.data_mut();
            let last = d.len() - 1;
            d[last] ^= 0xA5;
        }
        Some(Outgoing { frame, delay_s })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::presets;

    fn sync(cycle: u16) -> Frame {
        codec::encode(
            &Msg::Sync(Sync {
                cycle,
                period_s: 2.5e-3,
            }),
            0,
        )
        .unwrap()
    }

    fn status(r: &Reply) -> ValveStatus {
        match decode(&r[REPLY_FRAMES - 1].unwrap().frame).unwrap().msg {
            Msg::ValveStatus(v) => v,
            m => panic!("{m:?}"),
        }
    }

    #[test]
    fn real_time_watchdog_follows_the_wall_clock() {
        let cfg = EmuConfig {
            lockstep: false,
            seed: 1,
            faults: vec![],
            watchdog: Watchdog::DEFAULT,
        };
        let mut e = Emulator::new(presets::load("vcuuv").unwrap(), cfg);
        e.on_frame(&sync(0), 0.5).unwrap();
        for v in ValveCmd::pairs(&[0.1; 4], &[true; 4]) {
            let f = codec::encode(&Msg::ValveCmd(v), 0).unwrap();
            assert!(e.on_frame(&f, 0.501).is_none());
        }
        assert_eq!(e.stats().valve_cmds, 2);
        let r = e.on_frame(&sync(1), 0.5025).unwrap();
        assert_eq!(status(&r).active, [true; 4]);
        assert!((e.time() - 0.5025).abs() < 1e-12);
        // 30 ms of wall time later without commands: tripped, however far the plant got
        e.advance(0.5325);
        let r = e.on_frame(&sync(2), 0.533).unwrap();
        assert_eq!(status(&r).wd_tripped, [true; 4]);
        // a machine too slow for the plant: the excess is skipped and counted
        e.advance(10.0);
        let lost = (0.030 - MAX_CATCH_UP_S) + (10.0 - 0.533 - MAX_CATCH_UP_S);
        assert!(
            (e.stats().lost_s - lost).abs() < 1e-9,
            "{}",
            e.stats().lost_s
        );
    }
}
