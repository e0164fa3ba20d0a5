//! The vehicle's zenoh bridge (`finctl bridge`): a zenoh router that publishes the daemon's
//! state (decimated, [`crate::logger::foxglove::Decimator`]), a heartbeat and a liveliness token under
//! `finforce/<vehicle>/`, and answers remote commands by forwarding them unchanged to the
//! daemon's `finforce/command` service. Remote commands are off unless enabled, and enabling
//! them needs zenoh's user/password authentication; the e-stop is always forwarded.
//!
//! Constraints: a process of its own, as the service user; it holds the relay's `finforce/view`
//! open (so it follows a daemon restart) and never touches the control thread.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Queryable};
use zenoh::Wait;

use super::{
    bridge_config, encode_state, key, zerr, BridgeLinks, Heartbeat, RemoteError, RemoteReply,
    TlsFiles, TIMEOUT_PARAMETER,
};
use crate::ipc::command_service::{CommandRequest, KeptClient};
use crate::ipc::{Feed, StateSubscriber};
use crate::logger::foxglove::Decimator;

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
    /// TLS: the bridge's certificate and key, and the CA of its clients and linked routers.
    pub tls: TlsFiles,
    /// The user and password this bridge presents on its `connect` links.
    pub link_credentials: Option<(String, String)>,
    /// The linked routers that relay other vehicles' keys (a fleet): the user names they log
    /// in with, or their certificates' common names.
    pub fleet: Vec<String>,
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
        for o in &self.operators {
            super::acl::check_operator(o)?;
        }
        if let Some(f) = self.fleet.iter().find(|f| self.operators.contains(f)) {
            return cred(&format!(
                "--fleet {f}: also an operator; a router that logs in with an operator's name \
                 makes every client behind it an operator: give the fleet router a user of \
                 its own"
            ));
        }
        if let Some(f) = self.fleet.iter().find(|f| f.is_empty() || f.contains(',')) {
            return cred(&format!("--fleet {f:?}: not a user or certificate name"));
        }
        if !self.fleet.is_empty() && self.users.is_none() && self.connect.is_empty() {
            return cred(
                "--fleet is for linked routers: --users (the logins of routers that link in) \
                 or --connect (routers this bridge links to)",
            );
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

/// Run until `stop`; `say` gets one line per event worth a log line. The state and the
/// heartbeat go out from this thread; commands and e-stops are answered on a thread each, so
/// that neither a slow command nor a forwarded state can delay an e-stop.
pub fn run(
    o: &BridgeOptions,
    stop: &AtomicBool,
    say: &mut dyn FnMut(&str),
) -> Result<BridgeStats, RemoteError> {
    o.validate()?;
    let session = open_router(o)?;
    let keys = declare_keys(&session, &o.vehicle)?;
    let me = format!("finctl-bridge-{}", std::process::id());
    let sub = StateSubscriber::open_or_create(&me, Feed::View).map_err(|e| RemoteError::Zenoh {
        what: "subscribe to finforce/view".into(),
        why: e.to_string(),
    })?;
    say(&announcement(o, &bound(&session)));
    std::thread::scope(|scope| {
        let spawn = |queryable, kind: Kind| {
            let name = format!("{me}-{}", kind.name());
            scope.spawn(move || serve(queryable, kind, o, stop, &name))
        };
        let estop_thread = spawn(&keys.estops, Kind::EStop);
        let command_thread = spawn(&keys.commands, Kind::Command);
        let forwarded = forward(o, &session, &sub, &keys.state, &keys.beat, stop);
        // the answering threads end with `stop`, or with this one's failure
        stop.store(true, Ordering::Relaxed);
        let mut st = BridgeStats::default();
        for t in [estop_thread, command_thread] {
            let (answered, refused) = t.join().expect("an answering thread never panics");
            st.answered += answered;
            st.refused += refused;
        }
        st.forwarded = forwarded?;
        Ok(st)
    })
}

/// Open the vehicle's zenoh router as `o` configures it (listen, links, users, TLS, fleet).
fn open_router(o: &BridgeOptions) -> Result<zenoh::Session, RemoteError> {
    let links = BridgeLinks {
        listen: &o.listen,
        connect: &o.connect,
        users: o.users.as_deref().map(|f| (f, o.operators.as_slice())),
        tls: o.tls.clone(),
        link_credentials: o
            .link_credentials
            .as_ref()
            .map(|(u, p)| (u.as_str(), p.as_str())),
        fleet: &o.fleet,
    };
    let config = bridge_config(&o.vehicle, &links)?;
    zenoh::open(config)
        .wait()
        .map_err(zerr(format!("zenoh router on {}", o.listen.join(", "))))
}

/// What the bridge declares under `finforce/<vehicle>/`. The fields are in the order they are
/// dropped (undeclared): the reverse of the order [`declare_keys`] declares them in.
struct Keys {
    /// The bridge's liveliness token.
    _alive: zenoh::liveliness::LivelinessToken,
    /// The e-stop queryable.
    estops: Queryable<FifoChannelHandler<Query>>,
    /// The command queryable (`command/*`).
    commands: Queryable<FifoChannelHandler<Query>>,
    /// The heartbeat publisher.
    beat: zenoh::pubsub::Publisher<'static>,
    /// The state publisher.
    state: zenoh::pubsub::Publisher<'static>,
}

/// Declare vehicle `v`'s publishers, queryables and liveliness token on `session`.
fn declare_keys(session: &zenoh::Session, v: &str) -> Result<Keys, RemoteError> {
    let state = session
        .declare_publisher(key(v, "state"))
        .wait()
        .map_err(zerr("declare the state publisher"))?;
    let beat = session
        .declare_publisher(key(v, "heartbeat"))
        .wait()
        .map_err(zerr("declare the heartbeat publisher"))?;
    // complete: this bridge alone holds the whole answer for its keys. Each operator
    // queries its own key (`acl`), so the key names who sent a command.
    let commands = session
        .declare_queryable(key(v, "command/*"))
        .complete(true)
        .wait()
        .map_err(zerr("declare the command queryable"))?;
    let estops = session
        .declare_queryable(key(v, "estop"))
        .complete(true)
        .wait()
        .map_err(zerr("declare the e-stop queryable"))?;
    let _alive = session
        .liveliness()
        .declare_token(key(v, "alive"))
        .wait()
        .map_err(zerr("declare the liveliness token"))?;
    Ok(Keys {
        _alive,
        estops,
        commands,
        beat,
        state,
    })
}

/// Where the session listens, as bound (a `:0` port resolved to the one it got).
fn bound(session: &zenoh::Session) -> Vec<String> {
    session
        .info()
        .locators()
        .wait()
        .iter()
        .map(ToString::to_string)
        .collect()
}

/// The bridge's first log line: the vehicle, where it listens (as bound, when that differs
/// from what was asked, such as a `:0` port), the rate, who may command.
fn announcement(o: &BridgeOptions, bound: &[String]) -> String {
    let asked = o.listen.join(", ");
    let at = bound.join(", ");
    let on = if bound.is_empty() || at == asked {
        asked
    } else {
        format!("{asked} (bound: {at})")
    };
    format!(
        "bridge for vehicle {} on {on}: state at {} Hz, remote commands {}",
        o.vehicle,
        o.hz,
        if o.commands {
            format!("on for {}", o.operators.join(", "))
        } else {
            "off (the e-stop always)".into()
        }
    )
}

/// Forward decimated states and publish the heartbeat until `stop`: the count forwarded.
fn forward(
    o: &BridgeOptions,
    session: &zenoh::Session,
    sub: &StateSubscriber,
    state: &zenoh::pubsub::Publisher<'_>,
    beat: &zenoh::pubsub::Publisher<'_>,
    stop: &AtomicBool,
) -> Result<u64, RemoteError> {
    let mut dec = Decimator::new(o.hz).expect("validated");
    let mut forwarded = 0;
    let (mut last_cycle, mut last_seen) = (None::<u64>, None::<Instant>);
    let mut next_beat = Instant::now();
    let bridge = session.zid().to_string();
    while !stop.load(Ordering::Relaxed) {
        if let Some(s) = sub.wait(Duration::from_millis(10)).unwrap_or(None) {
            last_cycle = Some(s.cycle);
            last_seen = Some(Instant::now());
            if dec.take(s.cycle, s.period_s) {
                state
                    .put(encode_state(&s))
                    .wait()
                    .map_err(zerr("publish a state"))?;
                forwarded += 1;
            }
        }
        if Instant::now() >= next_beat {
            next_beat += Duration::from_secs(1);
            let h = Heartbeat {
                vehicle: o.vehicle.clone(),
                daemon_running: last_seen.is_some_and(|t| t.elapsed() < Duration::from_secs(1)),
                last_cycle,
                forwarded,
                hz: o.hz,
                commands: o.commands,
                bridge: bridge.clone(),
            };
            beat.put(serde_json::to_vec(&h).expect("a heartbeat serialises"))
                .wait()
                .map_err(zerr("publish the heartbeat"))?;
        }
    }
    Ok(forwarded)
}

/// Which queryable a thread answers.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Command,
    EStop,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Command => "command",
            Kind::EStop => "estop",
        }
    }
}

/// Answer one queryable's requests until `stop`, with a daemon client of this thread's own
/// (an iceoryx2 port stays on the thread that made it): the counts answered and refused.
fn serve(
    queryable: &Queryable<FifoChannelHandler<Query>>,
    kind: Kind,
    o: &BridgeOptions,
    stop: &AtomicBool,
    me: &str,
) -> (u64, u64) {
    let mut daemon = KeptClient::new(me);
    let (mut answered, mut refused) = (0, 0);
    while !stop.load(Ordering::Relaxed) {
        if let Ok(Some(query)) = queryable.recv_timeout(Duration::from_millis(50)) {
            let reply = answer(&query, kind, o, &mut daemon);
            if !reply.accepted && !reply.unreachable && reply.generation == 0 && reply.cycle == 0 {
                refused += 1;
            }
            answered += 1;
            let body = serde_json::to_vec(&reply).expect("a reply serialises");
            let _ = query.reply(query.key_expr().clone(), body).wait();
        }
    }
    (answered, refused)
}

fn refuse(reason: String) -> RemoteReply {
    RemoteReply {
        reason,
        ..RemoteReply::default()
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

/// The request in a query's payload. On the e-stop key, any JSON object of the e-stop's kind
/// is the e-stop, whatever its version or other fields (a remote finctl of another release
/// still stops the tail).
fn request_of(bytes: &[u8], estop_key: bool) -> Result<CommandRequest, String> {
    match serde_json::from_slice::<CommandRequest>(bytes) {
        Ok(r) => Ok(r),
        Err(e) => {
            let kind = serde_json::from_slice::<serde_json::Value>(bytes)
                .ok()
                .and_then(|v| v.get("kind")?.as_u64());
            let estop = CommandRequest::encode(&crate::daemon::command::Command::EStop);
            if estop_key && kind == Some(u64::from(estop.kind)) {
                Ok(estop)
            } else {
                Err(e.to_string())
            }
        }
    }
}

/// The longest an e-stop waits for the daemon's answer, whatever the client asks: the
/// request is delivered at once, and the wait only confirms it.
pub const ESTOP_WAIT_MAX: Duration = Duration::from_secs(5);

/// Answer one request: refused by the bridge, or the daemon's own answer. Only a query of
/// exactly this bridge's own key is forwarded (a wider selector that reached it is refused).
fn answer(q: &Query, kind: Kind, o: &BridgeOptions, daemon: &mut KeptClient) -> RemoteReply {
    let got = q.key_expr().as_str();
    let operator = o
        .operators
        .iter()
        .find(|u| got == super::acl::command_key(&o.vehicle, u));
    let own = match kind {
        Kind::EStop => got == key(&o.vehicle, "estop"),
        // with commands off, said so below
        Kind::Command => operator.is_some() || !o.commands,
    };
    if !own {
        return refuse(format!(
            "{got} is not {}: this bridge answers only its own keys, exactly",
            match kind {
                Kind::EStop => key(&o.vehicle, "estop"),
                Kind::Command => super::acl::command_key(&o.vehicle, "OPERATOR"),
            }
        ));
    }
    let estop_key = kind == Kind::EStop;
    let req = q
        .payload()
        .map(|p| p.to_bytes())
        .ok_or_else(|| "no payload".to_string())
        .and_then(|b| request_of(&b, estop_key));
    let wait = daemon_timeout(q.parameters().get(TIMEOUT_PARAMETER));
    match req {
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
        Ok(mut r) => {
            let wait = if estop_key {
                wait.min(ESTOP_WAIT_MAX)
            } else {
                wait
            };
            // the daemon's audit names the operator; an e-stop names nobody (anyone's goes)
            r.set_origin(operator.map_or("", String::as_str));
            match daemon.call(&r, wait) {
                Ok(reply) => RemoteReply::from(&reply),
                // no daemon to ask: nothing was decided (any other failure, a late answer or
                // a lost reply, may come after the daemon took it: a refusal with the reason)
                Err(e @ (crate::ipc::IpcError::NoDaemon | crate::ipc::IpcError::OtherUser)) => {
                    RemoteReply {
                        reason: e.to_string(),
                        unreachable: true,
                        ..RemoteReply::default()
                    }
                }
                Err(e) => refuse(format!("vehicle {}: {e}", o.vehicle)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_that_cannot_be_are_refused_by_name() {
        let ok = BridgeOptions {
            vehicle: "tuna".into(),
            listen: vec![super::super::DEFAULT_LISTEN.into()],
            connect: vec![],
            hz: 50.0,
            commands: true,
            users: Some("users".into()),
            operators: vec!["op".into()],
            tls: TlsFiles::default(),
            link_credentials: None,
            fleet: vec!["salmon".into()],
        };
        assert!(ok.validate().is_ok());
        let refused = |f: &dyn Fn(&mut BridgeOptions), says: &str| {
            let mut o = ok.clone();
            f(&mut o);
            let e = o.validate().unwrap_err().to_string();
            assert!(e.contains(says), "{says}: {e}");
        };
        refused(&|o| o.users = None, "--commands needs zenoh authentication");
        refused(&|o| o.operators.clear(), "--commands needs --operators");
        refused(&|o| o.commands = false, "--operators is for --commands");
        refused(&|o| o.operators = vec!["a/b".into()], "--operators \"a/b\"");
        refused(
            &|o| o.fleet = vec!["op".into()],
            "--fleet op: also an operator",
        );
        refused(
            &|o| {
                (o.commands, o.operators, o.users) = (false, vec![], None);
            },
            "--fleet is for linked routers",
        );
    }

    #[test]
    fn an_e_stop_of_any_shape_is_an_e_stop_on_its_key_only() {
        let estop = CommandRequest::encode(&crate::daemon::command::Command::EStop);
        for odd in [
            r#"{"kind": 3}"#,
            r#"{"version": 99, "kind": 3, "values": "?"}"#,
        ] {
            assert_eq!(request_of(odd.as_bytes(), true), Ok(estop), "{odd}");
            assert!(request_of(odd.as_bytes(), false).is_err(), "{odd}");
        }
        for junk in [&b"{\"kind\": 1}"[..], b"[3]", b"\xff", b""] {
            assert!(request_of(junk, true).is_err());
        }
        let whole = serde_json::to_vec(&estop).unwrap();
        assert_eq!(request_of(&whole, false), Ok(estop));
    }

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
