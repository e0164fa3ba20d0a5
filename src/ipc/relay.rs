//! finforced's relay thread: every sample of `finforce/state` (the control thread's publish)
//! forwarded unchanged, with its stamp, to `finforce/view`, where the viewers attach (finctl
//! status, attach, echo, hz, ident, sweep; the zenoh bridge).
//!
//! A subscriber arriving at an iceoryx2 publisher costs the publishing thread the new
//! connection in its next send (shared-memory segments opened and mapped, a socket connected,
//! about 100 allocations; measured 150-210 us in the cycle after the attach and as much after
//! the leave). With the relay that thread is this one: the relay subscribes before the control
//! thread creates its publisher, so their connection is made before the first cycle, and
//! viewers that come and go never touch the control thread. What it costs the control thread
//! is one more paced subscriber: a few atomics per cycle.
//!
//! Not real-time: a normal thread that allocates when a viewer comes or goes. It never waits on
//! the event (so the control thread sends it no datagram) and never spins (which would compete
//! with finlog's paced window on a 2-core computer): it learns the daemon's schedule from the
//! samples' stamps and sleeps until [`LAG`] after each expected publish, past finlog's window,
//! polling every [`POLL`] after that and while there is no schedule (a lock-step daemon). It
//! wakes about once a period (polling every 500 us woke it five times, each one able to
//! preempt finlog's spin), and a viewer sees a sample within about a quarter of a millisecond
//! of its publish, which is what a person watching and a 50 Hz bridge need. It never blocks
//! the control thread: a relay that falls behind loses its oldest samples (the service's safe
//! overflow) and the viewers see the gap in the cycle counter.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use super::{Feed, IpcError, Receive, StatePublisher, StateSubscriber};

/// What the relay did, for the daemon's stop line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RelayStats {
    /// Samples forwarded to `finforce/view`.
    pub forwarded: u64,
    /// Samples that could not be loaned or sent on `finforce/view`.
    pub failed: u64,
    /// Receive errors on `finforce/state`.
    pub receive_errors: u64,
    /// CPU time the relay thread used, ns.
    pub cpu_ns: u64,
}

/// The running relay thread (stopped when dropped, as by [`Relay::stop`]).
pub struct Relay {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<RelayStats>>,
}

/// How long one wait lasts before the stop flag is looked at again.
const WAIT: Duration = Duration::from_millis(50);
/// How long after the daemon's expected publish the relay looks first: past finlog's paced
/// window (it polls from 100 us before the publish until it has the sample, a few us after).
pub const LAG: Duration = Duration::from_micros(200);
/// The relay's poll interval after that, and while the daemon keeps no schedule.
pub const POLL: Duration = Duration::from_micros(500);

impl Relay {
    /// Start the relay thread; returns once its subscriber of `finforce/state` and its
    /// publisher of `finforce/view` exist (so a publisher of `finforce/state` created after
    /// this connects to it at creation), or with the reason they could not be made.
    pub fn start() -> Result<Self, IpcError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let (tx, rx) = mpsc::sync_channel::<Result<(), IpcError>>(1);
        let handle = std::thread::Builder::new()
            .name("finforced-relay".into())
            .spawn(move || {
                // iceoryx2 ports are not Send: made on the thread that uses them
                let ports = StateSubscriber::open_or_create("finforced-relay", Feed::Direct)
                    .and_then(|sub| Ok((sub, StatePublisher::create_for(Feed::View)?)));
                match ports {
                    Ok((mut sub, mut publ)) => {
                        sub.set_receive(Receive::Trailing {
                            lag: LAG,
                            poll: POLL,
                        });
                        let _ = tx.send(Ok(()));
                        relay(&sub, &mut publ, &flag)
                    }
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        RelayStats::default()
                    }
                }
            })
            .map_err(|e| IpcError::Iceoryx {
                what: "spawn the relay thread",
                detail: e.to_string(),
            })?;
        match rx.recv() {
            Ok(Ok(())) => Ok(Self {
                stop,
                handle: Some(handle),
            }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => Err(IpcError::Iceoryx {
                what: "start the relay thread",
                detail: "it ended before its ports existed".into(),
            }),
        }
    }

    /// Forward what is still queued, then end the thread: call it once the control thread
    /// has published its last sample, so that viewers see it.
    pub fn stop(mut self) -> RelayStats {
        self.end()
    }

    fn end(&mut self) -> RelayStats {
        self.stop.store(true, Ordering::Relaxed);
        self.handle
            .take()
            .map(|h| h.join().unwrap_or_default())
            .unwrap_or_default()
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.end();
    }
}

/// Forward every sample until told to stop and nothing more comes within [`WAIT`].
fn relay(sub: &StateSubscriber, publ: &mut StatePublisher, stop: &AtomicBool) -> RelayStats {
    let mut st = RelayStats::default();
    loop {
        match sub.wait(WAIT) {
            Ok(Some(s)) => publ.forward(&s),
            Ok(None) if stop.load(Ordering::Relaxed) => break,
            // idle: a viewer that came meanwhile gets the last state now, not at the next
            Ok(None) => publ.update_connections(),
            Err(_) => {
                st.receive_errors += 1;
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                std::thread::sleep(WAIT);
            }
        }
    }
    st.forwarded = publ.sent;
    st.failed = publ.failed;
    st.cpu_ns = crate::daemon::rt::thread_cpu_ns();
    st
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::cycle::Publisher;
    use crate::ipc::{CycleState, SCHEMA_VERSION};

    #[test]
    fn every_sample_reaches_the_view_as_stamped_and_the_stop_forwards_the_last() {
        // the state service admits one publisher: one test of this binary at a time
        let _one = crate::ipc::tests::PUBLISHING
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let relay = Relay::start().unwrap();
        let view = StateSubscriber::open("relay-test", Feed::View).unwrap();
        let direct = StateSubscriber::open("relay-test-direct", Feed::Direct).unwrap();
        let mut p = StatePublisher::create().unwrap();
        for k in 0..50u64 {
            p.publish(&CycleState {
                cycle: k,
                schema: SCHEMA_VERSION,
                ..CycleState::default()
            });
        }
        let mut got: Vec<CycleState> = vec![];
        while got.len() < 50 {
            let s = view
                .wait(Duration::from_secs(10))
                .unwrap()
                .expect("the view's samples");
            got.push(s);
        }
        // the view subscriber may first get the view's history: from cycle 0 on, in order
        let from = got.iter().position(|s| s.cycle == 0).unwrap();
        assert!(got[from..]
            .iter()
            .enumerate()
            .all(|(i, s)| s.cycle == i as u64));
        // as the control thread sent them, its stamp too
        let mut sent = vec![];
        direct.drain(&mut sent).unwrap();
        assert_eq!(sent.len(), 50);
        for (v, d) in got[from..].iter().zip(&sent) {
            assert_eq!(
                (v.cycle, v.published_mono_ns),
                (d.cycle, d.published_mono_ns)
            );
            assert!(d.published_mono_ns > 0);
        }
        p.publish(&CycleState {
            cycle: 50,
            ..CycleState::default()
        });
        let st = relay.stop();
        assert_eq!((st.forwarded, st.failed), (51, 0));
        let mut rest = vec![];
        view.drain(&mut rest).unwrap();
        assert_eq!(rest.last().map(|s| s.cycle), Some(50));
    }
}
