//! The emulator's I/O loop: receive from the bus, hand frames to the [`Emulator`], send its
//! answers (late ones when a `delay` fault says so), and in real-time mode advance the plant
//! with the wall clock between frames. Stops when `stop` is set (SIGINT/SIGTERM in `finsim`).
//! Like the daemon it survives its bus: errors are counted, and a socket whose interface went
//! down or away is reopened about once a second (a node does not die with the cable).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::emulator::{EmuStats, Emulator, Reply};
use crate::can::bus::{BusError, BusErrorKind, CanBus, RxEvent};
use crate::can::Frame;

/// Identifiers the emulator listens to.
pub const LISTEN_IDS: [u16; 4] = [
    crate::can::codec::id::SYNC,
    crate::can::codec::id::VALVE_CMD[0],
    crate::can::codec::id::VALVE_CMD[1],
    crate::can::codec::id::FINFORCED_STATUS,
];

/// What the loop saw besides the emulator's own counters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ServeStats {
    /// The emulator's counters.
    pub emu: EmuStats,
    /// Error frames received.
    pub error_frames: u64,
    /// Sends refused because the transmit queue was full.
    pub tx_full: u64,
    /// Other send and receive errors (interface down or gone, socket errors).
    pub bus_errors: u64,
    /// Times the socket was reopened.
    pub reopened: u64,
}

/// A broken socket and when to try it again.
struct Broken {
    since: Option<Instant>,
    retry_at: Instant,
    /// The interface went away since: the kernel has unbound the socket for good, so only a
    /// reopen heals it. A frame read after that error proves nothing: it was queued before
    /// (the error is reported first), and trusting it left a deaf socket that, in lock-step,
    /// never sends and so never errs again (a vcan test stalled on it).
    gone: bool,
}

impl Broken {
    /// A healthy socket, whose first reopen may come at `retry_at`.
    fn new(retry_at: Instant) -> Self {
        Self {
            since: None,
            retry_at,
            gone: false,
        }
    }

    fn failed(&mut self, stats: &mut ServeStats, kind: BusErrorKind) {
        stats.bus_errors += 1;
        if kind == BusErrorKind::NoSuchInterface {
            self.gone = true;
        }
        if self.since.is_none() {
            let now = Instant::now();
            self.since = Some(now);
            self.retry_at = now + Duration::from_secs(1);
            tracing::warn!("CAN bus failing: reopening the socket about once a second");
        }
    }

    /// A frame received (`alive`, unless the interface went away) or a reopened socket clears
    /// it: a socket reports an interface going down or away once, and is silent after, so
    /// silence proves nothing.
    fn heal<B: CanBus>(&mut self, bus: &mut B, stats: &mut ServeStats, alive: bool) {
        if self.since.is_none() {
            return;
        }
        let mut back = alive && !self.gone;
        if !back && Instant::now() >= self.retry_at {
            self.retry_at = Instant::now() + Duration::from_secs(1);
            if bus.reopen().is_ok() {
                stats.reopened += 1;
                back = true;
            }
        }
        if back {
            self.since = None;
            self.gone = false;
            tracing::info!("CAN bus back");
        }
    }
}

/// Serve `bus` until `stop`. `lockstep` only changes how often the loop wakes when idle.
pub fn serve<B: CanBus>(
    emu: &mut Emulator,
    bus: &mut B,
    lockstep: bool,
    stop: &AtomicBool,
) -> ServeStats {
    let origin = Instant::now();
    let idle = if lockstep {
        Duration::from_millis(50)
    } else {
        Duration::from_millis(1)
    };
    let mut late: Vec<(Instant, Frame)> = Vec::with_capacity(64);
    let mut stats = ServeStats::default();
    let mut warned = false;
    let mut broken = Broken::new(origin);
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        let mut deadline = now + idle;
        if let Some(&(t, _)) = late.iter().min_by_key(|(t, _)| *t) {
            deadline = deadline.min(t);
        }
        let ev = receive(bus, deadline, idle, &mut stats, &mut broken);
        let alive = matches!(ev, Some(RxEvent::Frame(_)));
        match ev {
            Some(RxEvent::Frame(rx)) => {
                let at = Instant::now();
                if let Some(reply) = emu.on_frame(&rx.frame, secs(origin, at)) {
                    answer(bus, reply, &mut late, &mut stats, &mut broken);
                }
            }
            Some(RxEvent::Error(_)) => stats.error_frames += 1,
            None => {}
        }
        let now = Instant::now();
        send_due(bus, &mut late, now, &mut stats, &mut broken);
        broken.heal(bus, &mut stats, alive);
        emu.advance(secs(origin, now));
        if !warned && emu.stats().lost_s > 0.0 {
            warned = true;
            tracing::warn!(
                "the plant is slower than real time on this machine (a debug build?): \
                 the lag is skipped and counted"
            );
        }
    }
    stats.emu = emu.stats();
    stats
}

/// What the bus holds by `deadline`; an error is counted (and, when it breaks the socket,
/// starts the reopening) and waited out as an idle loop would.
fn receive<B: CanBus>(
    bus: &mut B,
    deadline: Instant,
    idle: Duration,
    stats: &mut ServeStats,
    broken: &mut Broken,
) -> Option<RxEvent> {
    match bus.recv(deadline) {
        Ok(ev) => ev,
        Err(e) => {
            if e.kind().breaks_the_socket() {
                broken.failed(stats, e.kind());
            }
            // nothing to pace an erroring socket: wait as an idle loop would
            std::thread::sleep(idle.min(deadline.saturating_duration_since(Instant::now())));
            None
        }
    }
}

/// Send the emulator's answer now, or keep in `late` each frame a delay fault holds back.
fn answer<B: CanBus>(
    bus: &mut B,
    reply: Reply,
    late: &mut Vec<(Instant, Frame)>,
    stats: &mut ServeStats,
    broken: &mut Broken,
) {
    // a delay is counted from when the answer would have gone out
    let ready = Instant::now();
    for out in reply.into_iter().flatten() {
        if out.delay_s > 0.0 {
            late.push((ready + Duration::from_secs_f64(out.delay_s), out.frame));
        } else {
            send(bus, &out.frame, stats, broken);
        }
    }
}

/// Send every held-back frame whose time has come by `now`.
fn send_due<B: CanBus>(
    bus: &mut B,
    late: &mut Vec<(Instant, Frame)>,
    now: Instant,
    stats: &mut ServeStats,
    broken: &mut Broken,
) {
    let mut i = 0;
    while i < late.len() {
        if late[i].0 <= now {
            let (_, f) = late.swap_remove(i);
            send(bus, &f, stats, broken);
        } else {
            i += 1;
        }
    }
}

fn secs(origin: Instant, t: Instant) -> f64 {
    (t - origin).as_secs_f64()
}

fn send<B: CanBus>(bus: &mut B, f: &Frame, stats: &mut ServeStats, broken: &mut Broken) {
    match bus.send(f) {
        Ok(()) => {}
        Err(BusError::TxQueueFull { .. }) => stats.tx_full += 1,
        Err(e) => broken.failed(stats, e.kind()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::codec::{self, Msg, Sync};
    use crate::can::fake::Reopens;
    use crate::emu::{EmuConfig, Watchdog};
    use crate::model::presets;

    /// One SYNC, then silence; records when each frame went out; stops after 20 ms.
    struct OneSync {
        sync: Option<Frame>,
        sent: Vec<(Instant, Frame)>,
        start: Instant,
        stop: std::sync::Arc<AtomicBool>,
    }

    impl CanBus for OneSync {
        fn send(&mut self, f: &Frame) -> Result<(), BusError> {
            self.sent.push((Instant::now(), *f));
            Ok(())
        }
        fn recv(&mut self, deadline: Instant) -> Result<Option<RxEvent>, BusError> {
            if let Some(frame) = self.sync.take() {
                return Ok(Some(RxEvent::untimed(frame)));
            }
            std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
            if self.start.elapsed() > Duration::from_millis(20) {
                self.stop.store(true, Ordering::Relaxed);
            }
            Ok(None)
        }
        fn drain(&mut self) -> Result<usize, BusError> {
            Ok(0)
        }
    }

    #[test]
    fn a_frame_after_the_interface_went_away_does_not_heal_the_socket_a_reopen_does() {
        let (mut stats, mut bus) = (ServeStats::default(), Reopens::default());
        let mut b = Broken::new(Instant::now());
        b.failed(&mut stats, BusErrorKind::NoSuchInterface);
        b.retry_at = Instant::now() + Duration::from_secs(3600);
        // a frame queued before the interface went away: still broken, no reopen yet
        b.heal(&mut bus, &mut stats, true);
        assert!(b.since.is_some() && bus.n == 0);
        // its time comes: reopened even though frames arrive
        b.retry_at = Instant::now();
        b.heal(&mut bus, &mut stats, true);
        assert!(b.since.is_none() && !b.gone);
        assert_eq!((bus.n, stats.reopened, stats.bus_errors), (1, 1, 1));
    }

    #[test]
    fn a_frame_after_the_interface_went_down_heals_the_socket_without_a_reopen() {
        let (mut stats, mut bus) = (ServeStats::default(), Reopens::default());
        let mut b = Broken::new(Instant::now());
        b.failed(&mut stats, BusErrorKind::InterfaceDown);
        b.retry_at = Instant::now() + Duration::from_secs(3600);
        b.heal(&mut bus, &mut stats, false);
        assert!(b.since.is_some(), "silence proves nothing");
        b.heal(&mut bus, &mut stats, true);
        assert!(b.since.is_none());
        assert_eq!((bus.n, stats.reopened), (0, 0));
    }

    #[test]
    fn delayed_frames_leave_after_the_others_by_their_delay() {
        let mut emu = Emulator::new(
            presets::load("vcuuv").unwrap(),
            EmuConfig {
                lockstep: true,
                seed: 1,
                faults: vec!["delay:frame=valve-status,ms=3".parse().unwrap()],
                watchdog: Watchdog::DEFAULT,
            },
        );
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let sync = Msg::Sync(Sync {
            cycle: 0,
            period_s: 2.5e-3,
        });
        let mut bus = OneSync {
            sync: Some(codec::encode(&sync, 0).unwrap()),
            sent: vec![],
            start: Instant::now(),
            stop: stop.clone(),
        };
        serve(&mut emu, &mut bus, true, &stop);
        let ids: Vec<u16> = bus.sent.iter().map(|(_, f)| f.id()).collect();
        assert_eq!(ids, [0x101, 0x102, 0x103, 0x104, 0x110, 0x0B0]);
        let gap = bus.sent[5].0 - bus.sent[4].0;
        assert!(gap >= Duration::from_millis(3), "{gap:?}");
    }
}
