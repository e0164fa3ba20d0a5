//! The vehicle's zenoh bridge (`finctl bridge`): a zenoh router that publishes the daemon's
//! state (decimated, [`crate::ipc::live::Decimator`]), a heartbeat and a liveliness token under
//! `finforce/<vehicle>/`, and answers remote commands by forwarding them unchanged to the
//! daemon's `finforce/command` service. Remote commands are off unless enabled, and enabling
//! them needs zenoh's user/password authentication; the e-stop is always forwarded.
//!
//! Constraints: a process of its own, as the service user; it holds the relay's `finforce/view`
//! open (so it follows a daemon restart) and never touches the control thread.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use zenoh::query::Query;
use zenoh::Wait;

use super::{
    bridge_config, encode_state, key, zerr, Heartbeat, RemoteError, RemoteReply, TIMEOUT_PARAMETER,
};
use crate::ipc::command::{CommandClient, CommandReply, CommandRequest};
use crate::ipc::live::Decimator;
use crate::ipc::IpcError;
use crate::ipc::{Feed, StateSubscriber};

/// What the bridge does.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    /// The vehicle's name (checked).
    pub vehicle: String,
    /// zenoh endpoints to listen on.
    pub listen: Vec<String>,
    /// Other routers to link to (a fleet).
    pub connect: Vec<String>,
    /// The decimated state rate, Hz.
    pub hz: f64,
    /// Whether commands other than the e-stop are forwarded.
    pub commands: bool,
    /// zenoh's user/password dictionary: every client must authenticate.
    pub users: Option<PathBuf>,
    /// The users who may command (the others only watch and e-stop).
    pub operators: Vec<String>,
}

impl BridgeOptions {
    /// Refuse what cannot be: commands without authentication, operators without users.
    pub fn validate(&self) -> Result<(), RemoteError> {
        super::check_vehicle(&self.vehicle)?;
        Decimator::new(self.hz).map_err(|e| RemoteError::Credentials {
            what: e.to_string().replace("--foxglove-hz", "--hz"),
        })?;
        let cred = |what: &str| {
            Err(RemoteError::Credentials {
                what: what.to_string(),
            })
        };
        if self.commands && self.users.is_none() {
            return cred(
                "--commands needs zenoh authentication: --users FILE (user:password lines)",
            );
        }
        if !self.operators.is_empty() && !self.commands {
            return cred("--operators is for --commands");
        }
        if self.commands && self.operators.is_empty() {
            return cred("--commands needs --operators NAME,...: the users who may command");
        }
        Ok(())
    }
}

/// A run's counts.
#[derive(Debug, Clone, Copy, Default)]
pub struct BridgeStats {
    /// States published.
    pub forwarded: u64,
    /// Requests answered (any answer).
    pub answered: u64,
    /// Requests refused by the bridge itself (commands off, malformed, no daemon).
    pub refused: u64,
}

/// Run until `stop`; `say` gets one line per event worth a log line.
pub fn run(
    o: &BridgeOptions,
    stop: &AtomicBool,
    say: &mut dyn FnMut(&str),
) -> Result<BridgeStats, RemoteError> {
    o.validate()?;
    let users = o.users.as_deref().map(|f| (f, o.operators.as_slice()));
    let config = bridge_config(&o.vehicle, &o.listen, &o.connect, users)?;
    let session = zenoh::open(config)
        .wait()
        .map_err(zerr(format!("zenoh router on {}", o.listen.join(", "))))?;
    let v = o.vehicle.as_str();
    let state = session
        .declare_publisher(key(v, "state"))
        .wait()
        .map_err(zerr("declare the state publisher"))?;
    let beat = session
        .declare_publisher(key(v, "heartbeat"))
        .wait()
        .map_err(zerr("declare the heartbeat publisher"))?;
    let commands = session
        .declare_queryable(key(v, "command"))
        .wait()
        .map_err(zerr("declare the command queryable"))?;
    let estops = session
        .declare_queryable(key(v, "estop"))
        .wait()
        .map_err(zerr("declare the e-stop queryable"))?;
    let _alive = session
        .liveliness()
        .declare_token(key(v, "alive"))
        .wait()
        .map_err(zerr("declare the liveliness token"))?;
    let me = format!("finctl-bridge-{}", std::process::id());
    let sub = StateSubscriber::open_or_create(&me, Feed::View).map_err(|e| RemoteError::Zenoh {
        what: "subscribe to finforce/view".into(),
        why: e.to_string(),
    })?;
    say(&format!(
        "bridge for vehicle {v} on {}: state at {} Hz, remote commands {}",
        o.listen.join(", "),
        o.hz,
        if o.commands {
            format!("on for {}", o.operators.join(", "))
        } else {
            "off (the e-stop always)".into()
        }
    ));
    let mut dec = Decimator::new(o.hz).expect("validated");
    let mut st = BridgeStats::default();
    let mut daemon = DaemonLink::new(me.clone());
    let (mut last_cycle, mut last_seen) = (None::<u64>, None::<Instant>);
    let mut next_beat = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if let Some(s) = sub.wait(Duration::from_millis(10)).unwrap_or(None) {
            last_cycle = Some(s.cycle);
            last_seen = Some(Instant::now());
            if dec.take(s.cycle, s.period_s) {
                state
                    .put(encode_state(&s))
                    .wait()
                    .map_err(zerr("publish a state"))?;
                st.forwarded += 1;
            }
        }
        for (q, estop_key) in [(&commands, false), (&estops, true)] {
            while let Ok(Some(query)) = q.try_recv() {
                answer(&query, estop_key, o, &mut daemon, &mut st);
            }
        }
        if Instant::now() >= next_beat {
            next_beat += Duration::from_secs(1);
            let h = Heartbeat {
                vehicle: o.vehicle.clone(),
                daemon_running: last_seen.is_some_and(|t| t.elapsed() < Duration::from_secs(1)),
                last_cycle,
                forwarded: st.forwarded,
                hz: o.hz,
                commands: o.commands,
            };
            beat.put(serde_json::to_vec(&h).expect("a heartbeat serialises"))
                .wait()
                .map_err(zerr("publish the heartbeat"))?;
        }
    }
    Ok(st)
}

fn refuse(reason: String) -> RemoteReply {
    RemoteReply {
        accepted: false,
        generation: 0,
        cycle: 0,
        reason,
    }
}

/// The bridge's client of the daemon's `finforce/command`, opened once and kept: a remote
/// e-stop does not pay for opening an iceoryx2 node and service (hundreds of ms on a loaded
/// computer). Reopened when the daemon restarts.
struct DaemonLink {
    me: String,
    client: Option<CommandClient>,
}

impl DaemonLink {
    fn new(me: String) -> Self {
        // the daemon may not run yet: then the first request opens it
        let client = CommandClient::open(&me).ok();
        Self { me, client }
    }

    /// Forward one request. A kept client that reaches no server (the daemon restarted, and
    /// so nothing was delivered) is replaced once; any failure but a late answer drops it.
    fn call(&mut self, req: &CommandRequest, timeout: Duration) -> Result<CommandReply, IpcError> {
        let end = Instant::now() + timeout;
        let kept = self.client.is_some();
        let r = self.open()?.call_raw(req, timeout);
        let r = match r {
            Err(IpcError::NoDaemon) if kept => {
                self.client = None;
                let left = end.saturating_duration_since(Instant::now());
                self.open()?
                    .call_raw(req, left.max(Duration::from_millis(100)))
            }
            r => r,
        };
        // a late daemon is not the client's fault: it stays
        if matches!(r, Err(ref e) if !matches!(e, IpcError::Timeout { .. })) {
            self.client = None;
        }
        r
    }

    fn open(&mut self) -> Result<&CommandClient, IpcError> {
        if self.client.is_none() {
            self.client = Some(CommandClient::open(&self.me)?);
        }
        Ok(self.client.as_ref().expect("just opened"))
    }
}

/// How long the bridge waits for the daemon's answer: the client's `timeout` selector
/// parameter (its `--timeout`, s), within 0.1-60 s; 2 s from a client that gives none.
pub fn daemon_timeout(parameter: Option<&str>) -> Duration {
    let s = parameter
        .and_then(|p| p.parse::<f64>().ok())
        .filter(|s| s.is_finite())
        .unwrap_or(2.0);
    Duration::from_secs_f64(s.clamp(0.1, 60.0))
}

/// Answer one request: refused by the bridge, or the daemon's own answer.
fn answer(
    q: &Query,
    estop_key: bool,
    o: &BridgeOptions,
    daemon: &mut DaemonLink,
    st: &mut BridgeStats,
) {
    let req: Result<CommandRequest, String> = match q.payload() {
        Some(p) => serde_json::from_slice(&p.to_bytes()).map_err(|e| e.to_string()),
        None => Err("no payload".into()),
    };
    let reply = match req {
        Err(e) => refuse(format!("not a finforce command request: {e}")),
        Ok(r) if estop_key && !r.is_estop() => refuse(format!(
            "only the e-stop goes to {}",
            key(&o.vehicle, "estop")
        )),
        Ok(r) if !estop_key && r.is_estop() => {
            refuse(format!("the e-stop goes to {}", key(&o.vehicle, "estop")))
        }
        Ok(_) if !estop_key && !o.commands => refuse(format!(
            "remote commands are off on vehicle {} (its bridge runs without --commands); \
             the e-stop always works",
            o.vehicle
        )),
        Ok(r) => match daemon.call(&r, daemon_timeout(q.parameters().get(TIMEOUT_PARAMETER))) {
            Ok(reply) => RemoteReply::from(&reply),
            Err(e) => refuse(format!("vehicle {}: {e}", o.vehicle)),
        },
    };
    if !reply.accepted && reply.generation == 0 && reply.cycle == 0 {
        st.refused += 1;
    }
    st.answered += 1;
    let body = serde_json::to_vec(&reply).expect("a reply serialises");
    let _ = q.reply(q.key_expr().clone(), body).wait();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_daemon_wait_is_the_clients_timeout_within_bounds() {
        assert_eq!(daemon_timeout(Some("5")), Duration::from_secs(5));
        assert_eq!(daemon_timeout(Some("0.5")), Duration::from_millis(500));
        // none, unreadable or not finite: the local default
        for p in [None, Some(""), Some("soon"), Some("NaN"), Some("inf")] {
            assert_eq!(daemon_timeout(p), Duration::from_secs(2), "{p:?}");
        }
        // a client cannot hold the bridge's loop for long, nor ask for no wait at all
        assert_eq!(daemon_timeout(Some("3600")), Duration::from_secs(60));
        assert_eq!(daemon_timeout(Some("-1")), Duration::from_millis(100));
        assert_eq!(daemon_timeout(Some("0")), Duration::from_millis(100));
    }
}
