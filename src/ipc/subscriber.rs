//! The attached processes' side of the state feeds (finlog on `finforce/state`; finctl's
//! attach, echo, status and the zenoh bridge on the relay's `finforce/view`, [`Feed`]): one
//! receive path for all of them.
//!
//! Waiting for the next sample is the [`Receive`] mode's:
//! - `Paced` (the default on `finforce/state`): the daemon publishes on a 400 Hz deadline grid. The subscriber
//!   learns the grid's phase from the samples' stamps ([`super::pace`]), sleeps (an absolute
//!   `clock_nanosleep`, 1 ns timer slack) until just before the next publish and polls the
//!   queue until it comes: latency is the poll's, a few microseconds, and the CPU is the
//!   lead's share of the period (plus the daemon's own lateness). Without a schedule (no grid
//!   yet, a lock-step daemon, a stopped daemon: windows that pass without their sample soon
//!   lose it) it waits on its feed's event (`finforce/state-ready`, `finforce/view-ready`).
//! - `Event` (the default on `finforce/view`, whose samples follow the relay's poll, not the
//!   grid): always the event. The publisher's `notify` then sends a datagram every cycle (the
//!   listener consumed the previous one), and each sample costs a wake-up; on the view the
//!   publisher is the relay thread, never the control thread.
//! - `Poll`: sleep a fixed interval between polls (finlog's earlier receive).
//!
//! The control thread's cost of a paced subscriber is a few atomics per cycle: iceoryx2
//! sends the event's datagram only to a listener that consumed the previous event, and a
//! paced subscriber consumes events only when it falls back to waiting on them.

use std::cell::Cell;
use std::time::Duration;

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;

use super::pace::Pacer;
use super::{
    event_builder, iox, node, state_builder, CycleState, EventService, Feed, IpcError, Service,
    StateService,
};
use crate::daemon::rt::{monotonic_now_ns, set_timer_slack_ns, sleep_until_mono_ns};

/// How a subscriber waits for the next sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Receive {
    /// Sleep until `lead` before the daemon's next expected publish and poll until it comes
    /// (or the next one is due); wait on the event when no schedule is known.
    Paced {
        /// Polling starts this long before the expected publish.
        lead: Duration,
        /// A publish later than this after its deadline counts against the schedule (enough
        /// of them and the subscriber waits on the event until it has found it again).
        hold: Duration,
    },
    /// Wait on the event the daemon raises with every sample.
    Event,
    /// Sleep this long between polls.
    Poll(Duration),
    /// Sleep until `lag` after the daemon's next expected publish, then poll every `poll`
    /// until it comes; poll every `poll` when no schedule is known (a lock-step daemon). A
    /// reader that must not compete with a paced one (finforced's relay beside finlog): it
    /// wakes about once a period, after the paced reader's window, and never spins.
    Trailing {
        /// The first poll this long after the expected publish.
        lag: Duration,
        /// Then, and without a schedule, this long between polls.
        poll: Duration,
    },
}

impl Receive {
    /// The default lead of `Paced`.
    pub const LEAD: Duration = Duration::from_micros(100);
    /// The default hold of `Paced`.
    pub const HOLD: Duration = Duration::from_micros(500);
    /// The default: paced, polling from 100 us before to 500 us after each expected publish.
    pub const DEFAULT: Self = Self::Paced {
        lead: Self::LEAD,
        hold: Self::HOLD,
    };

    /// One line for a log: `paced (lead 150 us, hold 300 us)`.
    pub fn describe(&self) -> String {
        match self {
            Self::Paced { lead, hold } => format!(
                "paced (lead {} us, hold {} us)",
                lead.as_micros(),
                hold.as_micros()
            ),
            Self::Event => "event".into(),
            Self::Poll(d) => format!("poll every {} us", d.as_micros()),
            Self::Trailing { lag, poll } => format!(
                "trailing (lag {} us, then poll every {} us)",
                lag.as_micros(),
                poll.as_micros()
            ),
        }
    }
}

impl Default for Receive {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// How the samples were received.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReceiveStats {
    /// Samples received while polling a paced window.
    pub in_window: u64,
    /// Paced windows that passed without a sample (to the next one's start).
    pub windows_missed: u64,
    /// Waits on the event.
    pub event_waits: u64,
}

/// An attached process's side.
pub struct StateSubscriber {
    _node: Node<Service>,
    _service: StateService,
    sub: IoxSubscriber<Service, CycleState, ()>,
    _events: EventService,
    listener: Listener<Service>,
    mode: Receive,
    pacer: Cell<Pacer>,
    stats: Cell<ReceiveStats>,
}

impl StateSubscriber {
    /// Attach to a running daemon's `feed` (an error that says so when there is none).
    pub fn open(name: &str, feed: Feed) -> Result<Self, IpcError> {
        let node = node(name)?;
        let service = state_builder(&node, feed)?.open().map_err(|e| {
            use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as E;
            match e {
                E::DoesNotExist => IpcError::NoDaemon,
                E::InsufficientPermissions => IpcError::OtherUser,
                e => IpcError::Iceoryx {
                    what: "open the state service",
                    detail: format!("{} {e:?}", feed.service()),
                },
            }
        })?;
        Self::subscribe(node, service, feed)
    }

    /// Attach, creating the service when no daemon has yet (finlog and the daemon's relay,
    /// started before the control thread publishes: their subscribers then exist from its
    /// very first cycle).
    pub fn open_or_create(name: &str, feed: Feed) -> Result<Self, IpcError> {
        let node = node(name)?;
        let service =
            state_builder(&node, feed)?
                .open_or_create()
                .map_err(|e| IpcError::Iceoryx {
                    what: "open or create the state service",
                    detail: format!("{} {e:?}", feed.service()),
                })?;
        Self::subscribe(node, service, feed)
    }

    fn subscribe(node: Node<Service>, service: StateService, feed: Feed) -> Result<Self, IpcError> {
        let sub = service
            .subscriber_builder()
            .create()
            .map_err(iox("create subscriber"))?;
        let events =
            event_builder(&node, feed)?
                .open_or_create()
                .map_err(|e| IpcError::Iceoryx {
                    what: "open or create the state event",
                    detail: format!("{} {e:?}", feed.event()),
                })?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(iox("create listener"))?;
        // the paced sleeps end on time (the default slack of a normal thread is 50 us); a
        // refusal only costs latency
        let _ = set_timer_slack_ns(1);
        // the view's samples come from the relay's poll, up to its interval after the
        // daemon's grid: a paced wait would spin that long; the relay's event costs the
        // control thread nothing
        let mode = match feed {
            Feed::Direct => Receive::DEFAULT,
            Feed::View => Receive::Event,
        };
        Ok(Self {
            _node: node,
            _service: service,
            sub,
            _events: events,
            listener,
            mode,
            pacer: Cell::new(pacer_for(mode)),
            stats: Cell::new(ReceiveStats::default()),
        })
    }

    /// Wait for samples this way from now on.
    pub fn set_receive(&mut self, mode: Receive) {
        self.mode = mode;
        self.pacer.set(pacer_for(mode));
    }

    /// How the samples were received so far.
    pub fn stats(&self) -> ReceiveStats {
        self.stats.get()
    }

    /// The next sample, if one is queued.
    pub fn next(&self) -> Result<Option<CycleState>, IpcError> {
        let s = self
            .sub
            .receive()
            .map_err(iox("receive"))?
            .map(|s| *s.payload());
        if let Some(s) = &s {
            let mut p = self.pacer.get();
            p.observe(s.published_mono_ns, s.period_s);
            self.pacer.set(p);
        }
        Ok(s)
    }

    /// Wait up to `timeout` for a sample, the [`Receive`] mode's way.
    pub fn wait(&self, timeout: Duration) -> Result<Option<CycleState>, IpcError> {
        let end = monotonic_now_ns().saturating_add(timeout.as_nanos() as u64);
        loop {
            if let Some(s) = self.next()? {
                return Ok(Some(s));
            }
            let now = monotonic_now_ns();
            if now >= end {
                return Ok(None);
            }
            match self.mode {
                Receive::Poll(d) => std::thread::sleep(d.min(Duration::from_nanos(end - now))),
                Receive::Trailing { lag, poll } => sleep_until_mono_ns(trailing_until(
                    &self.pacer.get(),
                    now,
                    (lag.as_nanos() as u64, poll.as_nanos() as u64),
                    end,
                )),
                Receive::Event => self.wait_event(end)?,
                Receive::Paced { .. } => match self.pacer.get().window(now) {
                    Some(w) if w.start_ns < end => {
                        if now < w.start_ns {
                            sleep_until_mono_ns(w.start_ns);
                        }
                        if let Some(s) = self.poll_until(w.end_ns.min(end))? {
                            self.count(|st| st.in_window += 1);
                            return Ok(Some(s));
                        }
                        if w.end_ns <= end {
                            let mut p = self.pacer.get();
                            p.missed();
                            self.pacer.set(p);
                            self.count(|st| st.windows_missed += 1);
                        }
                    }
                    _ => self.wait_event(end)?,
                },
            }
        }
    }

    fn poll_until(&self, stop_ns: u64) -> Result<Option<CycleState>, IpcError> {
        loop {
            if let Some(s) = self.next()? {
                return Ok(Some(s));
            }
            if monotonic_now_ns() >= stop_ns {
                return Ok(None);
            }
            std::hint::spin_loop();
        }
    }

    /// Block on the event until one is raised or `end_ns`; returns at once when a sample is
    /// already queued.
    fn wait_event(&self, end_ns: u64) -> Result<(), IpcError> {
        self.count(|st| st.event_waits += 1);
        // consume what is pending, so that the next publish raises a fresh event; a sample
        // published since the caller looked is in the queue, its event just consumed
        self.listener
            .try_wait(|_| {})
            .or_else(interrupted)
            .map_err(iox("event"))?;
        if self.sub.has_samples().map_err(iox("receive"))? {
            return Ok(());
        }
        let now = monotonic_now_ns();
        if now < end_ns {
            self.listener
                .timed_wait(|_| {}, Duration::from_nanos(end_ns - now))
                .or_else(interrupted)
                .map_err(iox("wait for the event"))?;
        }
        Ok(())
    }

    fn count(&self, f: impl FnOnce(&mut ReceiveStats)) {
        let mut st = self.stats.get();
        f(&mut st);
        self.stats.set(st);
    }

    /// Everything queued; the newest last.
    pub fn drain(&self, out: &mut Vec<CycleState>) -> Result<usize, IpcError> {
        let mut n = 0;
        while let Some(s) = self.next()? {
            out.push(s);
            n += 1;
        }
        Ok(n)
    }
}

/// A signal ended the wait: not an error (the caller looks at its stop flag).
fn interrupted(e: ListenerWaitError) -> Result<u64, ListenerWaitError> {
    match e {
        ListenerWaitError::InterruptSignal => Ok(0),
        e => Err(e),
    }
}

/// Until when a [`Receive::Trailing`] reader sleeps at `now_ns` without a sample: `lag` after
/// the next expected publish while that is still ahead, otherwise `poll` on (no schedule, or
/// the publish is late); never past `end_ns`. Its pacer's windows start at the publish (lead 0).
fn trailing_until(pacer: &Pacer, now_ns: u64, (lag_ns, poll_ns): (u64, u64), end_ns: u64) -> u64 {
    let first = pacer
        .window(now_ns)
        .map(|w| w.start_ns.saturating_add(lag_ns))
        .filter(|&t| t > now_ns);
    first.unwrap_or(now_ns.saturating_add(poll_ns)).min(end_ns)
}

fn pacer_for(mode: Receive) -> Pacer {
    match mode {
        Receive::Paced { lead, hold } => Pacer::new(lead.as_nanos() as u64, hold.as_nanos() as u64),
        // its windows start at the expected publish itself
        Receive::Trailing { .. } => Pacer::new(0, Receive::HOLD.as_nanos() as u64),
        _ => Pacer::new(0, 0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 2_500_000;
    const LAG: u64 = 200_000;
    const POLL: u64 = 500_000;

    /// A trailing pacer that has seen `n` publishes, 20 us after each point of a 2.5 ms grid.
    fn on_grid(n: u64) -> (Pacer, u64) {
        let mut p = pacer_for(Receive::Trailing {
            lag: Duration::from_nanos(LAG),
            poll: Duration::from_nanos(POLL),
        });
        let t0 = 5_000_000_000;
        for k in 0..n {
            p.observe(t0 + k * P + 20_000, 0.0025);
        }
        (p, t0 + n * P + 20_000)
    }

    #[test]
    fn a_trailing_reader_sleeps_to_just_after_the_next_publish_once_it_knows_the_schedule() {
        let (p, next) = on_grid(100);
        let last = next - P;
        let end = u64::MAX;
        // right after the last sample: to `lag` after the next publish, not the poll interval
        assert_eq!(
            trailing_until(&p, last + 10_000, (LAG, POLL), end),
            next + LAG
        );
        assert_eq!(trailing_until(&p, next - 1, (LAG, POLL), end), next + LAG);
        // the publish is late (its first look passed): poll on
        let late = next + LAG + 1;
        assert_eq!(trailing_until(&p, late, (LAG, POLL), end), late + POLL);
        // never past the caller's deadline
        assert_eq!(trailing_until(&p, last + 10_000, (LAG, POLL), next), next);
    }

    #[test]
    fn without_a_schedule_a_trailing_reader_polls() {
        // too few samples to trust a grid (as in lock-step, where none fits one)
        let (p, next) = on_grid(10);
        let now = next - P + 10_000;
        assert_eq!(trailing_until(&p, now, (LAG, POLL), u64::MAX), now + POLL);
        let (fresh, _) = on_grid(0);
        assert_eq!(
            trailing_until(&fresh, now, (LAG, POLL), u64::MAX),
            now + POLL
        );
    }
}
