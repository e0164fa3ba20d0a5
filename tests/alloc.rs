//! Heap allocations on the control thread (issue 14 item 1): the daemon's real cycle
//! (`run_cycle`: the bus frames, the fault logic, four links' control, the valve frames) with the
//! real iceoryx2 publisher of `finforce/state`, 10 000 cycles, while a subscriber attaches (on
//! another thread, as finlog or finctl would from their process), receives, and later leaves.
//! Every cycle after the first allocates nothing, but the one after the attach (iceoryx2 opens
//! the new connections in the publisher's next `send` and its notifier's next `notify`) and
//! the one after the leave (the notifier drops the connection), which are bounded. Counted by a global
//! allocator on this thread only. Deterministic: every cycle runs against a recorded bus, the
//! attach and the leave happen before fixed cycles and the loop waits for each.

#[path = "support/counting.rs"]
mod counting;

use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run_cycle, Daemon, LockstepClock, Params};
use finforce::daemon::fault::Requests;
use finforce::emu::{EmuConfig, Emulator, ReplayBus};
use finforce::ipc::{pool_rc, Receive, StatePublisher, StateSubscriber};
use finforce::model::presets;

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");
const CYCLES: usize = 10_000;
const ATTACH_AT: usize = 3_000;
const LEAVE_AT: usize = 7_000;

/// The subscriber's side: 1 attach, 2 attached, 3 leave, 4 gone; the samples it received.
/// It waits on the event (`Receive::Event`), so the publisher's every `notify` after it
/// consumed one sends a datagram: the costliest path of the control thread's publish.
fn subscriber(step: Arc<AtomicU32>, received: Arc<AtomicU32>) {
    while step.load(Ordering::Acquire) != 1 {
        std::thread::yield_now();
    }
    let mut sub = StateSubscriber::open("alloc-test").unwrap();
    sub.set_receive(Receive::Event);
    step.store(2, Ordering::Release);
    while step.load(Ordering::Acquire) != 3 {
        if sub.wait(Duration::from_millis(1)).unwrap().is_some() {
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
fn the_cycle_with_its_publisher_allocates_nothing_while_a_subscriber_comes_and_goes() {
    let cfg = Config::from_toml(EXAMPLE, "systemd/finforced.toml").unwrap();
    let params = Params::build(&cfg).unwrap();
    let emu = Emulator::new(presets::load("vcuuv").unwrap(), EmuConfig::lockstep(1));
    let mut bus = ReplayBus::record(emu, &params, 4000);
    let mut publ = StatePublisher::create().unwrap();
    let mut d = Daemon::new(Box::new(params), Instant::now());
    let mut clock = LockstepClock {
        timeout: Duration::from_millis(1),
    };
    let (step, received) = (Arc::new(AtomicU32::new(0)), Arc::new(AtomicU32::new(0)));
    let helper = {
        let (s, r) = (step.clone(), received.clone());
        std::thread::spawn(move || subscriber(s, r))
    };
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
        if k == ATTACH_AT || k == LEAVE_AT {
            step.store(if k == ATTACH_AT { 1 } else { 3 }, Ordering::Release);
            wait_for(&step, if k == ATTACH_AT { 2 } else { 4 });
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
    helper.join().unwrap();
    let got = received.load(Ordering::Relaxed) as usize;
    assert_eq!(publ.failed, 0);
    assert_eq!(publ.sent as usize, CYCLES);
    // the subscriber was really there: it received the cycles it was attached for (its buffer
    // holds 2000, so at least that many of the 4000; all of them when it kept up)
    assert!(got >= 2000, "the subscriber received {got} samples");
    let (attach, leave) = (per_cycle[ATTACH_AT], per_cycle[LEAVE_AT]);
    eprintln!(
        "allocations: {attach} in the cycle after the attach, {leave} in the cycle after the \
         leave, {} in the rest",
        per_cycle[1..].iter().sum::<u64>() - attach - leave
    );
    // the subscriber's arrival: iceoryx2 0.10's publisher opens the new connection in the next
    // `send`, its notifier the new listener's in the next `notify` (measured 19 + 87
    // allocations, once per attach; its leave 1, the notifier dropping the connection: not
    // removed, docs/bench.md)
    assert!(
        attach <= 160,
        "{attach} allocations in the cycle after the attach"
    );
    assert!(
        leave <= 8,
        "{leave} allocations in the cycle after the leave"
    );
    for (k, &n) in per_cycle.iter().enumerate().skip(1) {
        assert!(
            n == 0 || k == ATTACH_AT || k == LEAVE_AT,
            "{n} allocations in cycle {k} (the attach was before cycle {ATTACH_AT}, the leave before {LEAVE_AT})"
        );
    }
    assert_eq!(
        pool_rc::heap_fallbacks(),
        fallbacks,
        "a loan's state went to the heap"
    );
}
