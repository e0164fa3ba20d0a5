//! The command audit: who sent each command, and whether the daemon took it. finforced's desk
//! names the sender of every request on `finforce/command` (the process behind the iceoryx2
//! client, read from `/proc`, and the remote operator a bridge forwards for), refuses a
//! request that is stale or a replay ([`ReplayGuard`]), logs every decision, and publishes
//! it on `finforce/audit`, which finlog writes into its files (`/finforce/audit`, one JSON
//! record per command).
//!
//! What the sender says is only as true as the local peers: every process that shares the
//! daemon's iceoryx2 services runs as the service user, so the record says which process and
//! which user sent it, and whom that process (a bridge) said it forwards for.
//!
//! Not real time: the daemon's main thread and finlog only (records allocate).

use std::collections::VecDeque;

use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

use super::command_service::{CommandRequest, MAX_LIFETIME_MS};
use super::sender::Sender;
use super::{iox, node, IpcError, Service, MAX_SUBSCRIBERS};
use crate::daemon::command::Rejected;

/// The audit service.
pub const AUDIT_SERVICE: &str = "finforce/audit";
/// Largest record, bytes of JSON.
pub const AUDIT_BYTES: usize = 2048;
/// Records kept for a subscriber that attaches later (finlog restarting).
pub const AUDIT_HISTORY: usize = 16;
/// Longest command text a record carries, bytes.
const COMMAND_MAX: usize = 512;
/// Sessions whose numbers the daemon remembers at once.
pub const MAX_SESSIONS: usize = 256;

/// Refuses a request that expired, that claims to live longer than a request may, or whose
/// number its session already used: a recorded request replayed later, or twice, changes
/// nothing. A session is forgotten only once every request it sent has expired, so a
/// forgotten session's old requests are refused as expired.
#[derive(Debug, Default)]
pub struct ReplayGuard {
    /// (session, highest number taken, latest expiry seen), oldest first.
    sessions: VecDeque<(u64, u64, u64)>,
}

impl ReplayGuard {
    /// Take `r` at `now_ms` (the stamps' clock, [`super::command_service::stamp_ms`]), or say why not.
    /// The e-stop is never checked here.
    pub fn check(&mut self, r: &CommandRequest, now_ms: u64) -> Result<(), Rejected> {
        let stale = |what: String| Err(Rejected::Stale(what));
        self.sessions.retain(|s| s.2 > now_ms);
        if r.expires_ms <= now_ms {
            return stale(format!(
                "request {} expired {:.1} s ago (sent by a finctl of another release, or \
                 replayed)",
                r.seq,
                (now_ms - r.expires_ms) as f64 / 1000.0
            ));
        }
        if r.expires_ms - now_ms > MAX_LIFETIME_MS {
            return stale(format!(
                "request {} expires {:.0} s from now: a request lives at most {} s",
                r.seq,
                (r.expires_ms - now_ms) as f64 / 1000.0,
                MAX_LIFETIME_MS / 1000
            ));
        }
        let full = self.sessions.len() >= MAX_SESSIONS;
        match self.sessions.iter_mut().find(|s| s.0 == r.session) {
            Some(s) if r.seq <= s.1 => stale(format!(
                "request {} of this sender was already taken (its last was {}): a replay",
                r.seq, s.1
            )),
            Some(s) => {
                s.1 = r.seq;
                s.2 = s.2.max(r.expires_ms);
                Ok(())
            }
            None if full => stale(format!(
                "{MAX_SESSIONS} senders are active within a minute: try again when one's \
                 requests have expired"
            )),
            None => {
                self.sessions.push_back((r.session, r.seq, r.expires_ms));
                Ok(())
            }
        }
    }
}

/// One decision, as finlog writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditRecord {
    /// Unix time of the decision, ms.
    pub unix_ms: u64,
    /// The daemon's cycle then.
    pub cycle: u64,
    /// The configuration generation it applied with (or the one in force).
    pub generation: u64,
    /// Who sent it.
    pub from: Sender,
    /// The command (`None` when the request did not decode).
    pub command: Option<String>,
    /// Whether it was taken.
    pub accepted: bool,
    /// Why it was refused, or the note of its acceptance.
    pub reason: String,
}

/// A record on the wire: its JSON text.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("finforce::AuditSample")]
pub struct AuditSample {
    /// Bytes of `json` used.
    pub len: u32,
    /// Padding.
    pub _pad: u32,
    /// The record as JSON (UTF-8).
    pub json: [u8; AUDIT_BYTES],
}

impl AuditSample {
    /// `r` on the wire; a reason too long for it is cut (the daemon's log has it whole).
    pub fn new(r: &AuditRecord) -> Self {
        let mut r = r.clone();
        // a command of many long numbers is cut first (the log has it whole)
        if let Some(c) = &mut r.command {
            cut(c, COMMAND_MAX);
        }
        let mut text = serde_json::to_string(&r).expect("a record serialises");
        // cut the reason by a quarter at a time until the record fits (escapes make the
        // JSON longer than the text)
        while text.len() > AUDIT_BYTES && !r.reason.is_empty() {
            let mut n = r.reason.len() * 3 / 4;
            while !r.reason.is_char_boundary(n) {
                n -= 1;
            }
            r.reason.truncate(n);
            if n > 0 {
                r.reason.push_str("...");
            }
            text = serde_json::to_string(&r).expect("a record serialises");
        }
        if text.len() > AUDIT_BYTES {
            // what is left is bounded far below the sample: never a record cut mid-JSON
            r.command = None;
            text = serde_json::to_string(&r).expect("a record serialises");
        }
        let mut s = Self {
            len: 0,
            _pad: 0,
            json: [0; AUDIT_BYTES],
        };
        let n = text.len().min(AUDIT_BYTES);
        s.json[..n].copy_from_slice(&text.as_bytes()[..n]);
        s.len = n as u32;
        s
    }

    /// The JSON text (`None` when the length or the bytes are not valid).
    pub fn text(&self) -> Option<&str> {
        let n = usize::try_from(self.len).ok()?;
        std::str::from_utf8(self.json.get(..n)?).ok()
    }
}

/// `s` cut to at most `max` bytes at a character boundary, ending in "..." when cut.
fn cut(s: &mut String, max: usize) {
    if s.len() <= max {
        return;
    }
    let mut n = max.saturating_sub(3);
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    s.truncate(n);
    s.push_str("...");
}

type AuditService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, AuditSample, ()>;

fn service(node: &Node<Service>) -> Result<AuditService, IpcError> {
    let name = ServiceName::new(AUDIT_SERVICE).map_err(iox("service name"))?;
    node.service_builder(&name)
        .publish_subscribe::<AuditSample>()
        .max_publishers(1)
        .max_subscribers(MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(AUDIT_HISTORY)
        .history_size(AUDIT_HISTORY)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(iox("open or create finforce/audit"))
}

/// finforced's side (the desk).
pub struct AuditPublisher {
    _node: Node<Service>,
    _service: AuditService,
    publisher: IoxPublisher<Service, AuditSample, ()>,
}

impl AuditPublisher {
    /// Create the service and its publisher.
    pub fn create() -> Result<Self, IpcError> {
        let node = node("finforced-audit")?;
        let service = service(&node)?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(iox("create the audit publisher"))?;
        Ok(Self {
            _node: node,
            _service: service,
            publisher,
        })
    }

    /// Publish one record.
    pub fn publish(&self, r: &AuditRecord) -> Result<(), IpcError> {
        let loan = self
            .publisher
            .loan_uninit()
            .map_err(iox("loan an audit sample"))?;
        loan.write_payload(AuditSample::new(r))
            .send()
            .map_err(iox("send an audit sample"))?;
        Ok(())
    }

    /// Hand the kept records to subscribers that attached since the last call.
    pub fn update(&self) -> Result<(), IpcError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(iox("update the audit subscribers"))
    }
}

/// finlog's side.
pub struct AuditSubscriber {
    _node: Node<Service>,
    _service: AuditService,
    sub: IoxSubscriber<Service, AuditSample, ()>,
}

impl AuditSubscriber {
    /// Subscribe, creating the service if no daemon runs yet.
    pub fn open_or_create(name: &str) -> Result<Self, IpcError> {
        let node = node(name)?;
        let service = service(&node)?;
        let sub = service
            .subscriber_builder()
            .create()
            .map_err(iox("subscribe to finforce/audit"))?;
        Ok(Self {
            _node: node,
            _service: service,
            sub,
        })
    }

    /// Every record received since the last call, as JSON text, in order (a sample whose
    /// text is not valid is counted in the returned number).
    pub fn drain(&self) -> Result<(Vec<String>, usize), IpcError> {
        let (mut out, mut bad) = (Vec::new(), 0);
        while let Some(s) = self.sub.receive().map_err(iox("receive an audit record"))? {
            match s.payload().text() {
                Some(t) => out.push(t.to_string()),
                None => bad += 1,
            }
        }
        Ok((out, bad))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(session: u64, seq: u64, expires_ms: u64) -> CommandRequest {
        CommandRequest {
            session,
            seq,
            expires_ms,
            ..CommandRequest::default()
        }
    }

    fn refused(g: &mut ReplayGuard, r: &CommandRequest, now: u64) -> String {
        g.check(r, now).unwrap_err().to_string()
    }

    #[test]
    fn a_request_is_taken_once_and_only_before_it_expires() {
        let mut g = ReplayGuard::default();
        let now = 1_000_000;
        assert_eq!(g.check(&req(7, 1, now + 5000), now), Ok(()));
        assert!(refused(&mut g, &req(7, 1, now + 5000), now + 10).contains("a replay"));
        // a lower number later is a replay too; the next is taken
        assert_eq!(g.check(&req(7, 3, now + 5000), now + 20), Ok(()));
        assert!(refused(&mut g, &req(7, 2, now + 5000), now + 30).contains("already taken"));
        // another session numbers from 1 on its own
        assert_eq!(g.check(&req(8, 1, now + 5000), now + 40), Ok(()));
        // expired, or living longer than a request may
        assert!(refused(&mut g, &req(9, 1, now), now + 1).contains("expired 0.0 s ago"));
        let far = now + MAX_LIFETIME_MS + 1;
        assert!(refused(&mut g, &req(9, 1, far), now).contains("lives at most 60 s"));
        // a session forgotten once its requests expired: its old ones are expired too
        let later = now + 6000;
        assert!(refused(&mut g, &req(7, 1, now + 5000), later).contains("expired"));
        assert!(g.sessions.iter().all(|s| s.0 != 7));
    }

    #[test]
    fn the_sessions_remembered_are_bounded() {
        let mut g = ReplayGuard::default();
        let now = 5_000;
        for s in 0..MAX_SESSIONS as u64 {
            assert_eq!(g.check(&req(s + 1, 1, now + 1000), now), Ok(()));
        }
        assert!(refused(&mut g, &req(9999, 1, now + 1000), now).contains("senders are active"));
        // once those expired, a new sender is taken
        assert_eq!(g.check(&req(9999, 1, now + 3000), now + 1001), Ok(()));
    }

    #[test]
    fn a_sender_is_named_by_its_process_and_the_remote_user_it_forwards_for() {
        let me = i32::try_from(std::process::id()).unwrap();
        let s = Sender::of(Some(me), Some("bob"));
        let text = s.to_string();
        assert!(text.starts_with("remote user \"bob\" via "), "{text}");
        assert!(text.contains(&format!("(pid {me}, uid ")), "{text}");
        assert!(s.program.is_some() && s.uid.is_some());
        assert_eq!(
            Sender::of(None, None).to_string(),
            "an unknown local process (its node is not listed)"
        );
    }

    #[test]
    fn a_record_fits_its_sample_and_reads_back() {
        let mut r = AuditRecord {
            unix_ms: 1,
            cycle: 2,
            generation: 3,
            from: Sender::of(Some(1), Some("op")),
            command: Some("swim".into()),
            accepted: false,
            reason: "é".repeat(3000),
        };
        let s = AuditSample::new(&r);
        let back: AuditRecord = serde_json::from_str(s.text().unwrap()).unwrap();
        assert!(back.reason.ends_with("...") && back.reason.len() < r.reason.len());
        assert_eq!(back.command, r.command);
        r.reason = "fine".into();
        let back: AuditRecord = serde_json::from_str(AuditSample::new(&r).text().unwrap()).unwrap();
        assert_eq!(back, r);
        // a command of nine 300-digit numbers: the record stays whole JSON
        r.command = Some(format!("swim {}", "1e300=".repeat(9) + &"9".repeat(2700)));
        r.reason = "x".repeat(5000);
        let s = AuditSample::new(&r);
        let back: AuditRecord = serde_json::from_str(s.text().unwrap()).unwrap();
        assert!(back.command.unwrap().len() <= COMMAND_MAX);
    }
}
