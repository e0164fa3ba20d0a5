//! One fault run's processes: `finsim can --lockstep` (with its `--fault` flags), a tap on
//! vcan0, finlog writing MCAP into the run's own directory, and `finforced --lockstep` on the
//! example configuration with the neighbours still. The run lasts until the scenario says
//! stop; every wait is for an event (a SYNC of a given cycle, a line), bounded by [`WAIT`].

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use finforce::can::bus::{CanBus, RxEvent};
use finforce::can::codec::{self, Msg};
use finforce::can::{decode, Rx, SocketBus};
use finforce::daemon::command::Command;
use finforce::ipc::command_service::{CommandClient, CommandReply};

use crate::procs::{Proc, Tap, IFACE, WAIT};
use crate::record::{self, LogCycle, WireRun};

pub const FINFORCED: &str = env!("CARGO_BIN_EXE_finforced");
pub const FINLOG: &str = env!("CARGO_BIN_EXE_finlog");
pub const FINCTL: &str = env!("CARGO_BIN_EXE_finctl");
const EXAMPLE: &str = include_str!("../../systemd/finforced.toml");

/// The example configuration with the neighbours held still.
pub fn still() -> String {
    EXAMPLE.replace(
        "amp_deg = [4.0, 6.0, 0.0, 12.0]",
        "amp_deg = [0.0, 0.0, 0.0, 0.0]",
    )
}

/// Where a run keeps its files.
pub fn work_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("faults")
}

/// The processes of one run.
pub struct Rig {
    pub emu: Option<Proc>,
    pub d: Option<Proc>,
    pub log: Option<Proc>,
    tap: Option<Tap>,
    syncs: SocketBus,
    pub dir: PathBuf,
    pub cfg: PathBuf,
    /// The last cycle number seen on the wire.
    pub seen: u64,
}

/// What `finctl reset` did.
pub struct Reset {
    /// The cycle it names (healthy from), or the cycle the harness saw after a refusal.
    pub cycle: u64,
    /// Every link healthy after it.
    pub healthy: bool,
    /// What finctl said.
    pub said: String,
}

/// What a run left.
pub struct Outcome {
    /// The daemons' cycles on the wire, one map per daemon process.
    pub wire: Vec<WireRun>,
    /// The published states, by cycle (the last daemon's).
    pub log: std::collections::BTreeMap<u64, LogCycle>,
    /// Cycles the (last) daemon ran, by its stop line; `None` when it did not stop cleanly.
    pub cycles: Option<u64>,
    /// Every line the daemon(s) printed.
    pub daemon_lines: Vec<String>,
    /// finlog's stop line.
    pub finlog: String,
}

impl Rig {
    /// Start a run named `name`: the emulator with `emu_args`, finlog into `log_dir` (the
    /// run's own directory when `None`), then the daemon, once READY.
    pub fn start(name: &str, emu_args: &[&str], log_dir: Option<&Path>) -> Self {
        let root = work_dir().join(name);
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let dir = log_dir.map_or_else(|| root.join("log"), Path::to_path_buf);
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = root.join("finforced.toml");
        std::fs::write(&cfg, still()).unwrap();
        let mut a = vec!["--lockstep"];
        a.extend_from_slice(emu_args);
        let emu = Proc::emu(&a);
        let tap = Tap::start();
        let syncs = SocketBus::open(IFACE, &[codec::id::SYNC]).unwrap();
        let log = Proc::spawn(
            FINLOG,
            &["--out", dir.to_str().unwrap(), "--rotate-mb", "1"],
            "subscribed",
        );
        let mut rig = Self {
            emu: Some(emu),
            d: None,
            log: Some(log),
            tap: Some(tap),
            syncs,
            dir,
            cfg,
            seen: 0,
        };
        rig.start_daemon();
        rig
    }

    /// Start (or restart) the daemon; once READY.
    pub fn start_daemon(&mut self) -> Duration {
        let t0 = Instant::now();
        let d = Proc::spawn(
            FINFORCED,
            &[
                "--config",
                self.cfg.to_str().unwrap(),
                "--iface",
                IFACE,
                "--lockstep",
            ],
            "running on",
        );
        d.expect_line("READY");
        self.d = Some(d);
        t0.elapsed()
    }

    pub fn daemon(&self) -> &Proc {
        self.d.as_ref().expect("daemon running")
    }

    /// Wait for a SYNC of cycle `at` or later (16-bit cycle numbers: runs stay below 65536).
    /// Bounded by progress: panics when no SYNC at all came for [`WAIT`] (a lock-step cycle
    /// with a frame missing waits out the daemon's 5 s bound on a dead bus).
    pub fn at(&mut self, at: u64) -> u64 {
        let mut end = Instant::now() + WAIT;
        loop {
            assert!(
                Instant::now() < end,
                "no SYNC for {WAIT:?}, waiting for cycle {at}"
            );
            let ev = match self.syncs.recv(Instant::now() + Duration::from_millis(200)) {
                Ok(ev) => ev,
                Err(_) => {
                    // the interface went away under the socket (bus-down scenarios)
                    std::thread::sleep(Duration::from_millis(100));
                    if let Ok(s) = SocketBus::open(IFACE, &[codec::id::SYNC]) {
                        self.syncs = s;
                    }
                    continue;
                }
            };
            if let Some(RxEvent::Frame(f)) = ev {
                if let Ok(Rx {
                    msg: Msg::Sync(s), ..
                }) = decode(&f.frame)
                {
                    self.seen = u64::from(s.cycle);
                    end = Instant::now() + WAIT;
                    if self.seen >= at {
                        return self.seen;
                    }
                }
            }
        }
    }

    /// A fresh SYNC socket: nothing queued from before (a restarted daemon, a bus that was down).
    pub fn reopen_syncs(&mut self) {
        self.syncs = SocketBus::open(IFACE, &[codec::id::SYNC]).unwrap();
        self.seen = 0;
    }

    /// A command through `finforce/command`, as finctl sends it; the daemon's reply.
    pub fn command(&self, cmd: &Command) -> CommandReply {
        let c = CommandClient::open("faults").expect("command client");
        c.call(cmd, Duration::from_secs(10)).expect("reply")
    }

    /// `finctl reset` (every link), as the operator types it; with `retry`, again every
    /// 100 ms (up to [`WAIT`]) while it says a link is still in fault (an input not back yet).
    pub fn reset(&mut self, retry: bool) -> Reset {
        let end = Instant::now() + WAIT;
        loop {
            let o = std::process::Command::new(FINCTL)
                .arg("reset")
                .output()
                .expect("finctl");
            let out = String::from_utf8_lossy(&o.stdout).trim().to_string();
            let err = String::from_utf8_lossy(&o.stderr).trim().to_string();
            // "reset at cycle N: the links are healthy"
            let cycle = out
                .strip_prefix("reset at cycle ")
                .and_then(|t| t.split(':').next())
                .and_then(|n| n.parse().ok());
            if let (true, Some(cycle)) = (o.status.success(), cycle) {
                return Reset {
                    cycle,
                    healthy: true,
                    said: crate::clean(&out),
                };
            }
            if !retry || Instant::now() >= end {
                self.at(self.seen + 1);
                return Reset {
                    cycle: self.seen,
                    healthy: false,
                    said: crate::clean(&err),
                };
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Stop everything: the daemon with SIGTERM (when still running), then finlog and the
    /// emulator; read the tap and the logs.
    pub fn finish(mut self) -> Outcome {
        let mut lines = vec![];
        let mut cycles = None;
        if let Some(d) = self.d.take() {
            d.signal(libc::SIGTERM);
            let l = d.expect_line("stopped after");
            cycles = l
                .split("stopped after ")
                .nth(1)
                .and_then(|t| t.split(' ').next())
                .and_then(|t| t.parse().ok());
            lines = d.history();
            let _ = d.wait();
        }
        let finlog = match self.log.take() {
            Some(log) => {
                log.signal(libc::SIGTERM);
                let l = crate::clean(&log.expect_line("stopped:"));
                let _ = log.wait();
                l
            }
            None => String::new(),
        };
        if let Some(emu) = self.emu.take() {
            emu.stop();
        }
        let frames = self.tap.take().unwrap().finish();
        let wire = record::wire(&frames);
        // the raw record beside the log, for anyone checking a row
        if let Some(root) = self.cfg.parent() {
            let _ = std::fs::write(root.join("wire.txt"), record::dump(&wire));
        }
        Outcome {
            wire,
            log: record::log(&self.dir),
            cycles,
            daemon_lines: lines,
            finlog,
        }
    }
}

impl Outcome {
    /// The last daemon's run on the wire.
    pub fn last_run(&self) -> &WireRun {
        self.wire.last().expect("a SYNC on the wire")
    }

    /// Cycles of the last daemon's run missing from the log, from the first logged one.
    pub fn log_lost(&self) -> u64 {
        let first = self.log.keys().next().copied().unwrap_or(0);
        record::lost(&self.log, first, self.cycles.unwrap_or(first))
    }

    /// finlog's own count of missed cycles, from its stop line.
    pub fn finlog_missed(&self) -> Option<u64> {
        let i = self.finlog.find(" missed")?;
        self.finlog[..i].rsplit(' ').next()?.parse().ok()
    }

    /// The first daemon line containing `what`.
    pub fn line(&self, what: &str) -> Option<String> {
        self.daemon_lines
            .iter()
            .find(|l| l.contains(what))
            .map(|l| crate::clean(l))
    }
}
