//! finforced: the real-time control daemon. Thin wiring: configuration, the
//! CAN socket, memory locking, the SCHED_FIFO control thread running `daemon::cycle::run`
//! (which publishes `finforce/state`), the relay thread forwarding it to the viewers'
//! `finforce/view` (`ipc::relay`), and the main thread's duties: the operator desk on
//! `finforce/command` (`ipc::desk`, polled every 10 ms), signals (SIGTERM/SIGINT stop
//! after a neutral cycle, SIGHUP reloads, SIGUSR1 e-stops, SIGUSR2 resets every link and the
//! e-stop), systemd notification (READY after the first healthy cycle, WATCHDOG only while
//! the cycle counter advances) and logging of what the loop hands over.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use clap::Parser;
use finforce::can::SocketBus;
use finforce::contract::BusCounts;
use finforce::daemon::config::Config;
use finforce::daemon::cycle::{Control, Params, Snapshot};
use finforce::daemon::inputs::LISTEN_IDS;
use finforce::daemon::rt;
use finforce::ipc;
use finforce::ipc::desk::{Decision, Desk};
use finforce::ipc::launch;
use finforce::outln;
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM, SIGUSR1, SIGUSR2};
use signal_hook::iterator::Signals;
use tracing::{error, info, warn};

#[derive(Parser)]
#[command(name = "finforced", version, about = "VCUUV tail force-control daemon")]
struct Args {
    /// Configuration file (on the vehicle /etc/finforce/finforced.toml).
    #[arg(long, required_unless_present = "reference")]
    config: Option<PathBuf>,
    /// Print the reference of every configuration key (description, default, accepted
    /// values) and every fault code, as Markdown (docs/reference.md), and exit.
    #[arg(long, conflicts_with_all = ["config", "check_config"])]
    reference: bool,
    /// CAN interface, overriding the configuration's.
    #[arg(long)]
    iface: Option<String>,
    /// Validate the configuration and exit.
    #[arg(long)]
    check_config: bool,
    /// Run even when SCHED_FIFO or memory locking is refused (warns once, loudly).
    #[arg(long)]
    allow_non_rt: bool,
    /// Benches and tests: run cycles back to back as fast as the nodes answer (with
    /// `finsim can --lockstep`), no schedule; implies --allow-non-rt.
    #[arg(long)]
    lockstep: bool,
    /// Stop after this many cycles (tests).
    #[arg(long)]
    cycles: Option<u64>,
    /// Lock-step: the longest wait, s, for a logger that trails by half its buffer and takes
    /// no sample meanwhile (a stopped or hung finlog); then the daemon goes on without it
    /// until it reads again (0.1 to 3600; default 10).
    #[arg(long, value_name = "S")]
    logger_wait_s: Option<f64>,
}

impl Args {
    /// `--logger-wait-s`, checked.
    fn logger_wait(&self) -> Result<Duration> {
        let Some(s) = self.logger_wait_s else {
            return Ok(ipc::progress::DEFAULT_WAIT);
        };
        if !self.lockstep {
            bail!(
                "--logger-wait-s {s}: only a lock-step daemon (--lockstep) waits for its loggers"
            );
        }
        if !(0.1..=3600.0).contains(&s) {
            bail!("--logger-wait-s {s}: must be from 0.1 to 3600 s");
        }
        Ok(Duration::from_secs_f64(s))
    }
}

impl Args {
    /// `--config` (clap makes it present unless `--reference` is).
    fn config(&self) -> &std::path::Path {
        self.config
            .as_deref()
            .unwrap_or(std::path::Path::new("--config"))
    }
}

fn load(args: &Args) -> Result<Config> {
    let mut cfg = Config::load(args.config())?;
    if let Some(i) = &args.iface {
        if finforce::can::bus::IfName::new(i).is_none() {
            bail!("--iface {i:?}: {}", finforce::can::bus::IfName::RULE);
        }
        cfg.interface = i.clone();
        cfg.validate()
            .map_err(|e| anyhow!("{}: {e}", args.config().display()))?;
    }
    cfg.refuse_swing()
        .map_err(|e| anyhow!("{}: {e}", args.config().display()))?;
    Ok(cfg)
}

fn main() -> ExitCode {
    finforce::console::init_tracing(false);
    let args = match finforce::console::parse::<Args>() {
        Ok(a) => a,
        Err(code) => return code,
    };
    match daemon(&args) {
        Ok(()) => finforce::console::exit(0),
        Err(e) => {
            error!("{}", finforce::console::message(e.as_ref()));
            ExitCode::from(2)
        }
    }
}

/// `--check-config`: the configuration's summary and its notes.
fn check_config(args: &Args, cfg: &Config) -> Result<()> {
    outln!(
        "{}: valid: {} at {} Hz, links {:?}",
        args.config().display(),
        cfg.interface,
        cfg.rate_hz,
        cfg.link.iter().map(|l| l.mode).collect::<Vec<_>>()
    )?;
    for a in cfg.advisories() {
        outln!("{}: note: {a}", args.config().display())?;
    }
    Ok(())
}

/// The CPU wake-up latency request, held open for the run (closing the file lifts it); a
/// refusal is a warning that names the fix.
fn wakeup_latency(args: &Args, cfg: &Config) -> Option<std::fs::File> {
    match cfg.rt.cpu_wakeup_latency_us {
        Some(us) if !args.lockstep => match rt::hold_cpu_wakeup_latency(us) {
            Ok(f) => Some(f),
            Err(e) => {
                warn!(
                    "CPU wake-up latency of {us} us not requested (/dev/cpu_dma_latency: {e}): \
                     wake-ups pay deep idle exits; install systemd/60-finforce.rules or set \
                     rt.cpu_wakeup_latency_us = \"off\""
                );
                None
            }
        },
        _ => None,
    }
}

fn daemon(args: &Args) -> Result<()> {
    if args.reference {
        use std::io::Write as _;
        write!(
            std::io::stdout().lock(),
            "{}",
            finforce::daemon::reference::markdown()
        )?;
        return Ok(());
    }
    let logger_wait = args.logger_wait()?;
    let cfg = load(args)?;
    let params =
        Box::new(Params::build(&cfg).map_err(|e| anyhow!("{}: {e}", args.config().display()))?);
    if args.check_config {
        return check_config(args, &cfg);
    }
    for a in cfg.advisories() {
        warn!("{}: {a}", args.config().display());
    }
    let allow_non_rt = args.allow_non_rt || args.lockstep;
    let bus = SocketBus::open(&cfg.interface, &LISTEN_IDS)?;
    let mut refused = lock_memory(allow_non_rt)?;
    // held open for the whole run: closing it lifts the request
    let _wakeup = wakeup_latency(args, &cfg);
    let ctl = Arc::new(Control::default());
    // the control thread and the relay's must not take signals: they are spawned with them
    // blocked (they inherit the mask), then signal-hook handles them here
    let mut signals =
        Signals::new([SIGTERM, SIGINT, SIGHUP, SIGUSR1, SIGUSR2]).context("signals")?;
    let opts = launch::Options {
        rt: cfg.rt,
        lockstep: args.lockstep,
        allow_non_rt,
        max_cycles: args.cycles,
        logger_wait,
    };
    let pending = launch::spawn(params, bus, Arc::clone(&ctl), opts, block_signals)?;
    refused.extend(pending.refused.clone());
    log_start(args, &cfg, &refused);
    // the viewers' feed and the operator's desk exist before the first cycle: the loop never
    // drives a valve without an e-stop path (`ipc::launch`)
    let (handle, launch::Services { relay, mut desk }) = pending.start(&cfg, block_signals)?;
    let supervised = supervise(args, &mut desk, &ctl, &mut signals, &handle);
    desk.close(&ctl);
    let done = handle.join()?;
    log_pace(&done);
    supervised?;
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    // after the last cycle: the viewers get it too
    let r = relay.stop();
    // every iceoryx2 service of this process is gone before the last line says so: a
    // supervisor that kills the process once it read "stopped after" cannot leave a service
    // half removed for the next daemon
    drop(desk);
    log_end(&done, &r);
    Ok(())
}

/// Lock the process's memory; a refusal is an error unless `allow_non_rt`, when it is
/// returned to be named in the NOT REAL-TIME warning.
fn lock_memory(allow_non_rt: bool) -> Result<Vec<String>> {
    let mut refused: Vec<String> = vec![];
    if let Err(e) = rt::lock_memory() {
        if !allow_non_rt {
            bail!("{e} (or run with --allow-non-rt)");
        }
        refused.push(e.to_string());
    }
    Ok(refused)
}

/// The start in the log: what real-time guarantees were `refused`, then what runs.
fn log_start(args: &Args, cfg: &Config, refused: &[String]) {
    if !refused.is_empty() {
        warn!(
            "NOT REAL-TIME: {}; continuing because of --allow-non-rt",
            refused.join("; ")
        );
    }
    info!(
        "running on {} at {} Hz{}: links {:?}",
        cfg.interface,
        cfg.rate_hz,
        if args.lockstep { " (lock-step)" } else { "" },
        cfg.link.iter().map(|l| l.mode).collect::<Vec<_>>()
    );
}

/// How long a lock-step loop waited for its loggers (logged however the run ended).
fn log_pace(done: &launch::Finished) {
    if let Some(p) = done.pace.filter(|p| p.held > 0) {
        info!(
            "lock-step: {} cycle(s) waited for a logger, {:.1} s in all; {} logger(s) given up",
            p.held,
            p.held_ns as f64 / 1e9,
            p.given_up
        );
    }
}

/// The run's end in the log: cycles and overruns, the relay, the bus and
/// every link's input checks.
fn log_end(done: &launch::Finished, r: &ipc::relay::RelayStats) {
    let summary = done.summary;
    info!(
        "stopped after {} cycles, {} overruns; last valve commands neutral",
        summary.cycles, summary.overruns
    );
    info!(
        "relay: {} states to finforce/view, {} not sent, {} receive errors, {:.1} s of CPU",
        r.forwarded,
        r.failed,
        r.receive_errors,
        r.cpu_ns as f64 / 1e9
    );
    let b = &summary.last.bus;
    if b.errors() > 0 {
        info!(
            "bus errors: {} tx-queue-full, {} interface-down, {} no-interface, {} other; socket \
             reopened {} time(s), {} failed attempt(s)",
            b.tx_queue_full, b.interface_down, b.no_interface, b.other, b.reopened, b.reopen_failed
        );
    }
    for (n, l) in summary.last.links.iter().enumerate() {
        let c = &l.checks;
        info!(
            "link {} inputs: {} ok, {} missing, {} late, {} crc, {} counter, {} range",
            n + 1,
            c.ok,
            c.missing,
            c.late,
            c.crc,
            c.counter,
            c.range
        );
    }
}

/// Block (or unblock) the signals the main thread handles, for the calling thread.
fn block_signals(block: bool) {
    // SAFETY: sigset_t is plain data, filled by sigemptyset/sigaddset before use; the mask
    // change only affects the calling thread.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for s in [SIGTERM, SIGINT, SIGHUP, SIGUSR1, SIGUSR2] {
            libc::sigaddset(&mut set, s);
        }
        let how = if block {
            libc::SIG_BLOCK
        } else {
            libc::SIG_UNBLOCK
        };
        libc::pthread_sigmask(how, &set, std::ptr::null_mut());
    }
}

/// The main thread until the control thread ends.
fn supervise(
    args: &Args,
    desk: &mut Desk,
    ctl: &Control,
    signals: &mut Signals,
    handle: &launch::Running,
) -> Result<()> {
    let mut notify = Notify::new();
    let mut watch = DeskWatch::new();
    let mut said = StateLog::new();
    while !handle.is_finished() {
        for sig in signals.pending() {
            on_signal(sig, args, desk, ctl);
        }
        watch.poll(desk, ctl);
        notify.update(ctl);
        if let Ok(snap) = ctl.snapshot.try_lock().map(|s| *s) {
            said.update(&snap);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    watch.result
}

/// Act on one signal the main thread handles.
fn on_signal(sig: i32, args: &Args, desk: &mut Desk, ctl: &Control) {
    match sig {
        SIGTERM | SIGINT => {
            info!("signal {sig}: valves to neutral, stopping");
            ctl.stop.store(true, Ordering::Relaxed);
        }
        SIGUSR1 => {
            warn!("SIGUSR1: E-STOP");
            ctl.estop.store(true, Ordering::Relaxed);
        }
        SIGUSR2 => {
            info!("SIGUSR2: reset of every link (and the e-stop)");
            ctl.reset.store(0x0F, Ordering::Relaxed);
        }
        SIGHUP => reload(args, desk, ctl),
        _ => {}
    }
}

/// The operator's desk as the main thread polls it: since when it fails, and the run's
/// result (an error once it failed past [`DESK_GRACE`]).
struct DeskWatch {
    failing: Option<Instant>,
    result: Result<()>,
}

impl DeskWatch {
    /// A desk not failing, the run so far fine.
    fn new() -> Self {
        DeskWatch {
            failing: None,
            result: Ok(()),
        }
    }

    /// Poll the desk once and log its decisions, feed errors and advisories; a desk that
    /// stays broken stops the loop.
    fn poll(&mut self, desk: &mut Desk, ctl: &Control) {
        match desk.poll(ctl) {
            Ok(decisions) => {
                decisions.iter().for_each(log_decision);
                self.failing = None;
            }
            Err(e) => {
                warn!("finforce/command: {e}");
                // a desk that stays broken is no e-stop path: stop on a neutral cycle
                let since = *self.failing.get_or_insert_with(Instant::now);
                if since.elapsed() >= DESK_GRACE && self.result.is_ok() {
                    error!(
                        "finforce/command failing for {} s: valves to neutral, stopping",
                        DESK_GRACE.as_secs()
                    );
                    ctl.stop.store(true, Ordering::Relaxed);
                    self.result = Err(anyhow!("finforce/command failed: {e}"));
                }
            }
        }
        for e in desk.take_feed_errors() {
            warn!("finforce/config: {e}");
        }
        for a in desk.take_advisories() {
            warn!("configuration change: {a}");
        }
    }
}

/// What systemd has been told: READY once, after the first healthy cycle; WATCHDOG only
/// while the cycle counter advances.
struct Notify {
    watchdog: Option<Duration>,
    ready: bool,
    fed_at: u64,
    last_feed: Instant,
}

impl Notify {
    /// Nothing said yet; the watchdog interval systemd asks for, if any.
    fn new() -> Self {
        Notify {
            watchdog: sd_notify::watchdog_enabled(),
            ready: false,
            fed_at: 0,
            last_feed: Instant::now(),
        }
    }

    /// Say READY or feed the watchdog when the loop's counters call for it.
    fn update(&mut self, ctl: &Control) {
        let cycles = ctl.cycles.load(Ordering::Relaxed);
        if !self.ready && ctl.healthy_cycles.load(Ordering::Relaxed) > 0 {
            self.ready = true;
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
            info!("first healthy cycle: READY");
        }
        if let Some(w) = self.watchdog {
            if cycles > self.fed_at && self.last_feed.elapsed() >= w / 4 {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                self.fed_at = cycles;
                self.last_feed = Instant::now();
            }
        }
    }
}

/// What the log said last of the loop's state: each link's fault, the e-stop, the bus, and
/// when the last periodic line went out.
struct StateLog {
    last_log: Instant,
    faults: [u8; 4],
    estop: u8,
    bus: BusLog,
}

impl StateLog {
    /// Nothing said yet: every link healthy, the e-stop clear.
    fn new() -> Self {
        StateLog {
            last_log: Instant::now(),
            faults: [0u8; 4],
            estop: 0u8,
            bus: BusLog::default(),
        }
    }

    /// Log what changed in `snap` since the last call, and every 10 s the timing line.
    fn update(&mut self, snap: &Snapshot) {
        for (n, l) in snap.state.links.iter().enumerate() {
            if l.fault != self.faults[n] {
                match finforce::contract::fault_name(l.fault) {
                    Some(c) => warn!("link {}: FAULT {c} (valve neutral)", n + 1),
                    None => info!("link {}: fault cleared", n + 1),
                }
                self.faults[n] = l.fault;
            }
        }
        log_bus(&mut self.bus, &snap.state.bus, snap.state.cycle);
        if snap.state.estop != self.estop {
            self.estop = snap.state.estop;
            warn!(
                "e-stop {}",
                if self.estop == 1 {
                    "LATCHED"
                } else {
                    "cleared"
                }
            );
        }
        if self.last_log.elapsed() >= Duration::from_secs(10) && snap.state.cycle > 0 {
            self.last_log = Instant::now();
            log_timing(snap);
        }
    }
}

/// The periodic line: overruns, the phases' p99 and the bus's error counts.
fn log_timing(snap: &Snapshot) {
    let t = &snap.timing;
    let b = &snap.state.bus;
    info!(
        "cycle {}: overruns {}, wake p99 {} us, compute p99 {} us, receive p99 {} us; \
         bus errors: {} tx-queue-full, {} interface-down, {} no-interface, {} other; \
         reopened {}",
        snap.state.cycle,
        t.overruns,
        t.wake.quantile_ns(0.99) / 1000,
        t.compute.quantile_ns(0.99) / 1000,
        t.receive.quantile_ns(0.99) / 1000,
        b.tx_queue_full,
        b.interface_down,
        b.no_interface,
        b.other,
        b.reopened
    );
}

/// How long the operator's desk may fail before the loop stops: a passing fault of iceoryx2
/// is ridden out, a broken e-stop path is not.
const DESK_GRACE: Duration = Duration::from_secs(1);

/// What the bus lines said last.
#[derive(Default)]
struct BusLog {
    prev: BusCounts,
    cycle: u64,
    tx_full: bool,
}

/// Say once when the bus breaks and once when it is back (the counts are in every state), and
/// the same for a transmit queue that refuses frames.
fn log_bus(log: &mut BusLog, now: &BusCounts, cycle: u64) {
    if cycle == log.cycle {
        return; // the same snapshot
    }
    log.cycle = cycle;
    let prev = &mut log.prev;
    let refusing = now.tx_queue_full > prev.tx_queue_full;
    if refusing != log.tx_full {
        log.tx_full = refusing;
        if refusing {
            warn!(
                "CAN transmit queue full (ENOBUFS: no node acknowledges, or the bus is saturated): \
                 frames dropped, links fault on their missing inputs after input_fail_cycles"
            );
        } else {
            info!(
                "CAN transmit queue accepts frames again ({} refused so far); `finctl reset` \
                 brings the faulted links back",
                now.tx_queue_full
            );
        }
    }
    if now.broken != prev.broken {
        if now.broken != 0 {
            let why = if now.no_interface > prev.no_interface {
                "interface gone"
            } else if now.interface_down > prev.interface_down {
                "interface down"
            } else {
                "socket error"
            };
            warn!(
                "CAN bus failing ({why}): inputs missing, links fault after input_fail_cycles; \
                 reopening the socket about once a second"
            );
        } else {
            info!(
                "CAN bus back (socket reopened {} time(s) so far); `finctl reset` brings the \
                 faulted links back",
                now.reopened
            );
        }
    }
    *prev = *now;
}

fn log_decision(d: &Decision) {
    match d {
        Decision::Applied {
            from,
            command,
            generation,
            cycle,
        } => info!(
            "command {command} from {from}: accepted, generation {generation} from cycle {cycle}"
        ),
        Decision::Rejected {
            from,
            command,
            reason,
        } => {
            let c = command.map_or_else(|| "(undecodable)".into(), |c| c.to_string());
            warn!("command {c} from {from}: REJECTED, nothing changed: {reason}")
        }
    }
}

/// SIGHUP: re-read and validate the whole file; hand it to the loop or keep running as is.
fn reload(args: &Args, desk: &mut Desk, ctl: &Control) {
    let res = load(args).and_then(|c| {
        c.reload_check(desk.running())?;
        let p = Params::build(&c)?;
        Ok((c, p))
    });
    match res.and_then(|(c, p)| Ok(desk.reload(c, p, ctl)?)) {
        Ok(g) => {
            info!("SIGHUP: configuration reloaded as generation {g}, applied at the next cycle");
        }
        Err(e) => warn!(
            "SIGHUP: configuration REJECTED, nothing changed: {}",
            finforce::console::message(e.as_ref())
        ),
    }
}
