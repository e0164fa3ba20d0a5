//! How finforced starts its loop, in the order that keeps every valve neutral until an
//! operator can stop it: the control thread is spawned first (with the process's signals
//! blocked, so that only the main thread takes them) and asks for SCHED_FIFO; the main thread
//! learns whether that was granted, then makes the relay of `finforce/state` to the viewers
//! and the operator's desk (`finforce/command`, `finforce/config`, `finforce/audit`); only
//! when all of them exist does it tell the control thread to go. Otherwise the thread is told
//! "no", ends without a cycle, and the start-up fails naming what could not be made.
//!
//! The control thread makes its own iceoryx2 publisher (iceoryx2 ports are not `Send`) after
//! the relay's subscriber exists, so the viewers' connection is made before the first cycle.
//! Off the control path: this allocates and blocks; the loop it starts does neither.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use thiserror::Error;

use super::audit::AuditPublisher;
use super::command_service::CommandServer;
use super::config_feed::ConfigPublisher;
use super::desk::Desk;
use super::progress::PaceStats;
use super::relay::Relay;
use super::{IpcError, StatePublisher};
use crate::can::bus::CanBus;
use crate::daemon::config::{Config, RtConfig};
use crate::daemon::cycle::{run, Clock, Control, Daemon, LockstepClock, Params, RunSummary};
use crate::daemon::rt::{self, WallClock};

/// How the control thread runs.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    /// SCHED_FIFO priority and CPU.
    pub rt: RtConfig,
    /// Lock-step with `finsim can --lockstep`: no schedule, no SCHED_FIFO asked.
    pub lockstep: bool,
    /// Go on when SCHED_FIFO is refused.
    pub allow_non_rt: bool,
    /// Stop after this many cycles (tests).
    pub max_cycles: Option<u64>,
    /// Lock-step: the longest wait for a logger that trails.
    pub logger_wait: Duration,
}

/// Why the loop did not start or ended badly.
#[derive(Debug, Error)]
pub enum LaunchError {
    /// The thread could not be spawned.
    #[error("spawn the control thread: {0}")]
    Spawn(std::io::Error),
    /// SCHED_FIFO (or the CPU pinning) was refused and non-real-time running not allowed.
    #[error("{0} (or run with --allow-non-rt)")]
    NotRealtime(String),
    /// The relay or the desk could not be made: no cycle ran.
    #[error("no valve was enabled: the control loop never started: {what}: {err}")]
    NoDesk {
        /// Which service.
        what: &'static str,
        /// iceoryx2's reason.
        err: IpcError,
    },
    /// The control thread was told not to start.
    #[error("control thread not started")]
    NotStarted,
    /// The control thread's publisher could not be made.
    #[error("the control thread's publisher: {0}")]
    Publisher(IpcError),
    /// The control thread panicked.
    #[error("the control thread panicked")]
    Panicked,
}

/// The control thread, spawned and waiting for its go.
#[derive(Debug)]
pub struct Pending {
    handle: JoinHandle<Result<Finished, LaunchError>>,
    go: SyncSender<bool>,
    /// SCHED_FIFO's refusal when it was refused and non-real-time running is allowed.
    pub refused: Option<String>,
}

/// The running control thread.
#[derive(Debug)]
pub struct Running {
    handle: JoinHandle<Result<Finished, LaunchError>>,
}

/// How the loop ended.
#[derive(Debug, Clone, Copy)]
pub struct Finished {
    /// The loop's summary.
    pub summary: RunSummary,
    /// Lock-step: how long the loop waited for its loggers.
    pub pace: Option<PaceStats>,
}

/// The relay and the operator's desk, made before the first cycle.
pub struct Services {
    /// The relay of `finforce/state` to `finforce/view`.
    pub relay: Relay,
    /// The operator's desk.
    pub desk: Desk,
}

/// Spawn the control thread over `bus` with `params` (its signals blocked by `block`, which
/// runs on the spawning thread before and after the spawn: true, then false); it asks for
/// SCHED_FIFO and waits for [`Pending::go`].
pub fn spawn<B: CanBus + Send + 'static>(
    params: Box<Params>,
    bus: B,
    ctl: Arc<Control>,
    opts: Options,
    block: impl Fn(bool),
) -> Result<Pending, LaunchError> {
    let (tx, rx) = sync_channel::<Option<String>>(1);
    let (go_tx, go_rx) = sync_channel::<bool>(1);
    block(true);
    let handle = std::thread::Builder::new()
        .name("finforced-rt".into())
        .stack_size(2 << 20)
        .spawn(move || control_thread(params, bus, &ctl, opts, &tx, &go_rx));
    block(false);
    let handle = handle.map_err(LaunchError::Spawn)?;
    let refused = rx.recv().ok().flatten();
    let pending = Pending {
        handle,
        go: go_tx,
        refused,
    };
    match pending.refused.clone() {
        Some(e) if !opts.allow_non_rt => {
            let _ = pending.abort();
            Err(LaunchError::NotRealtime(e))
        }
        _ => Ok(pending),
    }
}

impl Pending {
    /// Make the relay (its thread spawned with the signals blocked by `block`) and the desk
    /// for `cfg`; then the go. When one cannot be made the thread is told "no" and joined: no
    /// cycle ran.
    pub fn start(
        self,
        cfg: &Config,
        block: impl Fn(bool),
    ) -> Result<(Running, Services), LaunchError> {
        block(true);
        let relay = Relay::start();
        block(false);
        let made = relay
            .map_err(|err| LaunchError::NoDesk {
                what: "the relay of finforce/state to finforce/view",
                err,
            })
            .and_then(|relay| Ok((relay, desk(cfg)?)));
        match made {
            Ok((relay, desk)) => {
                let _ = self.go.send(true);
                Ok((
                    Running {
                        handle: self.handle,
                    },
                    Services { relay, desk },
                ))
            }
            Err(e) => {
                let _ = self.abort();
                Err(e)
            }
        }
    }

    /// Tell the thread "no" and join it.
    pub fn abort(self) -> Result<Finished, LaunchError> {
        let _ = self.go.send(false);
        self.handle.join().map_err(|_| LaunchError::Panicked)?
    }
}

impl Running {
    /// Whether the control thread has ended.
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// Wait for the control thread's end.
    pub fn join(self) -> Result<Finished, LaunchError> {
        self.handle.join().map_err(|_| LaunchError::Panicked)?
    }
}

fn desk(cfg: &Config) -> Result<Desk, LaunchError> {
    let no = |what| move |err| LaunchError::NoDesk { what, err };
    let server = CommandServer::create().map_err(no("finforce/command"))?;
    let feed = ConfigPublisher::create().map_err(no("finforce/config"))?;
    let audit = AuditPublisher::create().map_err(no("finforce/audit"))?;
    Ok(Desk::new(cfg.clone(), Some(server))
        .with_feed(feed)
        .with_audit(audit))
}

fn control_thread<B: CanBus>(
    params: Box<Params>,
    mut bus: B,
    ctl: &Control,
    opts: Options,
    tx: &SyncSender<Option<String>>,
    go: &Receiver<bool>,
) -> Result<Finished, LaunchError> {
    let refused = if opts.lockstep {
        None
    } else {
        rt::make_realtime(opts.rt.priority, opts.rt.cpu)
            .err()
            .map(|e| e.to_string())
    };
    let fatal = refused.is_some() && !opts.allow_non_rt;
    let _ = tx.send(refused);
    if fatal || !go.recv().unwrap_or(false) {
        return Err(LaunchError::NotStarted);
    }
    rt::prefault_stack(256 * 1024);
    let mut publ = StatePublisher::create().map_err(LaunchError::Publisher)?;
    if opts.lockstep {
        publ.pace_loggers(opts.logger_wait)
            .map_err(LaunchError::Publisher)?;
    }
    let mut d = Daemon::new(params, Instant::now());
    let mut go =
        |clock: &mut dyn Clock| run(&mut d, &mut bus, clock, &mut publ, ctl, opts.max_cycles);
    let summary = if opts.lockstep {
        go(&mut LockstepClock {
            timeout: Duration::from_secs(5),
        })
    } else {
        go(&mut WallClock::new())
    };
    ctl.stop.store(true, Ordering::Relaxed);
    Ok(Finished {
        summary,
        pace: publ.pace_stats(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emu::{EmuConfig, Emulator, LocalBus};

    fn opts() -> Options {
        Options {
            rt: Config::example().rt,
            lockstep: true,
            allow_non_rt: true,
            max_cycles: Some(20),
            logger_wait: Duration::from_secs(1),
        }
    }

    fn bus() -> LocalBus {
        let plant = crate::model::presets::load("vcuuv").unwrap();
        LocalBus::new(Emulator::new(plant, EmuConfig::lockstep(1)))
    }

    fn params() -> Box<Params> {
        Box::new(Params::build(&Config::example()).unwrap())
    }

    #[test]
    fn without_its_desk_the_loop_never_runs_a_cycle() {
        let _one = crate::ipc::tests::PUBLISHING
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        // another desk holds finforce/command: this daemon's cannot be made
        let _held = CommandServer::create().unwrap();
        let ctl = Arc::new(Control::default());
        let pending = spawn(params(), bus(), Arc::clone(&ctl), opts(), |_| {}).unwrap();
        let Err(e) = pending.start(&Config::example(), |_| {}) else {
            panic!("the desk was made beside another's finforce/command");
        };
        assert!(
            matches!(
                e,
                LaunchError::NoDesk {
                    what: "finforce/command",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().starts_with("no valve was enabled"), "{e}");
        assert_eq!(ctl.cycles.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn with_its_desk_the_loop_runs_and_ends_on_a_neutral_cycle() {
        let _one = crate::ipc::tests::PUBLISHING
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let ctl = Arc::new(Control::default());
        let pending = spawn(params(), bus(), Arc::clone(&ctl), opts(), |_| {}).unwrap();
        assert_eq!(pending.refused, None, "lock-step asks for no SCHED_FIFO");
        let (running, services) = pending.start(&Config::example(), |_| {}).unwrap();
        let done = running.join().unwrap();
        // 20 cycles and the final neutral one
        assert_eq!(done.summary.cycles, 21);
        assert_eq!(done.summary.last.valve_enable, 0);
        assert!(ctl.stop.load(Ordering::Relaxed));
        services.relay.stop();
    }

    #[test]
    fn a_thread_told_no_runs_nothing() {
        let ctl = Arc::new(Control::default());
        let pending = spawn(params(), bus(), Arc::clone(&ctl), opts(), |_| {}).unwrap();
        assert!(matches!(pending.abort(), Err(LaunchError::NotStarted)));
        assert_eq!(ctl.cycles.load(Ordering::Relaxed), 0);
    }
}
