//! The receive path of finlog and finctl against the real iceoryx2 services:
//! a publisher thread on a 400 Hz absolute-deadline grid, as finforced's loop, and three
//! subscribers, one per [`Receive`] mode. Each receives every sample, in order and intact, and
//! once the publisher stops its `wait` returns empty within its timeout (a paced subscriber
//! whose schedule ended falls back to the event, it neither hangs nor spins). How fast they
//! receive is a benchmark's (`tools/bench`), not asserted here: the paced one's statistics are
//! only printed.
//!
//! The only test in this binary: the state service admits one publisher.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use finforce::contract::{CycleState, SCHEMA_VERSION};
use finforce::daemon::cycle::Publisher;
use finforce::daemon::rt::{monotonic_now_ns, sleep_until_mono_ns};
use finforce::ipc::{Feed, Receive, StatePublisher, StateSubscriber};

const SAMPLES: u64 = 800;
const PERIOD_NS: u64 = 2_500_000;

fn sample(k: u64) -> CycleState {
    let mut s = CycleState {
        cycle: k,
        schema: SCHEMA_VERSION,
        period_s: PERIOD_NS as f64 * 1e-9,
        ..CycleState::default()
    };
    s.links[(k % 4) as usize].force_n = k as f64 * 0.5;
    s
}

/// Receives until the publisher is done and `wait` comes back empty; checks every sample.
fn receive(
    mode: Receive,
    ready: Arc<Barrier>,
    done: Arc<AtomicBool>,
) -> finforce::ipc::subscriber::ReceiveStats {
    let mut sub = StateSubscriber::open_or_create(
        &format!("receive-test-{mode:?}")
            .replace(|c: char| !c.is_ascii_alphanumeric() && c != '-', ""),
        Feed::Direct,
    )
    .unwrap();
    sub.set_receive(mode);
    ready.wait();
    let mut next = 0u64;
    let give_up = Instant::now() + Duration::from_secs(60);
    loop {
        let t = Instant::now();
        match sub.wait(Duration::from_millis(200)).unwrap() {
            Some(s) => {
                assert_eq!(s.cycle, next, "{mode:?}: samples in order, none lost");
                let want = sample(next);
                assert_eq!(s.links, want.links, "{mode:?}: sample {next} intact");
                assert!(s.published_mono_ns > 0);
                next += 1;
            }
            None => {
                assert!(
                    t.elapsed() >= Duration::from_millis(200),
                    "{mode:?}: an empty wait came back before its timeout"
                );
                assert!(
                    t.elapsed() < Duration::from_secs(5),
                    "{mode:?}: a wait overran its timeout"
                );
                if done.load(Ordering::Acquire) {
                    break;
                }
            }
        }
        assert!(Instant::now() < give_up, "{mode:?}: stuck at sample {next}");
    }
    assert_eq!(next, SAMPLES, "{mode:?}: every sample received");
    sub.stats()
}

#[test]
fn every_receive_mode_gets_every_sample_in_order_and_returns_when_the_publisher_stops() {
    let modes = [
        Receive::DEFAULT,
        Receive::Event,
        Receive::Poll(Duration::from_micros(500)),
    ];
    let ready = Arc::new(Barrier::new(modes.len() + 1));
    let done = Arc::new(AtomicBool::new(false));
    let publisher = {
        let (ready, done) = (ready.clone(), done.clone());
        std::thread::spawn(move || {
            let mut p = StatePublisher::create().unwrap();
            ready.wait();
            let t0 = monotonic_now_ns() + 10_000_000;
            for k in 0..SAMPLES {
                sleep_until_mono_ns(t0 + k * PERIOD_NS);
                p.publish(&sample(k));
            }
            // every subscriber has had its samples queued: now the waits may come back empty
            done.store(true, Ordering::Release);
            (p.sent, p.failed, p.notify_failed)
        })
    };
    let subs: Vec<_> = modes
        .into_iter()
        .map(|m| {
            let (ready, done) = (ready.clone(), done.clone());
            std::thread::spawn(move || (m, receive(m, ready, done)))
        })
        .collect();
    let (sent, failed, notify_failed) = publisher.join().unwrap();
    assert_eq!((sent, failed, notify_failed), (SAMPLES, 0, 0));
    for h in subs {
        let (m, st) = h.join().unwrap();
        eprintln!("{}: {st:?}", m.describe());
        if m == Receive::Event {
            assert!(st.event_waits > 0);
        }
        if matches!(m, Receive::Poll(_)) {
            assert_eq!(st.event_waits, 0, "polling never waits on the event");
        }
    }
}
