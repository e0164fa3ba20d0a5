//! Collecting and checking one cycle's node frames (`SENSOR_L1..L4`, `HPU_STATUS`,
//! `VALVE_STATUS`) until all have come or the receive deadline passes. Each frame is decoded
//! and checked for CRC, range, alive counter (this cycle's, and advancing) and age (kernel
//! receive time against the SYNC's send time); each failure is counted per source and check,
//! and reported as a [`FaultCode`] for the fault logic. A frame of another cycle is late and
//! skipped (so a backlog drains within one cycle); a counter that repeats is stuck; a node's
//! own invalid/overload bits count as out of range. No allocation.

use std::time::{Duration, Instant, SystemTime};

use super::fault::{CycleHealth, FaultCode};
use crate::can::bus::{BusErrorKind, CanBus, RxEvent, RxFrame};
use crate::can::codec::{check_alive, id, Hpu, Msg, Sensor, ValveStatus};
use crate::can::{decode, RxError};
use crate::model::N_LINKS;

pub use crate::contract::CheckCounts;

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
            let ev = match bus.recv(deadline) {
                Ok(ev) => ev,
                Err(e) => {
                    inp.bus_error = Some(e.kind());
                    break;
                }
            };
            let Some(ev) = ev else {
                if Instant::now() >= deadline {
                    break;
                }
                continue;
            };
            let rx = match ev {
                RxEvent::Frame(f) => f,
                RxEvent::Error(e) => {
                    bump(&mut self.counters.error_frames);
                    inp.error_class = e.class;
                    continue;
                }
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
        inp.health.link.copy_from_slice(&fail[..N_LINKS]);
        inp.health.hpu = fail[HPU].map(|_| FaultCode::HpuLowPressure);
        inp.health.valve = fail[VALVE];
        inp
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
                self.same[src] = if same { self.same[src] + 1 } else { 0 };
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
        let mut msgs: Vec<Msg> = (0..N_LINKS)
            .map(|link| {
                Msg::Sensor(Sensor {
                    link,
                    force_n: 10.0 * link as f64 + f64::from(alive),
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
}
