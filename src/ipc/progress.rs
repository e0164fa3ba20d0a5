//! `finforce/log-progress`: how far each logger has read `finforce/state`, so that a lock-step
//! daemon never outruns its logger.
//!
//! In real time the daemon never opens this service and never waits for anyone: a logger that
//! falls [`STATE_BUFFER`] samples behind loses its oldest ones (safe overflow) and counts the
//! gap. A lock-step daemon (tests on vcan0, `tools/demo`, benches) runs its cycles as fast as
//! the emulator answers, which on a loaded 2-core machine is faster than finlog can write:
//! it lost samples (a fit that needs every cycle failed on one). So in lock-step, before each
//! cycle, the daemon reads the loggers' progress ([`LoggerPace::keep_pace`]) and, while a
//! logger that has read something trails by [`HOLD_LAG`] samples or more, waits (1 ms sleeps):
//! - up to its `wait` without progress (a stopped or hung logger), then goes on without that
//!   logger (said once, as a warning) until it reads again;
//! - not at all for a logger that said it leaves ([`LEAVING`], finlog's last report) or whose
//!   process is gone (a SIGKILL: checked in `/proc` while waiting);
//! - not for a logger that has read nothing yet: one that attaches mid-run gets its first
//!   sample only with the daemon's next publish;
//! - never past a stop, an e-stop or a reset: that cycle comes at once.
//!
//! Each logger reports every [`REPORT_EVERY`] samples ([`ProgressReporter`]), so it never
//! trails by more than `HOLD_LAG + REPORT_EVERY` samples, well inside its buffer. Not real
//! time (lock-step and finlog only): the waits sleep, a give-up logs.

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;

use super::{iox, node, IpcError, Service, STATE_BUFFER};

/// The progress service.
pub const PROGRESS_SERVICE: &str = "finforce/log-progress";
/// Loggers whose progress a lock-step daemon follows (and publishers the service admits).
pub const MAX_LOGGERS: usize = 4;
/// A logger this many samples behind holds a lock-step daemon (half its buffer).
pub const HOLD_LAG: u64 = STATE_BUFFER as u64 / 2;
/// A logger reports its progress every this many samples.
pub const REPORT_EVERY: u64 = 64;
/// The cycle a logger reports as it leaves: wait no more for it.
pub const LEAVING: u64 = u64::MAX;
/// The default longest wait for a logger that makes no progress.
pub const DEFAULT_WAIT: Duration = Duration::from_secs(10);

/// One logger's report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("finforce::LogProgress")]
pub struct LogProgress {
    /// The logger's process id.
    pub pid: u64,
    /// The last cycle it has taken from `finforce/state` ([`LEAVING`] as it leaves).
    pub cycle: u64,
}

type ProgressService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, LogProgress, ()>;

fn open_or_create(node: &Node<Service>) -> Result<ProgressService, IpcError> {
    let name = ServiceName::new(PROGRESS_SERVICE).map_err(iox("service name"))?;
    node.service_builder(&name)
        .publish_subscribe::<LogProgress>()
        .max_publishers(MAX_LOGGERS)
        .max_subscribers(2)
        .subscriber_max_buffer_size(4 * MAX_LOGGERS)
        // no history: a daemon that starts must not take the last run's progress for this one's
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(iox("open or create finforce/log-progress"))
}

/// A logger's side: reports what it has taken.
pub struct ProgressReporter {
    _node: Node<Service>,
    _service: ProgressService,
    publisher: IoxPublisher<Service, LogProgress, ()>,
    pid: u64,
    reported: Option<u64>,
}

impl ProgressReporter {
    /// Open (or create) the service and its publisher. Fails when [`MAX_LOGGERS`] loggers
    /// already report: this one may then miss samples of a lock-step daemon.
    pub fn create(name: &str) -> Result<Self, IpcError> {
        let node = node(name)?;
        let service = open_or_create(&node)?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(iox("create the progress publisher"))?;
        Ok(Self {
            _node: node,
            _service: service,
            publisher,
            pid: u64::from(std::process::id()),
            reported: None,
        })
    }

    /// Cycle `cycle` was taken: reported when it is the first, [`REPORT_EVERY`] past the last
    /// report, or before it (a new run of the daemon).
    pub fn took(&mut self, cycle: u64) -> Result<(), IpcError> {
        // a cycle before the last report: a daemon that restarted, reported at once
        if self
            .reported
            .is_some_and(|r| (r..r.saturating_add(REPORT_EVERY)).contains(&cycle))
        {
            return Ok(());
        }
        self.reported = Some(cycle);
        self.send(cycle)
    }

    /// This logger reads no more: a lock-step daemon stops waiting for it.
    pub fn leave(&mut self) -> Result<(), IpcError> {
        self.send(LEAVING)
    }

    fn send(&self, cycle: u64) -> Result<(), IpcError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(iox("loan a progress sample"))?;
        sample
            .write_payload(LogProgress {
                pid: self.pid,
                cycle,
            })
            .send()
            .map_err(iox("send a progress sample"))?;
        Ok(())
    }
}

/// One logger as the daemon follows it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Logger {
    pid: u64,
    /// The last cycle it took.
    took: u64,
    /// When `took` last advanced (or the logger was first heard).
    since: Instant,
    /// No progress for the whole wait: not waited for until it reads again.
    given_up: bool,
}

/// The loggers' progress (pure: the caller gives the time).
#[derive(Debug, Clone)]
pub struct Loggers {
    slots: [Option<Logger>; MAX_LOGGERS],
    wait: Duration,
}

impl Loggers {
    /// No logger yet; give one up after `wait` without progress.
    pub fn new(wait: Duration) -> Self {
        Self {
            slots: [None; MAX_LOGGERS],
            wait,
        }
    }

    /// Take one report, heard at `now`.
    pub fn report(&mut self, p: LogProgress, now: Instant) {
        let slot = self
            .slots
            .iter()
            .position(|s| s.is_some_and(|l| l.pid == p.pid));
        if p.cycle == LEAVING {
            if let Some(k) = slot {
                self.slots[k] = None;
            }
            return;
        }
        match slot {
            Some(k) => {
                let l = self.slots[k].as_mut().expect("found");
                // any other cycle is progress (a smaller one: the logger follows a new run)
                if p.cycle != l.took {
                    (l.took, l.since, l.given_up) = (p.cycle, now, false);
                }
            }
            None => {
                // a free slot, else one given up (most likely a logger that died)
                let free = (self.slots.iter().position(Option::is_none)).or_else(|| {
                    self.slots
                        .iter()
                        .position(|s| s.is_some_and(|l| l.given_up))
                });
                if let Some(k) = free {
                    self.slots[k] = Some(Logger {
                        pid: p.pid,
                        took: p.cycle,
                        since: now,
                        given_up: false,
                    });
                }
            }
        }
    }

    /// The logger (its pid) that holds the cycle `next` (cycles before it published): one not
    /// given up that has not taken `HOLD_LAG` of them.
    pub fn holding(&self, next: u64) -> Option<u64> {
        self.slots
            .iter()
            .flatten()
            .find(|l| !l.given_up && next.saturating_sub(l.took + 1) >= HOLD_LAG)
            .map(|l| l.pid)
    }

    /// Give up, at `now`, the first logger that holds `next` and has made no progress for the
    /// whole wait: its pid.
    pub fn give_up(&mut self, next: u64, now: Instant) -> Option<u64> {
        let wait = self.wait;
        let l = self.slots.iter_mut().flatten().find(|l| {
            !l.given_up
                && next.saturating_sub(l.took + 1) >= HOLD_LAG
                && now.saturating_duration_since(l.since) >= wait
        })?;
        l.given_up = true;
        Some(l.pid)
    }

    /// Forget the loggers for which `alive` says no.
    pub fn forget_dead(&mut self, mut alive: impl FnMut(u64) -> bool) {
        for s in &mut self.slots {
            if s.is_some_and(|l| !alive(l.pid)) {
                *s = None;
            }
        }
    }
}

/// Whether process `pid` exists (this machine's `/proc`).
fn process_alive(pid: u64) -> bool {
    std::path::Path::new("/proc").join(pid.to_string()).exists()
}

/// What a lock-step daemon's waits for its loggers came to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PaceStats {
    /// Cycles that waited.
    pub held: u64,
    /// Their waits in all, ns.
    pub held_ns: u64,
    /// Loggers given up after the whole wait without progress.
    pub given_up: u64,
}

/// A lock-step daemon's side (its control thread): follows the loggers and waits for them.
pub struct LoggerPace {
    _node: Node<Service>,
    _service: ProgressService,
    sub: IoxSubscriber<Service, LogProgress, ()>,
    loggers: Loggers,
    /// What the waits came to.
    pub stats: PaceStats,
    said: bool,
}

impl LoggerPace {
    /// Follow the loggers' progress; give one up after `wait` without progress.
    pub fn create(wait: Duration) -> Result<Self, IpcError> {
        let node = node("finforced-pace")?;
        let service = open_or_create(&node)?;
        let sub = service
            .subscriber_builder()
            .create()
            .map_err(iox("subscribe to finforce/log-progress"))?;
        Ok(Self {
            _node: node,
            _service: service,
            sub,
            loggers: Loggers::new(wait),
            stats: PaceStats::default(),
            said: false,
        })
    }

    fn read(&mut self, now: Instant) {
        // a receive error leaves the loggers as they were: at worst one is not waited for
        while let Ok(Some(s)) = self.sub.receive() {
            self.loggers.report(*s.payload(), now);
        }
    }

    /// Before cycle `next`: return at once unless a logger trails by [`HOLD_LAG`]; then wait
    /// until none does, each that holds is given up or gone, or `now` says the cycle must come
    /// (a stop, an e-stop, a reset: checked every millisecond).
    pub fn keep_pace(&mut self, next: u64, now: &dyn Fn() -> bool) {
        let t0 = Instant::now();
        self.read(t0);
        let Some(pid) = self.loggers.holding(next) else {
            return;
        };
        if !self.said {
            self.said = true;
            tracing::info!(
                "lock-step: cycle {next} waits for the logger of pid {pid}, {HOLD_LAG} samples \
                 behind (a lock-step daemon never outruns its logger; said once)"
            );
        }
        self.stats.held += 1;
        let mut checked = t0;
        while !now() {
            std::thread::sleep(Duration::from_millis(1));
            let now = Instant::now();
            self.read(now);
            if now.saturating_duration_since(checked) >= Duration::from_millis(100) {
                checked = now;
                self.loggers.forget_dead(process_alive);
            }
            while let Some(pid) = self.loggers.give_up(next, now) {
                self.stats.given_up += 1;
                tracing::warn!(
                    "lock-step: the logger of pid {pid} took no sample for {:.1} s with {HOLD_LAG} \
                     or more waiting: going on without it (its log has a gap) until it reads again",
                    self.loggers.wait.as_secs_f64()
                );
            }
            if self.loggers.holding(next).is_none() {
                break;
            }
        }
        let held = Instant::now().saturating_duration_since(t0).as_nanos();
        self.stats.held_ns += u64::try_from(held).unwrap_or(u64::MAX);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};

    const WAIT: Duration = Duration::from_secs(10);
    /// The tests that report progress under this process's pid take turns.
    static REPORTING: std::sync::Mutex<()> = std::sync::Mutex::new(());

    fn p(pid: u64, cycle: u64) -> LogProgress {
        LogProgress { pid, cycle }
    }

    #[test]
    fn a_logger_holds_from_half_its_buffer_behind_until_it_reads() {
        let t = Instant::now();
        let mut l = Loggers::new(WAIT);
        assert_eq!(l.holding(5000), None, "nobody has reported");
        l.report(p(7, 99), t);
        // cycles 0..next published, 0..=99 taken
        assert_eq!(l.holding(100 + HOLD_LAG - 1), None);
        assert_eq!(l.holding(100 + HOLD_LAG), Some(7));
        l.report(p(7, 100), t);
        assert_eq!(l.holding(100 + HOLD_LAG), None);
        // a smaller cycle: the logger follows a new run of the daemon
        l.report(p(7, 3), t);
        assert_eq!(l.holding(4 + HOLD_LAG), Some(7));
    }

    #[test]
    fn a_reporter_reports_the_first_every_report_every_and_a_new_run_at_once() {
        let _one = REPORTING.lock().unwrap_or_else(|e| e.into_inner());
        let mut r = ProgressReporter::create("finforce-progress-reporter-test").unwrap();
        r.took(10).unwrap();
        assert_eq!(r.reported, Some(10));
        r.took(10 + REPORT_EVERY - 1).unwrap();
        assert_eq!(r.reported, Some(10));
        r.took(10 + REPORT_EVERY).unwrap();
        assert_eq!(r.reported, Some(10 + REPORT_EVERY));
        r.took(2).unwrap();
        assert_eq!(r.reported, Some(2), "a new run");
    }

    #[test]
    fn a_logger_without_progress_is_given_up_until_it_reads_again() {
        let t = Instant::now();
        let mut l = Loggers::new(WAIT);
        l.report(p(7, 0), t);
        let next = 1 + HOLD_LAG;
        assert_eq!(l.give_up(next, t + WAIT - Duration::from_millis(1)), None);
        assert_eq!(l.give_up(next, t + WAIT), Some(7));
        assert_eq!(l.give_up(next, t + WAIT), None, "given up once");
        assert_eq!(l.holding(next), None);
        assert_eq!(l.holding(next + 100_000), None);
        // it reads again: followed again, from the time of that report
        let t2 = t + 3 * WAIT;
        l.report(p(7, 10), t2);
        assert_eq!(l.holding(11 + HOLD_LAG), Some(7));
        assert_eq!(l.give_up(11 + HOLD_LAG, t2 + WAIT / 2), None);
    }

    #[test]
    fn a_logger_that_leaves_or_dies_is_not_waited_for_and_the_slowest_holds() {
        let t = Instant::now();
        let mut l = Loggers::new(WAIT);
        l.report(p(1, 5000), t);
        l.report(p(2, 100), t);
        let next = 5001;
        assert_eq!(l.holding(next), Some(2), "the slower one holds");
        l.report(p(2, LEAVING), t);
        assert_eq!(l.holding(next), None);
        l.report(p(3, 100), t);
        assert_eq!(l.holding(next), Some(3));
        l.forget_dead(|pid| pid != 3);
        assert_eq!(l.holding(next), None);
        assert_eq!(l.holding(5001 + HOLD_LAG), Some(1), "the live one is kept");
    }

    #[test]
    fn a_full_table_takes_a_new_logger_in_place_of_a_given_up_one() {
        let t = Instant::now();
        let mut l = Loggers::new(WAIT);
        for pid in 1..=MAX_LOGGERS as u64 {
            l.report(p(pid, 0), t);
        }
        l.report(p(99, 0), t);
        assert!(l.slots.iter().flatten().all(|s| s.pid != 99), "no room");
        assert_eq!(l.give_up(HOLD_LAG + 1, t + WAIT), Some(1));
        l.report(p(99, 0), t + WAIT);
        assert!(l.slots.iter().flatten().any(|s| s.pid == 99));
        assert!(l.slots.iter().flatten().all(|s| s.pid != 1));
    }

    #[test]
    fn this_process_is_alive_and_a_pid_past_the_limit_is_not() {
        assert!(process_alive(u64::from(std::process::id())));
        assert!(!process_alive(u64::from(u32::MAX)));
    }

    #[test]
    fn reports_cross_the_shared_memory_every_report_every_samples() {
        let _one = REPORTING.lock().unwrap_or_else(|e| e.into_inner());
        let mut pace = LoggerPace::create(WAIT).unwrap();
        let mut r = ProgressReporter::create("finforce-progress-test").unwrap();
        let stop = AtomicBool::new(false);
        for c in 0..REPORT_EVERY {
            r.took(c).unwrap();
        }
        // only cycle 0 was reported: it holds from HOLD_LAG cycles past it
        pace.keep_pace(0, &|| stop.load(Ordering::Relaxed));
        let me = u64::from(std::process::id());
        assert_eq!(pace.loggers.holding(1 + HOLD_LAG), Some(me));
        assert_eq!(pace.loggers.holding(HOLD_LAG), None);
        r.took(REPORT_EVERY).unwrap();
        pace.keep_pace(0, &|| stop.load(Ordering::Relaxed));
        assert_eq!(pace.loggers.holding(1 + HOLD_LAG), None);
        assert_eq!(pace.loggers.holding(REPORT_EVERY + 1 + HOLD_LAG), Some(me));
        // a wait while the logger is this process (alive, reading no more): ended by a stop
        stop.store(true, Ordering::Relaxed);
        pace.keep_pace(REPORT_EVERY + 1 + HOLD_LAG, &|| {
            stop.load(Ordering::Relaxed)
        });
        assert_eq!(pace.stats.held, 1);
        assert_eq!(pace.stats.given_up, 0);
        r.leave().unwrap();
        stop.store(false, Ordering::Relaxed);
        pace.keep_pace(REPORT_EVERY + 1 + HOLD_LAG, &|| {
            stop.load(Ordering::Relaxed)
        });
        assert_eq!(pace.stats.held, 1, "a logger that left holds nothing");
    }
}
