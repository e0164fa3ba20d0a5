//! Heap allocations on the control thread: the daemon's real cycle
//! (`run_cycle`: the bus frames, the fault logic, four links' control, the valve frames) with the
//! real iceoryx2 publisher of `finforce/state` and the daemon's relay thread
//! (`ipc::relay`, subscribed before the first cycle as in finforced), 14 000 cycles. A viewer
//! (finctl, the bridge) attaches to the relay's `finforce/view`, receives, and leaves: every
//! cycle after the first allocates nothing. Then a subscriber attaches to `finforce/state`
//! itself, as a finlog restarted mid-run would: the cycle after its attach (iceoryx2 opens the
//! new connections in the publisher's next `send` and its notifier's next `notify`) and the
//! one after its leave allocate, bounded. Counted by a global allocator on this thread only.
//! Deterministic: every cycle runs against a recorded bus, each attach and leave happens
//! before a fixed cycle and the loop waits for it.

#[path = "support/counting.rs"]
mod counting;

use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run_cycle, Daemon, LockstepClock, Params};
use finforce::daemon::fault::Requests;
use finforce::emu::{EmuConfig, Emulator, ReplayBus};
use finforce::ipc::relay::Relay;
use finforce::ipc::{pool_rc, Feed, Receive, StatePublisher, StateSubscriber};
use finforce::model::presets;

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");
const CYCLES: usize = 14_000;
/// The viewer on `finforce/view`.
const ATTACH_AT: usize = 3_000;
const LEAVE_AT: usize = 6_000;
/// A subscriber on `finforce/state` itself.
const DIRECT_AT: usize = 9_000;
const DIRECT_LEAVE_AT: usize = 12_000;

/// The subscriber's side, on `feed`: 1 attach, 2 attached, 3 leave, 4 gone; the samples it
/// received. It waits on the event (`Receive::Event`), so its publisher's every `notify`
/// after it consumed one sends a datagram: the costliest path of a publish.
fn subscriber(feed: Feed, step: Arc<AtomicU32>, received: Arc<AtomicU32>) {
    while step.load(Ordering::Acquire) != 1 {
        std::thread::yield_now();
    }
    let mut sub = StateSubscriber::open("alloc-test", feed).unwrap();
    sub.set_receive(Receive::Event);
    step.store(2, Ordering::Release);
    let mut last = None;
    while step.load(Ordering::Acquire) != 3 {
        if let Some(s) = sub.wait(Duration::from_millis(1)).unwrap() {
            assert!(last < Some(s.cycle), "in order");
            last = Some(s.cycle);
            received.fetch_add(1, Ordering::Relaxed);
        }
    }
    assert!(
        sub.stats().event_waits > 0,
        "the subscriber waited on the event"
    );
    while sub.next().unwrap().is_some() {
        received.fetch_add(1, Ordering::Relaxed);
    }
    drop(sub);
    step.store(4, Ordering::Release);
}

fn wait_for_sample(received: &AtomicU32) {
    let end = Instant::now() + Duration::from_secs(60);
    while received.load(Ordering::Relaxed) == 0 {
        assert!(Instant::now() < end, "no sample reached the subscriber");
        std::thread::yield_now();
    }
}

fn wait_for(step: &AtomicU32, value: u32) {
    let end = Instant::now() + Duration::from_secs(60);
    while step.load(Ordering::Acquire) != value {
        assert!(
            Instant::now() < end,
            "the subscriber thread did not reach step {value}"
        );
        std::thread::yield_now();
    }
}

#[test]
fn the_cycle_allocates_nothing_while_viewers_come_and_go_and_a_direct_attach_is_bounded() {
    let cfg = Config::from_toml(EXAMPLE, "systemd/finforced.toml").unwrap();
    let params = Params::build(&cfg).unwrap();
    let emu = Emulator::new(presets::load("vcuuv").unwrap(), EmuConfig::lockstep(1));
    let mut bus = ReplayBus::record(emu, &params, 4000);
    // as in finforced: the relay first, so that the publisher connects to it at creation
    let relay = Relay::start().unwrap();
    let mut publ = StatePublisher::create().unwrap();
    let mut d = Daemon::new(Box::new(params), Instant::now());
    let mut clock = LockstepClock {
        timeout: Duration::from_millis(1),
    };
    let steps = [Arc::new(AtomicU32::new(0)), Arc::new(AtomicU32::new(0))];
    let received = [Arc::new(AtomicU32::new(0)), Arc::new(AtomicU32::new(0))];
    let helpers: Vec<_> = [Feed::View, Feed::Direct]
        .into_iter()
        .enumerate()
        .map(|(i, feed)| {
            let (s, r) = (steps[i].clone(), received[i].clone());
            std::thread::spawn(move || subscriber(feed, s, r))
        })
        .collect();
    // (cycle, subscriber, step to set, step to wait for)
    let events = [
        (ATTACH_AT, 0, 1, 2),
        (LEAVE_AT, 0, 3, 4),
        (DIRECT_AT, 1, 1, 2),
        (DIRECT_LEAVE_AT, 1, 3, 4),
    ];
    let fallbacks = pool_rc::heap_fallbacks();
    let t0 = Instant::now();
    // each cycle's allocations (the vector is filled before counting starts)
    let mut per_cycle = vec![0u64; CYCLES];
    let mut last = 0;
    for (k, slot) in per_cycle.iter_mut().enumerate() {
        if k == 1 {
            counting::reset();
            counting::count_this_thread(true);
        }
        for &(at, who, set, until) in &events {
            if k == at {
                if set == 3 {
                    // a leave only once samples reached it (the viewer's come through the
                    // relay's poll): an event to wait for, not a number of cycles
                    wait_for_sample(&received[who]);
                }
                steps[who].store(set, Ordering::Release);
                wait_for(&steps[who], until);
            }
        }
        run_cycle(
            &mut d,
            &mut bus,
            &mut clock,
            &mut publ,
            Requests::default(),
            t0,
            false,
        );
        let now = counting::allocations();
        *slot = now - last;
        last = now;
    }
    counting::count_this_thread(false);
    for h in helpers {
        h.join().unwrap();
    }
    let relayed = relay.stop();
    assert_eq!(publ.failed, 0);
    assert_eq!(publ.sent as usize, CYCLES);
    // both were really there: the direct subscriber received the cycles it was attached for
    // (its buffer holds 2000, so at least that many of the 3000); the viewer what the relay
    // forwarded meanwhile, and the relay every cycle (at least the 2000 its buffer holds of
    // any stretch it fell behind in)
    let [viewed, direct] = received.map(|r| r.load(Ordering::Relaxed) as usize);
    assert!(
        direct >= 2000,
        "the direct subscriber received {direct} samples"
    );
    assert!(viewed > 0, "the viewer received nothing");
    assert!(
        relayed.forwarded >= 2000 && relayed.failed == 0,
        "{relayed:?}"
    );
    let at = |k: usize| per_cycle[k];
    eprintln!(
        "allocations: viewer {} / {} (attach / leave); direct {} / {}; {} in the rest; \
         the viewer received {viewed}, the relay forwarded {}",
        at(ATTACH_AT),
        at(LEAVE_AT),
        at(DIRECT_AT),
        at(DIRECT_LEAVE_AT),
        per_cycle[1..].iter().sum::<u64>() - at(DIRECT_AT) - at(DIRECT_LEAVE_AT),
        relayed.forwarded
    );
    // a direct subscriber's arrival: iceoryx2 0.10's publisher opens the new connection in the
    // next `send`, its notifier the new listener's in the next `notify` (measured 19 + 87
    // allocations, once per attach; its leave 1, the notifier dropping the connection)
    assert!(
        at(DIRECT_AT) <= 160,
        "{} allocations in the cycle after the direct attach",
        at(DIRECT_AT)
    );
    assert!(
        at(DIRECT_LEAVE_AT) <= 8,
        "{} allocations in the cycle after the direct leave",
        at(DIRECT_LEAVE_AT)
    );
    // and nothing else, the viewer's attach and leave included
    for (k, &n) in per_cycle.iter().enumerate().skip(1) {
        assert!(
            n == 0 || k == DIRECT_AT || k == DIRECT_LEAVE_AT,
            "{n} allocations in cycle {k} (the viewer came before cycle {ATTACH_AT} and left \
             before {LEAVE_AT}; the direct subscriber before {DIRECT_AT} and {DIRECT_LEAVE_AT})"
        );
    }
    assert_eq!(
        pool_rc::heap_fallbacks(),
        fallbacks,
        "a loan's state went to the heap"
    );
}
