//! Where finctl's states come from and its commands go: the daemon on this machine
//! (iceoryx2: the relay's `finforce/view`, `finforce/command`), or a vehicle's bridge over zenoh
//! (`--remote ENDPOINT --vehicle NAME`, `finforce::remote`). Every subcommand reads and
//! commands through here, so a remote finctl works exactly as a local one.

use std::sync::OnceLock;
use std::time::Duration;

use anyhow::Result;
use finforce::daemon::command::Command;
use finforce::ipc::command::{CommandClient, CommandReply, CommandRequest};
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
