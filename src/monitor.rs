//! What `finctl attach` keeps of the state stream: the latest sample, per-link traces of
//! reference and measured force over a window, the events worth a line (fault latched or
//! cleared, e-stop, configuration generation, daemon restart, missed samples) and timing
//! histograms of the published wake-up latency and compute time. Pure and bounded: every
//! buffer has a fixed capacity. Rendering is the binary's (`src/bin/finctl/attach.rs`).

use std::collections::VecDeque;
use std::time::Duration;

use crate::contract::NO_SCHEDULE;
use crate::contract::{fault_name, state_name};
use crate::daemon::timing::Histogram;
use crate::ipc::CycleState;
use crate::model::N_LINKS;

/// Edges of the coarse timing bins shown as bars, us (the last bin is everything above).
pub const BIN_EDGES_US: [u64; 7] = [10, 20, 50, 100, 200, 500, 1000];

/// One point of a force trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    /// Daemon time, s.
    pub t_s: f64,
    /// Reference (force modes) or 0, N.
    pub reference_n: f64,
    /// Measured force, N.
    pub measured_n: f64,
    /// Mechanical power into the fin, W.
    pub mech_w: f64,
    /// Hydraulic power drawn, W.
    pub hydraulic_w: f64,
}

/// The attached view's memory.
#[derive(Debug, Clone)]
pub struct Monitor {
    /// Newest sample.
    pub latest: Option<CycleState>,
    traces: [VecDeque<TracePoint>; N_LINKS],
    capacity: usize,
    events: VecDeque<String>,
    /// Published wake-up latency.
    pub wake: Histogram,
    /// Published compute time.
    pub compute: Histogram,
    /// Coarse bins of wake-up latency and compute time, [`BIN_EDGES_US`].
    pub bins: [[u64; BIN_EDGES_US.len() + 1]; 2],
    /// Samples seen.
    pub samples: u64,
    /// Cycles missing between samples.
    pub missed: u64,
    /// The newest sample came from a lock-step daemon: no schedule, no wake-up latency.
    pub lockstep: bool,
}

const MAX_EVENTS: usize = 64;

fn bin_of(ns: u64) -> usize {
    BIN_EDGES_US
        .iter()
        .position(|&e| ns < e * 1000)
        .unwrap_or(BIN_EDGES_US.len())
}

impl Monitor {
    /// Keep `window` of trace at the daemon's rate `rate_hz`.
    pub fn new(window: Duration, rate_hz: f64) -> Self {
        let capacity = (window.as_secs_f64() * rate_hz).ceil().max(2.0) as usize;
        Self {
            latest: None,
            traces: std::array::from_fn(|_| VecDeque::with_capacity(capacity)),
            capacity,
            events: VecDeque::with_capacity(MAX_EVENTS),
            wake: Histogram::default(),
            compute: Histogram::default(),
            bins: [[0; BIN_EDGES_US.len() + 1]; 2],
            samples: 0,
            missed: 0,
            lockstep: false,
        }
    }

    fn event(&mut self, cycle: u64, what: String) {
        if self.events.len() == MAX_EVENTS {
            self.events.pop_front();
        }
        self.events.push_back(format!("cycle {cycle:>8}: {what}"));
    }

    /// Take one sample.
    pub fn push(&mut self, s: &CycleState) {
        if let Some(prev) = self.latest {
            self.compare(&prev, s);
        } else {
            self.event(s.cycle, format!("attached: {}", state_name(s.state)));
        }
        let t_s = s.t_wake_ns as f64 * 1e-9;
        for (n, l) in s.links.iter().enumerate() {
            let tr = &mut self.traces[n];
            if tr.len() == self.capacity {
                tr.pop_front();
            }
            let force_mode = matches!(l.mode, 2 | 3);
            tr.push_back(TracePoint {
                t_s,
                reference_n: if force_mode { l.reference } else { f64::NAN },
                measured_n: l.force_n,
                mech_w: l.power.mech_w,
                hydraulic_w: l.power.hydraulic_w,
            });
        }
        self.lockstep = s.wake_latency_ns == NO_SCHEDULE;
        if !self.lockstep {
            self.wake.record(Duration::from_nanos(s.wake_latency_ns));
            self.bins[0][bin_of(s.wake_latency_ns)] += 1;
        }
        self.compute.record(Duration::from_nanos(s.compute_ns));
        self.bins[1][bin_of(s.compute_ns)] += 1;
        self.samples += 1;
        self.latest = Some(*s);
    }

    fn compare(&mut self, prev: &CycleState, s: &CycleState) {
        let k = s.cycle;
        if s.cycle <= prev.cycle {
            self.traces.iter_mut().for_each(VecDeque::clear);
            self.event(k, "finforced restarted".into());
        } else if s.cycle > prev.cycle + 1 {
            self.missed += s.cycle - prev.cycle - 1;
            self.event(k, format!("{} samples missed", s.cycle - prev.cycle - 1));
        }
        for n in 0..N_LINKS {
            let (a, b) = (prev.links[n].fault, s.links[n].fault);
            if a != b {
                let what = match fault_name(b) {
                    Some(f) => format!("link {}: FAULT {f}, valve neutral", n + 1),
                    None => format!("link {}: fault cleared", n + 1),
                };
                self.event(k, what);
            }
        }
        for n in 0..N_LINKS {
            let (a, b) = (&prev.links[n].contact, &s.links[n].contact);
            if a.latched != b.latched {
                let what = if b.latched == 1 {
                    format!(
                        "link {}: CONTACT ({:.0} N at the rod, threshold {:.0} N)",
                        n + 1,
                        b.force_n,
                        b.threshold_n
                    )
                } else {
                    format!("link {}: contact cleared", n + 1)
                };
                self.event(k, what);
            }
        }
        if prev.estop != s.estop {
            let what = if s.estop == 1 {
                "E-STOP latched"
            } else {
                "e-stop cleared"
            };
            self.event(k, what.into());
        }
        if prev.generation != s.generation {
            self.event(k, format!("configuration generation {}", s.generation));
        }
        if prev.state != s.state {
            self.event(k, format!("daemon {}", state_name(s.state)));
        }
    }

    /// Link `n`'s trace, oldest first.
    pub fn trace(&self, n: usize) -> impl Iterator<Item = &TracePoint> {
        self.traces[n].iter()
    }

    /// The events, oldest first.
    pub fn events(&self) -> impl DoubleEndedIterator<Item = &String> {
        self.events.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(cycle: u64) -> CycleState {
        let mut s = CycleState {
            cycle,
            t_wake_ns: cycle * 2_500_000,
            wake_latency_ns: 15_000,
            compute_ns: 4_000,
            ..CycleState::default()
        };
        s.links[2].mode = 3;
        s.links[2].reference = 10.0;
        s.links[2].force_n = 9.0;
        s
    }

    #[test]
    fn traces_are_bounded_and_keep_the_newest() {
        let mut m = Monitor::new(Duration::from_secs(1), 10.0);
        for k in 0..25 {
            m.push(&sample(k));
        }
        let t: Vec<f64> = m.trace(2).map(|p| p.t_s).collect();
        assert_eq!(t.len(), 10);
        assert!((t[9] - 24.0 * 2.5e-3).abs() < 1e-12);
        assert!(m.trace(2).all(|p| p.reference_n == 10.0));
        assert!(
            m.trace(0).all(|p| p.reference_n.is_nan()),
            "position mode: no force ref"
        );
        assert_eq!(m.bins[0][1], 25, "15 us wake-ups in the 10-20 us bin");
        assert_eq!(m.bins[1][0], 25, "4 us computes in the first bin");
        assert_eq!(m.samples, 25);
    }

    #[test]
    fn events_name_faults_estop_generations_gaps_and_restarts() {
        let mut m = Monitor::new(Duration::from_secs(1), 400.0);
        m.push(&sample(0));
        let mut s = sample(1);
        s.links[1].fault = crate::daemon::fault::FaultCode::BadCrc as u8;
        m.push(&s);
        let mut s = sample(5);
        s.estop = 1;
        s.generation = 2;
        m.push(&s);
        let mut s = sample(6);
        s.links[3].contact.latched = 1;
        s.links[3].contact.force_n = 80.0;
        s.links[3].contact.threshold_n = 30.0;
        m.push(&s);
        m.push(&sample(7));
        m.push(&sample(0));
        let ev: Vec<&String> = m.events().collect();
        let has = |w: &str| ev.iter().any(|e| e.contains(w));
        assert!(has("link 2: FAULT bad-crc"), "{ev:?}");
        assert!(has("3 samples missed") && has("E-STOP latched"), "{ev:?}");
        assert!(has("configuration generation 2") && has("link 2: fault cleared"));
        assert!(
            has("e-stop cleared") && has("finforced restarted"),
            "{ev:?}"
        );
        assert!(
            has("link 4: CONTACT (80 N at the rod, threshold 30 N)")
                && has("link 4: contact cleared"),
            "{ev:?}"
        );
        assert_eq!(m.missed, 3);
        assert_eq!(m.trace(2).count(), 1, "a restart starts the traces over");
        for _ in 0..100 {
            m.push(&sample(0));
        }
        assert!(m.events().count() <= MAX_EVENTS);
    }
}
