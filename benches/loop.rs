//! The daemon loop's benchmark harness, run by `tools/bench`, which writes
//! `docs/bench.md`. Each mode prints one JSON line of figures; nothing here asserts.
//!
//! - `compute --cycles N [--publish] [--all-arc] [--coupling]`: `run_cycle` (SYNC encode, decode and check six node
//!   frames, fault logic, four links' estimate and control, gate, encode two valve frames;
//!   with `--publish` also the iceoryx2 publish and its event, `--subscriber event|poll` with
//!   a subscriber thread that waits on the event or polls; `--priority P` at SCHED_FIFO) against a recorded bus ([`ReplayBus`]), timed
//!   per cycle, with heap allocations counted.
//! - `loop --seconds S [--priority P] [--finlog EXE] [--relay] [--busy]`: the real loop (`run` with the
//!   CLOCK_MONOTONIC wall clock at SCHED_FIFO, memory locked, CPU wake-up latency held at 0 as
//!   finforced does) against the recorded bus,
//!   publishing `finforce/state` through iceoryx2: wake-up latency per cycle, overruns,
//!   allocations on the control thread after start-up; with `--finlog`, a real finlog process
//!   subscribed (its stop line: samples, gaps, receive latency, CPU; `--finlog-args '--receive
//!   event'` passes its receive flags); with `--relay`, finforced's relay thread to
//!   `finforce/view` (its forwarded count and CPU); with `--busy`, a busy-polling
//!   subscriber thread measuring the transport's own latency; `--raw FILE` writes each
//!   cycle's wake-up latency, ns, a line each.
//! - `busload`: the DBC's worst-case bus load.
//!
//! Allocations are counted by a global allocator on the control thread only, from the 100th
//! cycle on (start-up, the first publish and iceoryx2's port set-up are before).

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use finforce::contract::CycleState;
use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run, run_cycle, Control, Daemon, LockstepClock, Params, Publisher};
use finforce::daemon::fault::Requests;
use finforce::daemon::rt::{self, WallClock};
use finforce::emu::{EmuConfig, Emulator, ReplayBus};
use finforce::ipc::latency::LatencyHist;
use finforce::ipc::relay::Relay;
use finforce::ipc::{Feed, Receive, StatePublisher, StateSubscriber};
use finforce::model::presets;
use serde_json::json;

#[path = "../tests/support/counting.rs"]
mod counting;

const WARMUP: u64 = 100;
const EXAMPLE: &str = include_str!("../systemd/finforced.toml");

/// The example configuration, or (`all_arc`) with every link a virtual spring on `arc`: the
/// costliest controller on all four links; `coupling` turns the coupling feedforward on (with
/// `all_arc`, the whole-chain observer every cycle).
fn setup(all_arc: bool, coupling: bool) -> (Params, ReplayBus) {
    let mut text = if all_arc {
        EXAMPLE.replace(
            "mode = \"position\"\n",
            "mode = \"spring\"\ncontroller = \"arc\"\nks_n_per_m = 20000.0\n",
        )
    } else {
        EXAMPLE.to_string()
    };
    if coupling {
        text = text.replace(
            "coupling_feedforward = false",
            "coupling_feedforward = true",
        );
    }
    let cfg = Config::from_toml(&text, "systemd/finforced.toml").unwrap();
    if all_arc {
        assert!(cfg
            .link
            .iter()
            .all(|l| l.controller == finforce::control::force::ControllerKind::Arc));
    }
    assert_eq!(cfg.coupling_feedforward, coupling);
    let params = Params::build(&cfg).unwrap();
    let emu = Emulator::new(presets::load("vcuuv").unwrap(), EmuConfig::lockstep(1));
    // 10 s of the example's motion: spring on link 3, the others swimming
    let bus = ReplayBus::record(emu, &params, 4000);
    (params, bus)
}

fn quantiles_us(v: &mut [u64]) -> serde_json::Value {
    v.sort_unstable();
    let q = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1] as f64 / 1e3;
    json!({ "p50_us": q(0.5), "p99_us": q(0.99), "max_us": q(1.0), "n": v.len() })
}

/// A subscriber thread receiving `mode`'s way until `stop` (`event`: it consumes every event,
/// so each publish's notify sends a datagram; `poll`: it never does, as a paced subscriber
/// between its fall-backs); it returns the samples received.
fn receiver(mode: &str, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    let mode = match mode {
        "event" => Receive::Event,
        "poll" => Receive::Poll(Duration::from_micros(50)),
        m => panic!("--subscriber {m}: event or poll"),
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let h = std::thread::spawn(move || {
        let mut sub =
            StateSubscriber::open_or_create("finforce-bench-receiver", Feed::Direct).unwrap();
        sub.set_receive(mode);
        tx.send(()).unwrap();
        let mut n = 0;
        while !stop.load(Ordering::Relaxed) {
            if sub.wait(Duration::from_millis(10)).unwrap().is_some() {
                n += 1;
            }
        }
        n
    });
    rx.recv().unwrap();
    h
}

fn compute(
    cycles: usize,
    publish: bool,
    all_arc: bool,
    coupling: bool,
    subscriber: Option<&str>,
    prio: Option<u8>,
) {
    let (params, mut bus) = setup(all_arc, coupling);
    let refused = prio.and_then(|p| rt::make_realtime(p, None).err().map(|e| e.to_string()));
    let mut publ = publish.then(|| StatePublisher::create().unwrap());
    let stop = Arc::new(AtomicBool::new(false));
    let rx = subscriber.map(|m| receiver(m, Arc::clone(&stop)));
    let mut d = Daemon::new(Box::new(params), Instant::now());
    let mut clock = LockstepClock {
        timeout: Duration::from_millis(1),
    };
    let mut ns = Vec::with_capacity(cycles);
    let t0 = Instant::now();
    for k in 0..(WARMUP as usize + cycles) {
        if k == WARMUP as usize {
            counting::reset();
            counting::count_this_thread(true);
        }
        let t = Instant::now();
        match publ.as_mut() {
            Some(p) => run_cycle(
                &mut d,
                &mut bus,
                &mut clock,
                p,
                Requests::default(),
                t0,
                false,
            ),
            None => run_cycle(
                &mut d,
                &mut bus,
                &mut clock,
                &mut (),
                Requests::default(),
                t0,
                false,
            ),
        };
        let dt = t.elapsed().as_nanos() as u64;
        if k >= WARMUP as usize {
            ns.push(dt);
        }
    }
    counting::count_this_thread(false);
    let allocs = counting::allocations();
    stop.store(true, Ordering::Relaxed);
    let received = rx.map(|h| h.join().unwrap());
    println!(
        "{}",
        json!({
            "mode": "compute",
            "links_on_arc": if all_arc { 4 } else { 1 },
            "coupling": coupling,
            "cycles": cycles,
            "publish": publish,
            "subscriber": subscriber,
            "received": received,
            "priority": prio,
            "realtime_refused": refused,
            "run_cycle": quantiles_us(&mut ns),
            "allocations": allocs,
            "allocations_per_cycle": allocs as f64 / cycles as f64,
        })
    );
}

/// Publishes through iceoryx2 and keeps each cycle's wake-up latency; turns the allocation
/// count on after the warm-up.
struct Recorder {
    inner: StatePublisher,
    wake_ns: Vec<u64>,
}

impl Publisher for Recorder {
    fn publish(&mut self, s: &CycleState) {
        self.inner.publish(s);
        if s.cycle == WARMUP {
            counting::reset();
            counting::count_this_thread(true);
        }
        if s.cycle >= WARMUP && self.wake_ns.len() < self.wake_ns.capacity() {
            self.wake_ns.push(s.wake_latency_ns);
        }
    }
}

struct LoopArgs {
    seconds: f64,
    priority: u8,
    finlog: Option<String>,
    /// finlog's receive flags, one string (`--receive event`).
    finlog_args: Vec<String>,
    /// finforced's relay thread beside the loop (`finforce/view`).
    relay: bool,
    busy: bool,
    raw: Option<String>,
    /// Pin the control thread to this CPU (as finforced's `rt.cpu`).
    cpu: Option<usize>,
}

fn busy_subscriber(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<LatencyHist> {
    std::thread::spawn(move || {
        let sub = StateSubscriber::open_or_create("finforce-bench-busy", Feed::Direct).unwrap();
        let mut h = LatencyHist::default();
        while !stop.load(Ordering::Relaxed) {
            while let Some(s) = sub.next().unwrap() {
                h.record_since(s.published_mono_ns);
            }
            std::hint::spin_loop();
        }
        h
    })
}

fn finlog_proc(exe: &str, extra: &[String]) -> std::process::Child {
    let dir = std::env::temp_dir().join(format!("finforce-bench-{}", std::process::id()));
    let mut c = Command::new(exe)
        .args(["--out", dir.to_str().unwrap()])
        .args(extra)
        .stderr(Stdio::piped())
        .spawn()
        .expect("finlog");
    // wait until it has subscribed, so it has every cycle
    let err = c.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for l in std::io::BufReader::new(err).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    loop {
        let l = rx
            .recv_timeout(Duration::from_secs(10))
            .expect("finlog subscribes");
        if l.contains("subscribed") {
            break;
        }
    }
    FINLOG_LINES.with(|s| *s.borrow_mut() = Some(rx));
    c
}

thread_local! {
    static FINLOG_LINES: std::cell::RefCell<Option<std::sync::mpsc::Receiver<String>>> =
        const { std::cell::RefCell::new(None) };
}

fn finlog_stop(mut c: std::process::Child) -> String {
    // SAFETY: kill(2) on our own child; no memory is touched.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    let _ = c.wait();
    FINLOG_LINES.with(|s| {
        let rx = s.borrow_mut().take().unwrap();
        rx.iter()
            .find(|l| l.contains("stopped:"))
            .unwrap_or_default()
    })
}

fn realtime_loop(a: &LoopArgs) {
    let (params, bus) = setup(false, false);
    let rate = params.config.rate_hz;
    let cycles = (a.seconds * rate) as u64;
    let mem = rt::lock_memory().err().map(|e| e.to_string());
    // as finforced does with `rt.cpu_wakeup_latency_us = 0` (and cyclictest by default)
    let qos = rt::hold_cpu_wakeup_latency(0);
    let qos_refused = qos.as_ref().err().map(|e| e.to_string());
    let finlog = a.finlog.as_deref().map(|e| finlog_proc(e, &a.finlog_args));
    // as finforced: the relay subscribes before the control thread's publisher exists
    let relay = a.relay.then(|| Relay::start().unwrap());
    let stop = Arc::new(AtomicBool::new(false));
    let busy = a.busy.then(|| busy_subscriber(Arc::clone(&stop)));
    let (prio, cpu) = (a.priority, a.cpu);
    let h = std::thread::Builder::new()
        .stack_size(2 << 20)
        .spawn(move || {
            let refused = rt::make_realtime(prio, cpu).err().map(|e| e.to_string());
            rt::prefault_stack(256 * 1024);
            let mut bus = bus;
            let mut publ = Recorder {
                inner: StatePublisher::create().unwrap(),
                wake_ns: Vec::with_capacity(cycles as usize),
            };
            let mut d = Daemon::new(Box::new(params), Instant::now());
            let ctl = Control::default();
            let t = Instant::now();
            let s = run(
                &mut d,
                &mut bus,
                &mut WallClock::new(),
                &mut publ,
                &ctl,
                Some(cycles + WARMUP),
            );
            counting::count_this_thread(false);
            let wall = t.elapsed().as_secs_f64();
            let allocs = counting::allocations();
            let sent = (publ.inner.sent, publ.inner.failed);
            (s, publ.wake_ns, sent, allocs, refused, wall)
        })
        .unwrap();
    let (s, mut wake_ns, (sent, failed), allocs, refused, wall) = h.join().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    stop.store(true, Ordering::Relaxed);
    let busy = busy.map(|b| b.join().unwrap());
    let relayed = relay.map(Relay::stop);
    let finlog_line = finlog.map(finlog_stop);
    if let Some(path) = &a.raw {
        let lines: Vec<String> = wake_ns.iter().map(u64::to_string).collect();
        std::fs::write(path, lines.join("\n") + "\n").unwrap();
    }
    println!(
        "{}",
        json!({
            "mode": "loop",
            "rate_hz": rate,
            "priority": prio,
            "cycles": s.cycles,
            "wall_s": wall,
            "overruns": s.overruns,
            "wake": quantiles_us(&mut wake_ns),
            "allocations": allocs,
            "allocations_per_cycle": allocs as f64 / cycles as f64,
            "published": sent,
            "publish_failed": failed,
            "realtime_refused": refused,
            "memory_lock_refused": mem,
            "cpu_wakeup_latency_refused": qos_refused,
            "busy_subscriber": busy.map(|h| json!({
                "n": h.n,
                "p50_us": h.quantile_us(0.5),
                "p99_us": h.quantile_us(0.99),
                "max_us": h.max_ns as f64 / 1e3,
            })),
            "finlog": finlog_line,
            "relay": relayed.map(|r| json!({
                "forwarded": r.forwarded,
                "failed": r.failed,
                "cpu_percent": r.cpu_ns as f64 / 1e9 / wall * 100.0,
            })),
        })
    );
}

fn busload() {
    use finforce::can::busload;
    println!(
        "{}",
        json!({
            "mode": "busload",
            "bits_per_cycle": busload::bits_per_cycle(400),
            "bits_per_second": busload::bits_per_second(),
            "load_fraction": busload::load_fraction(),
        })
    );
}

/// `plot DIR OUT.png`: tools/bench's wake-up rounds (`wake-*.raw`, ns) against cyclictest's
/// histograms (`cyclictest-*.txt`, 1 us buckets) as exceedance curves.
fn plot(dir: Option<&str>, out: Option<&str>) {
    let (Some(dir), Some(out)) = (dir, out) else {
        eprintln!("usage: loop plot DIR OUT.png");
        std::process::exit(2);
    };
    let mut ours = vec![];
    let mut theirs = vec![];
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&p).unwrap_or_default();
        if name.starts_with("wake-") && name.ends_with(".raw") {
            ours.extend(
                text.split_whitespace()
                    .map(|x| x.parse::<f64>().unwrap() / 1e3),
            );
        } else if name.starts_with("cyclictest-") {
            for l in text.lines().filter(|l| !l.starts_with('#')) {
                let mut it = l.split_whitespace().map(|x| x.parse::<u64>());
                if let (Some(Ok(us)), Some(Ok(n))) = (it.next(), it.next()) {
                    theirs.extend(std::iter::repeat_n(us as f64 + 0.5, n as usize));
                }
            }
        }
    }
    finforce::sim::output::write_latency_plot(
        &[("finforced loop", ours), ("cyclictest", theirs)],
        "wake-up latency at 400 Hz, SCHED_FIFO 80",
        std::path::Path::new(out),
    )
    .unwrap();
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    // `cargo bench` passes `--bench`; ignore it
    let args: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| *a != "--bench")
        .collect();
    let val = |name: &str| {
        args.iter()
            .position(|a| *a == name)
            .and_then(|i| args.get(i + 1).copied())
    };
    match args.first().copied() {
        Some("compute") => compute(
            val("--cycles").map_or(20_000, |v| v.parse().unwrap()),
            args.contains(&"--publish"),
            args.contains(&"--all-arc"),
            args.contains(&"--coupling"),
            val("--subscriber"),
            val("--priority").map(|v| v.parse().unwrap()),
        ),
        Some("loop") => realtime_loop(&LoopArgs {
            seconds: val("--seconds").map_or(10.0, |v| v.parse().unwrap()),
            priority: val("--priority").map_or(80, |v| v.parse().unwrap()),
            finlog: val("--finlog").map(String::from),
            finlog_args: val("--finlog-args")
                .map(|v| v.split_whitespace().map(String::from).collect())
                .unwrap_or_default(),
            busy: args.contains(&"--busy"),
            relay: args.contains(&"--relay"),
            raw: val("--raw").map(String::from),
            cpu: val("--cpu").map(|v| v.parse().unwrap()),
        }),
        Some("busload") => busload(),
        Some("plot") => plot(args.get(1).copied(), args.get(2).copied()),
        _ => {
            eprintln!(
                "usage: loop compute [--cycles N] [--publish [--subscriber event|poll]] [--all-arc] [--coupling] [--priority P] | loop [--seconds S] [--priority P] \
                 [--cpu N] [--finlog EXE [--finlog-args 'ARGS']] [--relay] [--busy] [--raw FILE] | busload"
            );
            std::process::exit(2);
        }
    }
}
