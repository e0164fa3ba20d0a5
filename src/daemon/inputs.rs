//! Collecting and checking one cycle's node frames (`SENSOR_L1..L4`, `HPU_STATUS`,
//! `VALVE_STATUS`) until all have come or the receive deadline passes. Each frame is decoded
//! and checked for CRC, range, alive counter (this cycle's, and advancing) and age (kernel
//! receive time against the SYNC's send time); each failure is counted per source and check,
//! and reported as a [`FaultCode`] for the fault logic. A frame of another cycle is late and
//! skipped (so a backlog drains within one cycle); a counter that repeats is stuck; a node's
//! own invalid/overload bits count as out of range. No allocation.

use std::time::{Duration, Instant, SystemTime};

use super::fault::{CycleHealth, FaultCode, Requests};
use crate::can::bus::{BusErrorKind, CanBus, RxEvent, RxFrame};
use crate::can::codec::{check_alive, id, Hpu, Msg, Sensor, ValveStatus};
use crate::can::{decode, RxError};
use crate::model::N_LINKS;

pub use crate::contract::CheckCounts;
use crate::contract::InputSample;

/// One more, saturating at the type's largest value (a counter never panics or wraps).
#[inline]
fn bump(c: &mut u32) {
    *c = c.saturating_add(1);
}

/// Every source's counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InputCounters {
    /// `SENSOR_L1..L4`.
    pub link: [CheckCounts; N_LINKS],
    /// `HPU_STATUS`.
    pub hpu: CheckCounts,
    /// `VALVE_STATUS`.
    pub valve: CheckCounts,
    /// Error frames from the controller.
    pub error_frames: u32,
    /// Frames of other identifiers.
    pub foreign: u32,
}

/// One cycle's checked inputs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// Per link, when its frame passed every check.
    pub sensor: [Option<Sensor>; N_LINKS],
    /// The HPU frame, when it passed.
    pub hpu: Option<Hpu>,
    /// The valve driver's status, when it passed.
    pub valve: Option<ValveStatus>,
    /// Per-source failures for the fault logic.
    pub health: CycleHealth,
    /// Last error frame's class bits seen this cycle (0: none).
    pub error_class: u32,
    /// The receive failed this cycle (the sources not yet in count as missing).
    pub bus_error: Option<BusErrorKind>,
}

/// Everything one cycle's control reads from outside the daemon: the node frames as checked,
/// the operator's requests and the periods skipped before it. [`super::cycle::run_cycle`] gathers it from
/// the bus and the [`Control`] atomics; every state logs it (`CycleState::inputs`); replay
/// (`sim::log_replay`) feeds a logged one back through [`super::cycle::Daemon::control`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleInput {
    /// Per link: the sensor frame's (force N, position m), when it passed its checks.
    pub sensor: [Option<(f64, f64)>; N_LINKS],
    /// The HPU frame's supply pressure, Pa, when it passed.
    pub supply_pa: Option<f64>,
    /// The valve driver's `active` bits, when its status frame passed.
    pub valve_active: Option<[bool; N_LINKS]>,
    /// What the input checks found (sensor frames, HPU, valve status and watchdog bits); the
    /// daemon's own findings (tracking, spool inactive, non-finite) are added by
    /// [`super::cycle::Daemon::control`].
    pub checks: CycleHealth,
    /// The operator's requests taken at this cycle's start.
    pub req: Requests,
    /// Periods skipped before this cycle (an overrun).
    pub gap: u32,
    /// The final cycle: every valve neutral.
    pub neutral: bool,
}

impl CycleInput {
    /// As the state logs it.
    pub fn sample(&self) -> InputSample {
        let code = |c: Option<FaultCode>| c.map_or(0, |c| c as u8);
        let bits = |b: [bool; N_LINKS]| (0..N_LINKS).fold(0u8, |a, n| a | u8::from(b[n]) << n);
        let mut present = bits(self.sensor.map(|s| s.is_some()));
        present |= u8::from(self.supply_pa.is_some()) << 4;
        present |= u8::from(self.valve_active.is_some()) << 5;
        InputSample {
            force_n: self.sensor.map(|s| s.map_or(0.0, |s| s.0)),
            position_m: self.sensor.map(|s| s.map_or(0.0, |s| s.1)),
            supply_pa: self.supply_pa.unwrap_or(0.0),
            gap: self.gap,
            present,
            valve_bits: bits(self.valve_active.unwrap_or_default())
                | bits(self.checks.valve_watchdog) << 4,
            link_check: self.checks.link.map(code),
            hpu_check: code(self.checks.hpu),
            valve_check: code(self.checks.valve),
            requests: u8::from(self.req.estop) | (self.req.reset & 0x0F) << 4,
            neutral: u8::from(self.neutral),
            _pad: [0; 2],
        }
    }

    /// What a logged sample says the control read.
    pub fn from_sample(s: &InputSample) -> Self {
        let bit = |b: u8, n: usize| b >> n & 1 == 1;
        let bits = |b: u8| std::array::from_fn(|n| bit(b, n));
        CycleInput {
            sensor: std::array::from_fn(|n| {
                bit(s.present, n).then_some((s.force_n[n], s.position_m[n]))
            }),
            supply_pa: bit(s.present, 4).then_some(s.supply_pa),
            valve_active: bit(s.present, 5).then(|| bits(s.valve_bits)),
            checks: CycleHealth {
                link: s.link_check.map(FaultCode::from_code),
                hpu: FaultCode::from_code(s.hpu_check),
                valve_watchdog: bits(s.valve_bits >> 4),
                valve: FaultCode::from_code(s.valve_check),
                ..CycleHealth::default()
            },
            req: Requests {
                estop: bit(s.requests, 0),
                reset: s.requests >> 4,
            },
            gap: s.gap,
            neutral: s.neutral == 1,
        }
    }
}

/// The receiving side's memory: last alive counter per source and the counters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Receiver {
    last_alive: [Option<u8>; N_LINKS + 2],
    late_seen: [bool; N_LINKS + 2],
    last_reading: [Option<(f64, f64)>; N_LINKS],
    same: [u32; N_LINKS],
    /// Cycles of identical readings before a link counts as stuck (0: off).
    pub stuck_cycles: u32,
    /// Cumulative counts.
    pub counters: InputCounters,
}

/// What one receive gives the gathering of a cycle's frames.
enum Next {
    /// A data frame to check.
    Frame(RxFrame),
    /// Nothing to check yet: wait on.
    Again,
    /// The receive failed or the deadline passed: stop gathering.
    Done,
}

const HPU: usize = N_LINKS;
const VALVE: usize = N_LINKS + 1;

fn source(frame_id: u16) -> Option<usize> {
    match frame_id {
        0x101..=0x104 => Some(usize::from(frame_id - 0x101)),
        id::HPU_STATUS => Some(HPU),
        id::VALVE_STATUS => Some(VALVE),
        _ => None,
    }
}

/// The identifiers the daemon receives.
pub const LISTEN_IDS: [u16; 6] = [
    id::SENSOR[0],
    id::SENSOR[1],
    id::SENSOR[2],
    id::SENSOR[3],
    id::HPU_STATUS,
    id::VALVE_STATUS,
];

impl Receiver {
    /// A receiver that has seen nothing; `stuck_cycles` as in the configuration.
    pub fn new(stuck_cycles: u32) -> Self {
        Self {
            stuck_cycles,
            ..Self::default()
        }
    }

    fn counts(&mut self, src: usize) -> &mut CheckCounts {
        match src {
            HPU => &mut self.counters.hpu,
            VALVE => &mut self.counters.valve,
            n => &mut self.counters.link[n],
        }
    }

    /// Count a cycle whose computation on link `n`'s inputs went non-finite.
    pub fn count_non_finite(&mut self, n: usize) {
        bump(&mut self.counters.link[n].non_finite);
    }

    /// Gather this cycle's frames. `alive` is this cycle's counter, `sync_sent` when the SYNC
    /// went out, `max_age` the oldest a frame may be relative to it (`None`: no age check, as
    /// in lock-step), `hpu_min_pa` the supply threshold. A receive error ends the gathering:
    /// it is in [`Inputs::bus_error`], and what has not come counts as missing.
    pub fn collect<B: CanBus>(
        &mut self,
        bus: &mut B,
        deadline: Instant,
        alive: u8,
        sync_sent: SystemTime,
        max_age: Option<Duration>,
        hpu_min_pa: f64,
    ) -> Inputs {
        let mut inp = Inputs::default();
        let mut got = [false; N_LINKS + 2];
        let mut fail: [Option<FaultCode>; N_LINKS + 2] = [None; N_LINKS + 2];
        self.late_seen = [false; N_LINKS + 2];
        while got.iter().any(|g| !g) {
            let rx = match self.next_frame(bus, deadline, &mut inp) {
                Next::Frame(rx) => rx,
                Next::Again => continue,
                Next::Done => break,
            };
            let Some(src) = source(rx.frame.id()) else {
                bump(&mut self.counters.foreign);
                continue;
            };
            if got[src] {
                // a duplicate within the cycle: the first one counts
                continue;
            }
            match self.check(src, &rx, alive, sync_sent, max_age) {
                Ok(msg) => {
                    got[src] = true;
                    self.accept(src, msg, hpu_min_pa, &mut inp, &mut fail);
                }
                Err(Some(code)) => {
                    got[src] = true;
                    fail[src] = Some(code);
                }
                Err(None) => {} // late frame of an earlier cycle; this cycle's may still come
            }
        }
        self.absent(&got, &mut fail);
        inp.health.link.copy_from_slice(&fail[..N_LINKS]);
        inp.health.hpu = fail[HPU].map(|_| FaultCode::HpuLowPressure);
        inp.health.valve = fail[VALVE];
        inp
    }

    /// The next data frame from the bus, or what the gathering does without one: an error
    /// frame is counted (its class kept in `inp`) and the wait goes on; a receive error (kept
    /// in `inp`) or the deadline passing ends it.
    fn next_frame<B: CanBus>(&mut self, bus: &mut B, deadline: Instant, inp: &mut Inputs) -> Next {
        let ev = match bus.recv(deadline) {
            Ok(ev) => ev,
            Err(e) => {
                inp.bus_error = Some(e.kind());
                return Next::Done;
            }
        };
        let Some(ev) = ev else {
            if Instant::now() >= deadline {
                return Next::Done;
            }
            return Next::Again;
        };
        match ev {
            RxEvent::Frame(f) => Next::Frame(f),
            RxEvent::Error(e) => {
                bump(&mut self.counters.error_frames);
                inp.error_class = e.class;
                Next::Again
            }
        }
    }

    /// Every source whose frame has not come this cycle fails: late when only another
    /// cycle's came, missing (and counted) otherwise.
    fn absent(&mut self, got: &[bool; N_LINKS + 2], fail: &mut [Option<FaultCode>; N_LINKS + 2]) {
        for src in 0..N_LINKS + 2 {
            if !got[src] {
                let late = self.late_seen[src];
                let c = self.counts(src);
                if late {
                    fail[src] = Some(FaultCode::SensorLate);
                } else {
                    bump(&mut c.missing);
                    fail[src] = Some(FaultCode::SensorMissing);
                }
            }
        }
    }

    fn accept(
        &mut self,
        src: usize,
        msg: Msg,
        hpu_min_pa: f64,
        inp: &mut Inputs,
        fail: &mut [Option<FaultCode>; N_LINKS + 2],
    ) {
        match msg {
            Msg::Sensor(s) => {
                let st = s.status;
                let bad = !st.force_valid || !st.position_valid;
                let reading = (s.force_n, s.position_m);
                let same = self.last_reading[src].replace(reading) == Some(reading);
                self.same[src] = if same {
                    self.same[src].saturating_add(1)
                } else {
                    0
                };
                if bad || st.force_overload || st.position_overload {
                    bump(&mut self.counts(src).range);
                    fail[src] = Some(FaultCode::OutOfRange);
                } else if self.stuck_cycles > 0 && self.same[src] >= self.stuck_cycles {
                    bump(&mut self.counts(src).range);
                    fail[src] = Some(FaultCode::SensorStuck);
                } else {
                    bump(&mut self.counts(src).ok);
                    inp.sensor[s.link] = Some(s);
                }
            }
            Msg::Hpu(h) => {
                if !h.pressure_valid {
                    bump(&mut self.counts(src).range);
                    fail[src] = Some(FaultCode::OutOfRange);
                } else {
                    bump(&mut self.counts(src).ok);
                    inp.hpu = Some(h);
                    if h.supply_pa < hpu_min_pa {
                        fail[src] = Some(FaultCode::HpuLowPressure);
                    }
                }
            }
            Msg::ValveStatus(v) => {
                bump(&mut self.counts(src).ok);
                inp.valve = Some(v);
                inp.health.valve_watchdog = v.wd_tripped;
            }
            _ => {}
        }
    }

    /// `Ok(msg)`: good. `Err(Some(code))`: this cycle's frame, failed. `Err(None)`: a frame
    /// of another cycle (counted late; the search for this cycle's goes on).
    fn check(
        &mut self,
        src: usize,
        rx: &RxFrame,
        alive: u8,
        sync_sent: SystemTime,
        max_age: Option<Duration>,
    ) -> Result<Msg, Option<FaultCode>> {
        let r = match decode(&rx.frame) {
            Ok(r) => r,
            Err(RxError::OutOfRange { .. }) => {
                bump(&mut self.counts(src).range);
                return Err(Some(FaultCode::OutOfRange));
            }
            Err(_) => {
                bump(&mut self.counts(src).crc);
                return Err(Some(FaultCode::BadCrc));
            }
        };
        let last = self.last_alive[src].replace(r.alive);
        match check_alive(rx.frame.id(), r.alive, alive, last) {
            Ok(()) => {}
            Err(RxError::CounterFrozen { .. }) => {
                bump(&mut self.counts(src).counter);
                return Err(Some(FaultCode::CounterStuck));
            }
            Err(_) => {
                // another cycle's frame (a backlog after a slow cycle): late; keep reading,
                // this cycle's may be queued behind it
                bump(&mut self.counts(src).late);
                self.late_seen[src] = true;
                return Err(None);
            }
        }
        if let (Some(max), Some(t)) = (max_age, rx.rx_time) {
            if t.duration_since(sync_sent).is_ok_and(|age| age > max) {
                bump(&mut self.counts(src).late);
                return Err(Some(FaultCode::SensorLate));
            }
        }
        Ok(r.msg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::can::bus::BusError;
    use crate::can::codec::{encode, SensorStatus};
    use std::collections::VecDeque;

    /// The node frames of one cycle, each received `age` after the SYNC went out at `t0`.
    struct Timed(VecDeque<RxFrame>);

    impl CanBus for Timed {
        fn send(&mut self, _: &crate::can::Frame) -> Result<(), BusError> {
            Ok(())
        }
        fn recv(&mut self, _: Instant) -> Result<Option<RxEvent>, BusError> {
            Ok(self.0.pop_front().map(RxEvent::Frame))
        }
        fn drain(&mut self) -> Result<usize, BusError> {
            Ok(0)
        }
    }

    fn cycle(alive: u8, t0: SystemTime, age: [Duration; N_LINKS + 2]) -> Timed {
        frames(alive, f64::from(alive), t0, age)
    }

    /// [`cycle`] with each link's force `10 link + offset` N.
    fn frames(alive: u8, offset: f64, t0: SystemTime, age: [Duration; N_LINKS + 2]) -> Timed {
        let mut msgs: Vec<Msg> = (0..N_LINKS)
            .map(|link| {
                Msg::Sensor(Sensor {
                    link,
                    force_n: 10.0 * link as f64 + offset,
                    position_m: 1e-3,
                    status: SensorStatus::OK,
                })
            })
            .collect();
        msgs.push(Msg::Hpu(Hpu {
            supply_pa: 20e6,
            pump_on: true,
            pressure_valid: true,
        }));
        msgs.push(Msg::ValveStatus(ValveStatus {
            wd_tripped: [false; N_LINKS],
            active: [true; N_LINKS],
        }));
        Timed(
            msgs.iter()
                .zip(age)
                .map(|(m, a)| RxFrame {
                    frame: encode(m, alive).unwrap(),
                    rx_time: Some(t0 + a),
                })
                .collect(),
        )
    }

    /// A reading that never changes, with the stuck check off (`stuck_cycles = 0`), counts
    /// up without end: past `u32::MAX` cycles (124 days at 400 Hz) it stays there, never an
    /// overflow that would stop the daemon.
    #[test]
    fn an_unchanging_reading_without_the_stuck_check_never_overflows_its_count() {
        let mut r = Receiver::new(0);
        let t0 = SystemTime::UNIX_EPOCH + Duration::from_secs(1_000_000);
        let end = Instant::now() + Duration::from_secs(1);
        let age = [Duration::from_micros(300); N_LINKS + 2];
        r.collect(&mut frames(1, 0.0, t0, age), end, 1, t0, None, 5e6);
        r.same = [u32::MAX; N_LINKS];
        // the next alive code, the same readings again
        let again = r.collect(&mut frames(2, 0.0, t0, age), end, 2, t0, None, 5e6);
        assert_eq!(again.health.link, [None; N_LINKS], "{again:?}");
        assert_eq!(r.same, [u32::MAX; N_LINKS]);
    }

    /// On the wall clock (the daemon outside lock-step) a frame received after the receive
    /// deadline is late, `sensor-late`, and counted; the fault matrix's `delay` row cannot show
    /// it (lock-step has no deadline).
    #[test]
    fn a_frame_past_the_receive_deadline_is_late() {
        let mut r = Receiver::new(40);
        let t0 = SystemTime::UNIX_EPOCH + Duration::from_secs(1_000_000);
        let max = Some(Duration::from_micros(1500));
        let on_time = [Duration::from_micros(300); N_LINKS + 2];
        let end = Instant::now() + Duration::from_secs(1);
        let first = r.collect(&mut cycle(1, t0, on_time), end, 1, t0, max, 5e6);
        assert_eq!(first.health.link, [None; N_LINKS], "{first:?}");
        let mut late = on_time;
        late[2] = Duration::from_micros(3300); // the emulator's `delay:link=3,ms=3`
        let second = r.collect(&mut cycle(2, t0, late), end, 2, t0, max, 5e6);
        assert_eq!(
            second.health.link,
            [None, None, Some(FaultCode::SensorLate), None]
        );
        assert_eq!(second.sensor[2], None);
        assert_eq!(r.counters.link[2].late, 1);
        // without an age check (lock-step) the same frame is good
        let third = r.collect(&mut cycle(3, t0, late), end, 3, t0, None, 5e6);
        assert_eq!(third.health.link, [None; N_LINKS]);
    }

    #[test]
    fn counters_saturate_instead_of_wrapping() {
        let mut c = u32::MAX - 1;
        bump(&mut c);
        bump(&mut c);
        assert_eq!(c, u32::MAX);
    }

    mod logged {
        use super::super::*;
        use proptest::prelude::*;

        fn fault() -> impl Strategy<Value = Option<FaultCode>> {
            prop::option::of(prop::sample::select(FaultCode::ALL.to_vec()))
        }

        fn reading() -> impl Strategy<Value = Option<(f64, f64)>> {
            prop::option::of((-8192.0..8192.0f64, -0.032..0.032f64))
        }

        prop_compose! {
            fn input()(
                sensor in [reading(), reading(), reading(), reading()],
                supply_pa in prop::option::of(0.0..25e6f64),
                valve_active in prop::option::of(any::<[bool; N_LINKS]>()),
                link in [fault(), fault(), fault(), fault()],
                hpu in fault(),
                valve in fault(),
                valve_watchdog in any::<[bool; N_LINKS]>(),
                estop in any::<bool>(),
                reset in 0u8..16,
                gap in any::<u32>(),
                neutral in any::<bool>(),
            ) -> CycleInput {
                CycleInput {
                    sensor,
                    supply_pa,
                    valve_active,
                    checks: CycleHealth { link, hpu, valve, valve_watchdog, ..CycleHealth::default() },
                    req: Requests { estop, reset },
                    gap,
                    neutral,
                }
            }
        }

        proptest! {
            /// What the state logs reads back as what the control read, bit for bit, and
            /// through JSON as finlog writes it (replay rests on both).
            #[test]
            fn a_logged_input_reads_back_exactly(i in input()) {
                let s = i.sample();
                prop_assert_eq!(CycleInput::from_sample(&s), i);
                let json = serde_json::to_string(&s).unwrap();
                let v: serde_json::Value = serde_json::from_str(&json).unwrap();
                for n in 0..N_LINKS {
                    prop_assert_eq!(v["force_n"][n].as_f64().unwrap().to_bits(), s.force_n[n].to_bits());
                    prop_assert_eq!(v["position_m"][n].as_f64().unwrap().to_bits(), s.position_m[n].to_bits());
                }
                prop_assert_eq!(v["supply_pa"].as_f64().unwrap().to_bits(), s.supply_pa.to_bits());
            }
        }
    }
}
