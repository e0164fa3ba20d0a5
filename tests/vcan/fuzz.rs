//! Random frames on the bus under a running lock-step pair: `cangen` sends
//! random identifiers, lengths and payloads, and random payloads of every length on each node
//! identifier, while the test resets the links every few seconds. The daemon neither panics
//! nor exits; every frame that reached it is counted; and no valve command goes out enabled
//! for a link the fault logic has faulted, or whose inputs were bad for `input_fail_cycles`
//! cycles in a row (the daemon drives on its last good reading for fewer, as for a lost frame,
//! and never on a bad one). The cycles are matched by number: the SYNCs and valve commands
//! from a tap on the bus, the daemon's verdicts from its published state.

use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use finforce::can::codec::Msg;
use finforce::can::decode;
use finforce::contract::CycleState;
use finforce::ipc::{Feed, StateSubscriber};

use super::daemon::lockstep_pair;
use super::{vcan, Tap, IFACE};

/// The example's `faults.input_fail_cycles`.
const INPUT_FAIL_CYCLES: usize = 2;

/// Frames per generator, and their gap, ms: about 60 s each.
const GENERATORS: [(&str, u32, &str); 6] = [
    ("r", 30_000, "2"),
    ("101", 6_000, "10"),
    ("102", 6_000, "10"),
    ("103", 6_000, "10"),
    ("104", 6_000, "10"),
    ("110", 6_000, "10"),
];

fn cangen(id: &str, n: u32, gap_ms: &str) -> Child {
    Command::new("cangen")
        .args([IFACE, "-I", id, "-L", "r", "-D", "r", "-g", gap_ms])
        .args(["-n", &n.to_string()])
        .spawn()
        .expect("cangen (can-utils) runs")
}

/// Every state the daemon publishes, drained by a thread until stopped.
fn subscribe() -> (Arc<AtomicBool>, std::thread::JoinHandle<Vec<CycleState>>) {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let (ready, attached) = std::sync::mpsc::channel();
    // iceoryx2 ports stay on the thread that made them
    let h = std::thread::spawn(move || {
        let sub = StateSubscriber::open("vcan-fuzz", Feed::View).expect("the daemon's state");
        ready.send(()).unwrap();
        let mut out = Vec::with_capacity(200_000);
        while !flag.load(Ordering::Relaxed) {
            if sub.drain(&mut out).expect("receive") == 0 {
                std::thread::sleep(Duration::from_micros(200));
            }
        }
        sub.drain(&mut out).expect("receive");
        out
    });
    attached.recv().expect("subscriber thread");
    (stop, h)
}

/// Per cycle number (from the tap): the enable bits of the valve commands that followed its
/// SYNC.
fn enables(frames: &[finforce::can::Frame]) -> std::collections::HashMap<u64, [bool; 4]> {
    let mut out = std::collections::HashMap::new();
    let (mut cycle, mut last16): (Option<u64>, Option<u16>) = (None, None);
    for f in frames {
        match decode(f).map(|r| r.msg) {
            Ok(Msg::Sync(s)) => {
                // unwrap the 16-bit counter; the tap starts within the daemon's first 65536
                let c = match (cycle, last16) {
                    (Some(c), Some(l)) => c + u64::from(s.cycle.wrapping_sub(l)),
                    _ => u64::from(s.cycle),
                };
                cycle = Some(c);
                last16 = Some(s.cycle);
                out.insert(c, [false; 4]);
            }
            Ok(Msg::ValveCmd(v)) => {
                if let Some(e) = cycle.and_then(|c| out.get_mut(&c)) {
                    e[2 * v.pair..2 * v.pair + 2].copy_from_slice(&v.enable);
                }
            }
            _ => {}
        }
    }
    out
}

#[test]
fn random_frames_never_stop_the_daemon_nor_enable_a_valve_on_bad_inputs() {
    let Some(_bus) = vcan() else { return };
    let (emu, d, _cfg) = lockstep_pair("still-fuzz.toml");
    let (stop, states) = subscribe();
    let tap = Tap::start();
    let mut gens: Vec<Child> = GENERATORS
        .iter()
        .map(|&(id, n, gap)| cangen(id, n, gap))
        .collect();
    // until every generator is done: reset the links every two seconds, so that the fault
    // logic is exercised all along and not just once
    let mut resets = 0;
    while gens.iter_mut().any(|g| g.try_wait().unwrap().is_none()) {
        std::thread::sleep(Duration::from_secs(2));
        d.signal(libc::SIGUSR2);
        resets += 1;
    }
    for g in &mut gens {
        assert!(g.wait().unwrap().success(), "cangen failed");
    }
    d.signal(libc::SIGTERM);
    let summary = d.lines_until("stopped after");
    d.wait_success();
    assert!(
        summary.iter().all(|l| !l.contains("panicked")),
        "{summary:?}"
    );
    let frames = tap.finish();
    stop.store(true, Ordering::Relaxed);
    let states = states.join().unwrap();
    let emu_line = emu.stop();

    let sent: u32 = GENERATORS.iter().map(|g| g.1).sum();
    let wire = enables(&frames);
    let (mut checked, mut bad_cycles, mut driven_on_held) = (0usize, 0usize, 0usize);
    let mut bad_run = [0usize; 4];
    let mut prev_cycle = None;
    for s in &states {
        if prev_cycle.is_some_and(|p| p + 1 != s.cycle) {
            bad_run = [0; 4]; // a gap in what the test received: runs restart
        }
        prev_cycle = Some(s.cycle);
        for (run, l) in bad_run.iter_mut().zip(&s.links) {
            *run = if l.input_ok == 0 { *run + 1 } else { 0 };
        }
        let Some(en) = wire.get(&s.cycle) else {
            continue;
        };
        checked += 1;
        for n in 0..4 {
            let l = &s.links[n];
            bad_cycles += usize::from(l.input_ok == 0);
            if en[n] {
                assert_eq!(
                    l.fault,
                    0,
                    "cycle {}: link {} enabled while faulted",
                    s.cycle,
                    n + 1
                );
                assert!(
                    bad_run[n] < INPUT_FAIL_CYCLES,
                    "cycle {}: link {} enabled after {} bad cycles",
                    s.cycle,
                    n + 1,
                    bad_run[n]
                );
                driven_on_held += usize::from(l.input_ok == 0);
            }
        }
    }
    let last = states.last().expect("states");
    let c = |f: fn(&finforce::contract::CheckCounts) -> u32| {
        last.links.iter().map(|l| f(&l.checks)).sum::<u32>() + f(&last.hpu_checks)
    };
    eprintln!(
        "cangen sent {sent} frames; the daemon ran {} cycles, counted crc/malformed {}, range {}, \
         counter {}, late {}, missing {}; {} error frames; {} link-cycles with bad inputs, {} of them \
         driven on the held reading; {checked} cycles checked against the wire, {resets} resets; \
         emulator: {emu_line}",
        last.cycle,
        c(|k| k.crc),
        c(|k| k.range),
        c(|k| k.counter),
        c(|k| k.late),
        c(|k| k.missing),
        last.error_frames,
        bad_cycles,
        driven_on_held,
    );
    // the random frames reached the daemon and were judged, and most cycles were checked
    assert!(c(|k| k.crc) > 1000, "the daemon saw few bad frames");
    assert!(bad_cycles > 100, "few cycles had bad inputs");
    assert!(
        checked * 2 > states.len(),
        "{checked} of {} states matched the wire",
        states.len()
    );
}
