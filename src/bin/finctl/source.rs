//! Where finctl's states come from and its commands go: the daemon on this machine
//! (iceoryx2: the relay's `finforce/view`, `finforce/command`), or a vehicle's bridge over zenoh
//! (`--remote ENDPOINT --vehicle NAME`, `finforce::remote`). Every subcommand reads and
//! commands through here, so a remote finctl works exactly as a local one.

use std::sync::OnceLock;
use std::time::Duration;

use anyhow::Result;
use finforce::daemon::command::Command;
use finforce::ipc::command_service::{CommandClient, CommandReply, CommandRequest, KeptClient};
use finforce::ipc::IpcError;
use finforce::ipc::{CycleState, Feed, StateSubscriber};
use finforce::remote::client::{Link, Remote, RemoteOptions};

/// A vehicle over zenoh.
pub struct RemoteTarget {
    /// How to reach it.
    pub opts: RemoteOptions,
    /// Its name.
    pub vehicle: String,
}

static TARGET: OnceLock<Option<RemoteTarget>> = OnceLock::new();

/// Set once, at start: local (`None`) or remote.
pub fn set_target(t: Option<RemoteTarget>) {
    let _ = TARGET.set(t);
}

/// The remote target, if finctl runs with `--remote`.
pub fn remote() -> Option<&'static RemoteTarget> {
    TARGET.get().and_then(Option::as_ref)
}

/// A stream of states.
pub enum Source {
    /// This machine's daemon.
    Local(Box<StateSubscriber>),
    /// A vehicle's bridge.
    Remote(Box<Remote>),
}

impl Source {
    /// Open the configured source (`me`: this process's iceoryx2 node name).
    pub fn open(me: &str) -> Result<Self> {
        Ok(match remote() {
            None => Source::Local(Box::new(StateSubscriber::open(me, Feed::View)?)),
            Some(t) => Source::Remote(Box::new(Remote::open(&t.opts, &t.vehicle)?)),
        })
    }

    /// The next state within `timeout`.
    pub fn wait(&self, timeout: Duration) -> Result<Option<CycleState>> {
        Ok(match self {
            Source::Local(s) => s.wait(timeout)?,
            Source::Remote(r) => r.wait(timeout)?,
        })
    }

    /// The next queued state.
    pub fn next(&self) -> Result<Option<CycleState>> {
        Ok(match self {
            Source::Local(s) => s.next()?,
            Source::Remote(r) => r.next()?,
        })
    }

    /// A remote link that is lost, in words (`None` when local or up).
    pub fn link_lost(&self) -> Option<String> {
        match self {
            Source::Remote(r) => match r.link() {
                Link::Lost(t) => Some(format!(
                    "LINK LOST to vehicle {}: its bridge is gone ({:.1} s ago); the last state \
                     shown is old, the vehicle runs on",
                    r.vehicle(),
                    t.elapsed().as_secs_f64()
                )),
                Link::Up => None,
            },
            Source::Local(_) => None,
        }
    }

    /// Why nothing comes, for an error message.
    pub fn silent(&self, seconds: f64) -> String {
        if let Some(l) = self.link_lost() {
            return l;
        }
        match self {
            Source::Local(_) => {
                format!("finforced publishes nothing (stopped, or stuck): no sample in {seconds} s")
            }
            Source::Remote(r) => format!(
                "vehicle {}: its bridge is up but forwards nothing in {seconds} s ({})",
                r.vehicle(),
                match r.heartbeat() {
                    Some(h) if !h.daemon_running => "finforced is not running there".to_string(),
                    Some(h) => format!("last cycle {:?}", h.last_cycle),
                    None => "no heartbeat yet".into(),
                }
            ),
        }
    }
}

/// Commands from a process that stays (`finctl attach`): the local client is opened once and
/// kept, the remote view's own session carries them, so that an e-stop key costs no new
/// connection.
pub struct Commander {
    local: KeptClient,
}

impl Commander {
    /// Open the local client now, when there is a daemon.
    pub fn new(me: &str) -> Self {
        Self {
            local: KeptClient::new(me),
        }
    }

    /// Send one command (through `source`'s own session when remote); its reply.
    pub fn call(
        &mut self,
        source: &Source,
        c: &Command,
        timeout: Duration,
    ) -> Result<CommandReply> {
        let req = CommandRequest::encode(c);
        Ok(match source {
            Source::Local(_) => self.local.call(&req, timeout)?,
            Source::Remote(r) => CommandReply::from(&r.call(&req, timeout)?),
        })
    }
}

/// How an e-stop reached the daemon.
pub enum EStopSent {
    /// By `finforce/command`: the daemon's answer.
    Command(Box<CommandReply>),
    /// By SIGUSR1, because `finforce/command` could not be reached (why, and the pids).
    Signal(String, Vec<i32>),
}

/// The e-stop, sent before anything else is opened: by `finforce/command`, and where that
/// cannot be reached (every client slot taken, the service gone, iceoryx2 refusing a port),
/// by SIGUSR1 to every finforced this user may signal. A daemon that got the request but
/// answers late is not signalled again: the error says so.
pub fn send_estop(me: &str, timeout: Duration) -> Result<EStopSent> {
    if let Some(t) = remote() {
        let r = call(me, &Command::EStop, timeout).map_err(|e| {
            anyhow::anyhow!(
                "E-STOP NOT DELIVERED to vehicle {}: {}: stop the hydraulics another way",
                t.vehicle,
                finforce::console::message(e.as_ref())
            )
        })?;
        return Ok(EStopSent::Command(Box::new(r)));
    }
    let why = match CommandClient::open(me).map(|c| c.call(&Command::EStop, timeout)) {
        Ok(Ok(r)) => return Ok(EStopSent::Command(Box::new(r))),
        Ok(Err(e @ IpcError::Timeout { .. })) => return Err(e.into()),
        Ok(Err(e)) | Err(e) => e.to_string(),
    };
    let s = finforce::ipc::estop::signal_estop();
    if s.sent.is_empty() {
        let refused: Vec<String> = s
            .refused
            .iter()
            .map(|(d, e)| format!("pid {} (uid {}): {e}", d.pid, d.uid))
            .collect();
        anyhow::bail!(
            "E-STOP NOT SENT: finforce/command: {why}; and SIGUSR1 reached no finforced ({}): \
             stop the hydraulics another way, or run `sudo finctl estop`",
            if refused.is_empty() {
                "none runs, or none is visible to this user".to_string()
            } else {
                refused.join(", ")
            }
        );
    }
    Ok(EStopSent::Signal(
        why,
        s.sent.iter().map(|d| d.pid).collect(),
    ))
}

/// Send one command to the daemon (through the bridge when remote); its reply.
pub fn call(me: &str, c: &Command, timeout: Duration) -> Result<CommandReply> {
    match remote() {
        None => Ok(CommandClient::open(me)?.call(c, timeout)?),
        Some(t) => {
            let r = Remote::open(&t.opts, &t.vehicle)?;
            let reply = r.call(&CommandRequest::encode(c), timeout)?;
            Ok(CommandReply::from(&reply))
        }
    }
}
