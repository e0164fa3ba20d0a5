//! When the next state sample will be published: the receive side's model of the daemon's
//! schedule. finforced publishes once per period on an absolute-deadline grid
//! (`t0 + k P`), a wake-up latency and the cycle's compute after each deadline. From the stamps
//! of the samples received ([`super::CycleState::published_mono_ns`], CLOCK_MONOTONIC, the
//! clock every finforce process shares) this estimates the grid's phase as the earliest
//! publish, so that a subscriber can sleep until just before the next one and poll only in a
//! short window around it ([`Window`]), instead of polling all the time (a core) or sleeping a
//! fixed interval (the interval's latency) or waiting on the event (a syscall on the control
//! thread per cycle and the wake-up of a sleeping process, about 40 us here).
//!
//! Pure: no clock reads (times come in as arguments), no allocation. A schedule that does not
//! fit a grid (a lock-step daemon, publishing when the emulator answers; a stopped daemon) is
//! not "locked" and yields no window: the caller waits on the event instead.

/// Samples per phase correction: the phase follows the earliest publish of each such run.
const RUN: u32 = 400;
/// Of the last 64 samples (or windows), at least this many on the grid to trust it.
const LOCK_HITS: u32 = 48;
/// This many samples in a row off the grid start the estimate again from their earliest.
const OFF_RUN: u32 = 16;

/// The window to poll in: from `start_ns` (sleep until then) to `end_ns` (the next window's
/// start: give up, count a miss), CLOCK_MONOTONIC ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Start polling, ns.
    pub start_ns: u64,
    /// Stop polling, ns.
    pub end_ns: u64,
}

/// The phase estimate and its lock.
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    /// Poll this long before the expected publish, ns (covers the poller's own wake-up latency).
    lead_ns: u64,
    /// A publish later than this after its grid point is off the schedule, ns (the daemon's
    /// wake-up and compute stay within it).
    hold_ns: u64,
    period_ns: u64,
    /// The grid's phase (the earliest publish seen, mod the period), ns; `None` before a sample.
    phase_ns: Option<u64>,
    /// The grid point of the latest sample, ns.
    last_grid_ns: u64,
    /// The smallest offset from the grid in the current run, ns.
    run_min_ns: u64,
    run_n: u32,
    /// Consecutive samples off the grid, and their smallest offset, ns.
    off_n: u32,
    off_min_ns: u64,
    /// One bit per recent sample or missed window: 1 on the grid.
    hits: u64,
    /// Samples and windows seen since the last reset (the lock needs 64).
    seen: u32,
}

impl Pacer {
    /// A pacer polling from `lead_ns` before each expected publish, counting one later than
    /// `hold_ns` after its deadline as off the schedule.
    pub fn new(lead_ns: u64, hold_ns: u64) -> Self {
        Self {
            lead_ns,
            hold_ns,
            period_ns: 0,
            phase_ns: None,
            last_grid_ns: 0,
            run_min_ns: u64::MAX,
            run_n: 0,
            off_n: 0,
            off_min_ns: u64::MAX,
            hits: 0,
            seen: 0,
        }
    }

    fn reset(&mut self, period_ns: u64) {
        *self = Self::new(self.lead_ns, self.hold_ns);
        self.period_ns = period_ns;
    }

    /// A sample published at `stamp_ns` by a daemon running with period `period_s`.
    pub fn observe(&mut self, stamp_ns: u64, period_s: f64) {
        let p = if period_s.is_finite() && period_s > 0.0 && period_s <= 1.0 {
            (period_s * 1e9).round() as u64
        } else {
            0
        };
        if p == 0 || stamp_ns == 0 {
            self.reset(0);
            return;
        }
        if p != self.period_ns {
            self.reset(p);
        }
        let phase = *self.phase_ns.get_or_insert(stamp_ns % p);
        // the offset from the grid, wrapped into [-P/2, P/2)
        let mut d = ((stamp_ns % p + p - phase) % p) as i64;
        if d >= (p / 2) as i64 {
            d -= p as i64;
        }
        if d < 0 && d.unsigned_abs() <= self.hold_ns {
            // published just before the grid point: the grid is earlier than believed (the
            // first samples were late)
            self.phase_ns = Some((phase + p - d.unsigned_abs()) % p);
            d = 0;
        }
        // far before it is off the grid, as far after it as it is before the next point
        let d = if d < 0 {
            (d + p as i64) as u64
        } else {
            d as u64
        };
        self.last_grid_ns = stamp_ns - d;
        self.push(d <= self.hold_ns);
        if d > self.hold_ns {
            self.off_n += 1;
            self.off_min_ns = self.off_min_ns.min(d);
        } else {
            self.off_n = 0;
            self.off_min_ns = u64::MAX;
        }
        self.run_min_ns = self.run_min_ns.min(d);
        self.run_n += 1;
        if self.off_n >= OFF_RUN {
            // a run of samples all off the grid: a new schedule (a restarted daemon); start
            // again from its earliest
            self.shift_later(self.off_min_ns);
        } else if self.run_n >= RUN {
            // the earliest publish of the run: the grid moved later (or the estimate was late)
            self.shift_later(self.run_min_ns);
        }
    }

    fn shift_later(&mut self, by_ns: u64) {
        if let Some(ph) = self.phase_ns.as_mut() {
            *ph = (*ph + by_ns) % self.period_ns;
            self.last_grid_ns += by_ns;
        }
        self.run_min_ns = u64::MAX;
        self.run_n = 0;
        self.off_n = 0;
        self.off_min_ns = u64::MAX;
    }

    /// A window polled without a sample: the schedule slipped (an overrun, a stopped daemon).
    pub fn missed(&mut self) {
        self.push(false);
    }

    fn push(&mut self, hit: bool) {
        self.hits = (self.hits << 1) | u64::from(hit);
        self.seen = self.seen.saturating_add(1);
    }

    /// Whether the recent samples fit the grid.
    pub fn locked(&self) -> bool {
        self.phase_ns.is_some() && self.seen >= 64 && self.hits.count_ones() >= LOCK_HITS
    }

    /// The window of the next publish that can still be polled for at `now_ns` (its end not
    /// yet passed), after the latest sample's; `None` unless locked. It runs from `lead`
    /// before the grid point to the next window's start: a publish that comes late (an
    /// overrun) is still polled for, not waited for, and counts against the lock.
    pub fn window(&self, now_ns: u64) -> Option<Window> {
        if !self.locked() {
            return None;
        }
        let p = self.period_ns;
        let lead = self.lead_ns.min(p / 2);
        let mut grid = self.last_grid_ns + p;
        if grid + p - lead <= now_ns {
            grid += (now_ns - (grid + p - lead)) / p * p + p;
        }
        Some(Window {
            start_ns: grid - lead,
            end_ns: grid + p - lead,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const P: u64 = 2_500_000;

    fn pacer() -> Pacer {
        Pacer::new(150_000, 300_000)
    }

    #[test]
    fn a_grid_with_jitter_locks_onto_its_earliest_publish() {
        let mut p = pacer();
        let t0 = 1_000_000_123;
        for k in 0..500u64 {
            // latencies 20-90 us, the earliest 20 us
            let lat = 20_000 + (k * 7919 % 71) * 1000;
            assert!(k < 64 || p.locked(), "locked by sample {k}");
            p.observe(t0 + k * P + lat, 0.0025);
        }
        assert!(p.locked());
        let last_grid = t0 + 499 * P + 20_000;
        let w = p.window(last_grid + 100_000).unwrap();
        assert_eq!(w.start_ns, last_grid + P - 150_000);
        assert_eq!(
            w.end_ns,
            last_grid + 2 * P - 150_000,
            "until the next window"
        );
        // later than a whole window: the next one not yet over
        let w = p.window(last_grid + 3 * P - 150_001).unwrap();
        assert_eq!(w.end_ns, last_grid + 3 * P - 150_000);
        let w = p.window(last_grid + 3 * P - 150_000).unwrap();
        assert_eq!(w.start_ns, last_grid + 3 * P - 150_000);
        assert_eq!(w.end_ns, last_grid + 4 * P - 150_000);
    }

    #[test]
    fn a_lock_step_schedule_never_locks() {
        let mut p = pacer();
        let mut t = 5_000_000_000u64;
        for k in 0..2000u64 {
            t += 700_000 + (k * 104_729 % 1_900) * 1000; // 0.7 to 2.6 ms apart, no grid
            p.observe(t, 0.0025);
            assert!(k < 64 || !p.locked() || p.hits.count_ones() >= LOCK_HITS);
        }
        assert!(!p.locked(), "{:b}", p.hits);
        assert_eq!(p.window(t), None);
    }

    #[test]
    fn missed_windows_unlock_and_a_new_schedule_is_found() {
        let mut p = pacer();
        for k in 0..100u64 {
            p.observe(7 * P + k * P + 30_000, 0.0025);
        }
        assert!(p.locked());
        for _ in 0..17 {
            p.missed();
        }
        assert!(!p.locked(), "a daemon that stopped publishing");
        // restarted 1.1 ms later in the period: found again within OFF_RUN + 64 samples
        for k in 0..(OFF_RUN as u64 + 64) {
            p.observe(1_000 * P + k * P + 1_130_000, 0.0025);
        }
        assert!(p.locked());
        let w = p
            .window(1_000 * P + (OFF_RUN as u64 + 63) * P + 1_200_000)
            .unwrap();
        assert_eq!(w.start_ns % P, 1_130_000 - 150_000);
    }

    #[test]
    fn no_period_or_no_stamp_is_no_schedule() {
        let mut p = pacer();
        for k in 0..100u64 {
            p.observe(k * P + 30_000, 0.0);
        }
        assert!(!p.locked());
        for k in 0..100u64 {
            p.observe(k * P + 30_000, 0.0025);
        }
        assert!(p.locked());
        p.observe(0, 0.0025);
        assert!(!p.locked(), "an unstamped sample resets");
    }

    proptest! {
        // fewer samples than a run, so the phase is the earliest publish seen so far
        #[test]
        fn windows_cover_every_publish_no_earlier_than_the_lead(
            t0 in 1_000_000_000u64..2_000_000_000,
            lats in proptest::collection::vec(0u64..250_000, 64..(RUN as usize)),
        ) {
            let mut p = pacer();
            let mut earliest = u64::MAX;
            for (k, &lat) in lats.iter().enumerate() {
                let stamp = t0 + k as u64 * P + lat;
                if let Some(w) = p.window(t0 + k as u64 * P - P / 2) {
                    prop_assert!(stamp <= w.end_ns, "sample {} at {} after {:?}", k, stamp, w);
                    if lat + 150_000 >= earliest {
                        prop_assert!(w.start_ns <= stamp, "sample {} at {} before {:?}", k, stamp, w);
                    }
                }
                p.observe(stamp, 0.0025);
                earliest = earliest.min(lat);
            }
            prop_assert!(p.locked());
        }
    }
}
