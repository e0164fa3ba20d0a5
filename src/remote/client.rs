//! A remote finctl's side (`finctl --remote ENDPOINT --vehicle V ...`): a zenoh client that
//! receives vehicle `V`'s states and heartbeat, follows its bridge's liveliness token (so a
//! lost link shows as such, not as a silent daemon), lists the vehicles its router reaches,
//! and sends commands and the e-stop to the bridge's queryables.
//!
//! Constraints: an operator's process on another machine; nothing here reaches the vehicle
//! but through its bridge.

use std::cell::RefCell;
use std::time::{Duration, Instant};

use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::query::{QueryTarget, Reply};
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use super::{
    check_vehicle, client_config, decode_state, is_key, key, vehicle_of, zerr, Heartbeat,
    RemoteError, RemoteReply, TlsFiles, ALIVE_ALL, BRIDGE_MARGIN, TIMEOUT_PARAMETER,
};
use crate::contract::CycleState;
use crate::ipc::command_service::CommandRequest;

/// How to reach the vehicles.
#[derive(Debug, Clone)]
pub struct RemoteOptions {
    /// The zenoh endpoint (a vehicle's bridge, or a router linked to several).
    pub endpoint: String,
    /// zenoh user and password, when the bridge asks for them.
    pub credentials: Option<(String, String)>,
    /// TLS for a `tls/` endpoint: the CA of the bridge's certificate; a client certificate
    /// and key where the bridge asks for one.
    pub tls: TlsFiles,
    /// The longest wait for the session to open (the command's own timeout).
    pub open_timeout: Duration,
}

/// The link to the vehicle's bridge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Link {
    /// The bridge's token is there.
    Up,
    /// The token went (the bridge died, or the network between): since when.
    Lost(Instant),
}

/// Open a session on `o.endpoint`.
pub fn open_session(o: &RemoteOptions) -> Result<Session, RemoteError> {
    let cred = o
        .credentials
        .as_ref()
        .map(|(u, p)| (u.as_str(), p.as_str()));
    let mut config = client_config(&o.endpoint, cred, &o.tls)?;
    crate::remote::config::set_open_timeout(&mut config, o.open_timeout)?;
    zenoh::open(config).wait().map_err(|e| RemoteError::Zenoh {
        what: format!(
            "cannot reach {} within {:.1} s ({})",
            o.endpoint,
            o.open_timeout.as_secs_f64(),
            unreachable_because(o.credentials.as_ref())
        ),
        why: crate::remote::zenoh_why(&e),
    })
}

/// What may have kept a session from opening, for the credentials given.
fn unreachable_because(credentials: Option<&(String, String)>) -> String {
    match credentials {
        None => "no bridge there, or it refused this client: a bridge with --users needs \
                 --user and its password"
            .into(),
        Some((u, p)) if p.trim() != p => format!(
            "no bridge there, or it refused user {u}: the password starts or ends with \
             spaces, which the bridge's users file may not have"
        ),
        Some((u, _)) => format!(
            "no bridge there, or it refused user {u}: check the password (and for tls/ the \
             certificates), or the bridge runs without --users and takes no --user"
        ),
    }
}

/// The vehicles whose bridge is reachable, with their last heartbeat when one comes within
/// `timeout`.
pub fn list(
    o: &RemoteOptions,
    timeout: Duration,
) -> Result<Vec<(String, Option<Heartbeat>)>, RemoteError> {
    let session = open_session(o)?;
    let replies = session
        .liveliness()
        .get(ALIVE_ALL)
        .timeout(timeout)
        .wait()
        .map_err(zerr("list the vehicles"))?;
    let mut names = vec![];
    while let Ok(r) = replies.recv() {
        if let Ok(s) = r.result() {
            if let Some(v) = vehicle_of(s.key_expr().as_str()) {
                names.push(v.to_string());
            }
        }
    }
    names.sort();
    names.dedup();
    let beats = session
        .declare_subscriber("finforce/*/heartbeat")
        .wait()
        .map_err(zerr("subscribe to the heartbeats"))?;
    let mut out: Vec<(String, Option<Heartbeat>)> = names.into_iter().map(|n| (n, None)).collect();
    let end = Instant::now() + timeout.max(Duration::from_millis(1500));
    while out.iter().any(|(_, h)| h.is_none()) && Instant::now() < end {
        let left = end.saturating_duration_since(Instant::now());
        if let Ok(Some(s)) = beats.recv_timeout(left) {
            if let Some(h) =
                heartbeat_of(&s).filter(|h| vehicle_of(s.key_expr().as_str()) == Some(&h.vehicle))
            {
                if let Some(e) = out.iter_mut().find(|(n, _)| *n == h.vehicle) {
                    e.1 = Some(h);
                }
            }
        }
    }
    Ok(out)
}

/// A heartbeat sample's content, when it is one.
fn heartbeat_of(s: &Sample) -> Option<Heartbeat> {
    serde_json::from_slice(&s.payload().to_bytes()).ok()
}

/// One vehicle, watched.
pub struct Remote {
    session: Session,
    vehicle: String,
    state: Subscriber<FifoChannelHandler<Sample>>,
    alive: Subscriber<FifoChannelHandler<Sample>>,
    beat: Subscriber<FifoChannelHandler<Sample>>,
    link: RefCell<Link>,
    heartbeat: RefCell<Option<Heartbeat>>,
    /// The zenoh user this session authenticated as: its commands go to its own key.
    user: Option<String>,
}

impl Remote {
    /// Attach to vehicle `vehicle` through `o`: its bridge must be there.
    pub fn open(o: &RemoteOptions, vehicle: &str) -> Result<Self, RemoteError> {
        let v = check_vehicle(vehicle)?.to_string();
        let session = open_session(o)?;
        let replies = session
            .liveliness()
            .get(key(&v, "alive"))
            .timeout(Duration::from_secs(3))
            .wait()
            .map_err(zerr("look for the vehicle"))?;
        // only the token of exactly this vehicle's key is its bridge's (a remote may declare
        // one under finforce/*/alive, never under the vehicle's own keys)
        let mut up = false;
        while let Ok(r) = replies.recv() {
            up |= r
                .result()
                .is_ok_and(|s| is_key(s.key_expr().as_str(), &v, "alive"));
        }
        let state = session
            .declare_subscriber(key(&v, "state"))
            .wait()
            .map_err(zerr("subscribe to the state"))?;
        let beat = session
            .declare_subscriber(key(&v, "heartbeat"))
            .wait()
            .map_err(zerr("subscribe to the heartbeat"))?;
        let alive = session
            .liveliness()
            .declare_subscriber(key(&v, "alive"))
            .history(true)
            .wait()
            .map_err(zerr("follow the bridge's liveliness"))?;
        if !up {
            return Err(RemoteError::Zenoh {
                what: format!("vehicle {v}"),
                why: format!(
                    "no bridge of that name reachable through {} (finctl --remote {} list)",
                    o.endpoint, o.endpoint
                ),
            });
        }
        Ok(Self {
            session,
            vehicle: v,
            state,
            alive,
            beat,
            link: RefCell::new(Link::Up),
            heartbeat: RefCell::new(None),
            user: o.credentials.as_ref().map(|(u, _)| u.trim().to_string()),
        })
    }

    /// The vehicle's name.
    pub fn vehicle(&self) -> &str {
        &self.vehicle
    }

    /// Follow the liveliness token and the heartbeat.
    fn poll_link(&self) {
        let own = |s: &Sample, what: &str| is_key(s.key_expr().as_str(), &self.vehicle, what);
        while let Ok(Some(s)) = self.alive.try_recv() {
            if !own(&s, "alive") {
                continue;
            }
            *self.link.borrow_mut() = match s.kind() {
                SampleKind::Put => Link::Up,
                SampleKind::Delete => Link::Lost(Instant::now()),
            };
        }
        while let Ok(Some(s)) = self.beat.try_recv() {
            if let Some(h) =
                heartbeat_of(&s).filter(|h| own(&s, "heartbeat") && h.vehicle == self.vehicle)
            {
                *self.heartbeat.borrow_mut() = Some(h);
            }
        }
    }

    /// The link now.
    pub fn link(&self) -> Link {
        self.poll_link();
        *self.link.borrow()
    }

    /// The last heartbeat.
    pub fn heartbeat(&self) -> Option<Heartbeat> {
        self.poll_link();
        self.heartbeat.borrow().clone()
    }

    /// The next state, if one is queued.
    pub fn next(&self) -> Result<Option<CycleState>, RemoteError> {
        self.poll_link();
        while let Ok(Some(s)) = self.state.try_recv() {
            if is_key(s.key_expr().as_str(), &self.vehicle, "state") {
                return decode_state(&self.vehicle, &s.payload().to_bytes()).map(Some);
            }
        }
        Ok(None)
    }

    /// The next state within `timeout`.
    pub fn wait(&self, timeout: Duration) -> Result<Option<CycleState>, RemoteError> {
        let end = Instant::now() + timeout;
        loop {
            self.poll_link();
            let left = end.saturating_duration_since(Instant::now());
            let step = left.min(Duration::from_millis(50));
            if let Ok(Some(s)) = self.state.recv_timeout(step) {
                if is_key(s.key_expr().as_str(), &self.vehicle, "state") {
                    return decode_state(&self.vehicle, &s.payload().to_bytes()).map(Some);
                }
            }
            if Instant::now() >= end {
                return Ok(None);
            }
        }
    }

    /// Send a command (the e-stop to its own key) and wait up to `timeout` for the daemon's
    /// answer: the bridge waits that long for the daemon, this client [`BRIDGE_MARGIN`] more.
    pub fn call(
        &self,
        req: &CommandRequest,
        timeout: Duration,
    ) -> Result<RemoteReply, RemoteError> {
        let k = match (req.is_estop(), &self.user) {
            (true, _) => key(&self.vehicle, "estop"),
            (false, Some(u)) => super::acl::command_key(&self.vehicle, u),
            (false, None) => return self.anonymous(timeout),
        };
        let total = timeout + BRIDGE_MARGIN;
        let replies = self.send(&k, req, timeout, total)?;
        // the bridge's answer is the one from the zenoh id its heartbeat names (a vehicle's
        // own keys take no remote put, so the heartbeat is the bridge's); the request is out
        // already, and only the answer waits for a first heartbeat
        let end = Instant::now() + total;
        let mut others = vec![];
        if let Some(reply) = self.bridge_answer(&replies, end, total, &mut others) {
            return match reply {
                Ok(r) if r.unreachable => Err(RemoteError::NoDaemon {
                    vehicle: self.vehicle.clone(),
                    why: r.reason,
                }),
                other => other,
            };
        }
        self.unanswered(req, &k, end, total, &others)
    }

    /// Put the query for `req` on key `k`, asking the bridge to wait `timeout` for the daemon
    /// and zenoh to wait `total` for the replies.
    fn send(
        &self,
        k: &str,
        req: &CommandRequest,
        timeout: Duration,
        total: Duration,
    ) -> Result<FifoChannelHandler<Reply>, RemoteError> {
        let selector = format!("{k}?{TIMEOUT_PARAMETER}={}", timeout.as_secs_f64());
        let body = serde_json::to_vec(req).expect("a request serialises");
        // every queryable that matches hears it: one that answers first in the bridge's
        // place cannot hide the bridge's own answer, which alone is taken
        self.session
            .get(&selector)
            .payload(body)
            .target(QueryTarget::All)
            .timeout(total)
            .wait()
            .map_err(zerr(format!("send to {k}")))
    }

    /// Wait until `end` for the reply from the bridge that the heartbeat names (or zenoh's
    /// own word on the query): `None` when none came, with the other repliers in `others`.
    fn bridge_answer(
        &self,
        replies: &FifoChannelHandler<Reply>,
        end: Instant,
        total: Duration,
        others: &mut Vec<String>,
    ) -> Option<Result<RemoteReply, RemoteError>> {
        let (mut held, mut done) = (vec![], false);
        while Instant::now() < end {
            if !done {
                let left = end.saturating_duration_since(Instant::now());
                match replies.recv_timeout(left.min(Duration::from_millis(50))) {
                    Ok(Some(r)) => held.push(r),
                    Ok(None) => {}
                    Err(_) => done = true,
                }
            } else {
                std::thread::sleep(Duration::from_millis(20));
            }
            let bridge = self.heartbeat().map(|h| h.bridge);
            while let Some(r) = held.pop() {
                let from = r.replier_id().map(|id| id.zid().to_string());
                match (&from, &bridge) {
                    // zenoh's own word (its timeout) comes from no replier, never an answer
                    (None, _) if r.result().is_err() => return Some(self.reply_of(r, total)),
                    (Some(f), Some(b)) if f == b => return Some(self.reply_of(r, total)),
                    (_, None) => {
                        held.push(r);
                        break;
                    }
                    _ => others.push(from.unwrap_or_else(|| "an unnamed replier".into())),
                }
            }
            if done && held.is_empty() {
                break;
            }
        }
        None
    }

    /// No answer from the bridge on key `k` by `end`: say why, as well as the heartbeat and
    /// the link tell (`others`: the repliers that were not the bridge).
    fn unanswered(
        &self,
        req: &CommandRequest,
        k: &str,
        end: Instant,
        total: Duration,
        others: &[String],
    ) -> Result<RemoteReply, RemoteError> {
        // the router may end an unanswered query at once: a first heartbeat (within a
        // second of the session opening) tells why
        while self.heartbeat().is_none() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(20));
        }
        if !req.is_estop() && self.heartbeat().is_some_and(|h| !h.commands) {
            // the bridge's access control dropped it: commands are off there for everyone
            return Ok(RemoteReply {
                reason: format!(
                    "remote commands are off on vehicle {} (its bridge runs without \
                     --commands); the e-stop always works",
                    self.vehicle
                ),
                ..RemoteReply::default()
            });
        }
        Err(RemoteError::Zenoh {
            what: format!("refused: {k}"),
            why: match self.link() {
                Link::Lost(_) => "the link to the vehicle's bridge is lost".into(),
                Link::Up if !others.is_empty() => format!(
                    "no answer from the vehicle's bridge within {:.1} s; ignored answers from \
                     {} (not the bridge behind {})",
                    total.as_secs_f64(),
                    others.join(", "),
                    key(&self.vehicle, "alive")
                ),
                Link::Up => format!(
                    "no answer within {:.1} s: your zenoh user has no command rights on \
                     vehicle {} (its bridge's --operators)",
                    total.as_secs_f64(),
                    self.vehicle
                ),
            },
        })
    }

    /// A command from a session without a user: no bridge takes it. The heartbeat (within a
    /// second of the session opening) tells whether the bridge takes commands at all.
    fn anonymous(&self, timeout: Duration) -> Result<RemoteReply, RemoteError> {
        let end = Instant::now() + timeout + BRIDGE_MARGIN;
        while self.heartbeat().is_none() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(20));
        }
        let reason = if self.heartbeat().is_some_and(|h| h.commands) {
            format!(
                "vehicle {} takes commands only from its operators: give --user NAME \
                 (and --password-file) of one",
                self.vehicle
            )
        } else {
            format!(
                "remote commands are off on vehicle {} (its bridge runs without --commands); \
                 the e-stop always works",
                self.vehicle
            )
        };
        Ok(RemoteReply {
            reason,
            ..RemoteReply::default()
        })
    }

    /// The bridge's reply, decoded.
    fn reply_of(&self, r: Reply, total: Duration) -> Result<RemoteReply, RemoteError> {
        match r.result() {
            Ok(s) => {
                serde_json::from_slice(&s.payload().to_bytes()).map_err(|e| RemoteError::Decode {
                    vehicle: self.vehicle.clone(),
                    why: format!("its answer: {e}"),
                })
            }
            Err(e) => Err(RemoteError::Zenoh {
                what: format!("vehicle {}", self.vehicle),
                why: match e.payload().try_to_string() {
                    Ok(s) if s == "Timeout" => format!(
                        "no answer from its bridge within {:.1} s: the link or the bridge \
                         is slow, or it is gone (`finctl --remote ... list`); the command \
                         may still have reached the daemon, so check `status`",
                        total.as_secs_f64()
                    ),
                    Ok(s) => s.into_owned(),
                    Err(_) => "an error".into(),
                },
            }),
        }
    }
}
