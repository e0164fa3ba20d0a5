//! The live view's gate: the TCP front of finlog's Foxglove server ([`super::live`]). The
//! Foxglove SDK's server takes every WebSocket client that reaches it and speaks only the
//! subprotocol names `foxglove.sdk.v1` and `.v1.1`; so the SDK listens on a random loopback
//! address and a port the system picks, and the operator's address is this gate's. A local
//! process can still find the SDK's port (as it can reach the gate); a web page cannot guess
//! it. Per connection it reads
//! the HTTP upgrade request and, before a byte reaches the server:
//! - refuses (403) a request whose `Origin` is not one the operator allowed
//!   (`--foxglove-origin`): a web page in a browser on the vehicle, or one that rebinds a
//!   name to this address, cannot read the stream; a client that is not a browser sends none;
//! - refuses (503) a client beyond `--foxglove-max-clients`;
//! - lets a client that offers only the protocol's older name, `foxglove.websocket.v1`
//!   (Lichtblick, PlotJuggler), speak it: the server hears `foxglove.sdk.v1`, the same
//!   protocol, and the client hears its own name back.
//!
//! Then it copies bytes both ways until either side closes.
//!
//! Constraints: finlog's process, threads of its own (one to accept, two per client); a
//! request head is read within [`HEAD_TIMEOUT`] and [`HEAD_MAX`] bytes, at most
//! [`MAX_PENDING`] at once, so clients that send nothing or too much hold no slot and no more
//! than that many threads. Never on the control thread.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// The subprotocol the SDK speaks.
pub const SDK_V1: &str = "foxglove.sdk.v1";
/// The newer one it also speaks.
pub const SDK_V1_1: &str = "foxglove.sdk.v1.1";
/// The protocol's older name, for the same protocol as [`SDK_V1`].
pub const LEGACY_V1: &str = "foxglove.websocket.v1";
/// The longest request or response head taken, bytes.
pub const HEAD_MAX: usize = 16 * 1024;
/// How long a client has to send its whole request head.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(5);
/// How often the acceptor looks for a connection (and for the stop).
const ACCEPT_POLL: Duration = Duration::from_millis(20);
/// Clients at once unless told otherwise.
pub const DEFAULT_MAX_CLIENTS: usize = 4;
/// The most `--foxglove-max-clients` may allow.
pub const MAX_CLIENTS_LIMIT: usize = 64;
/// Connections whose request head is still being read, at most: one more is closed at once,
/// so that connections that never send a head cannot take a thread each.
pub const MAX_PENDING: usize = 16;

/// Who may connect.
#[derive(Debug, Clone, PartialEq)]
pub struct GatePolicy {
    /// `Origin` values taken (exactly, as a browser sends them: `scheme://host[:port]`).
    pub origins: Vec<String>,
    /// Clients at once.
    pub max_clients: usize,
}

impl Default for GatePolicy {
    fn default() -> Self {
        Self {
            origins: vec![],
            max_clients: DEFAULT_MAX_CLIENTS,
        }
    }
}

/// What the gate does with one request head.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Forward this head; `legacy`: the client speaks [`LEGACY_V1`].
    Forward {
        /// The head for the server.
        head: String,
        /// The client offered only the older name.
        legacy: bool,
    },
    /// Answer with this status and reason, and close.
    Refuse {
        /// The HTTP status line's code and text.
        status: &'static str,
        /// Why, for the client and finlog's log.
        reason: String,
    },
}

/// Every value of header `name` (case-insensitive), in order.
fn header_values<'a>(head: &'a str, name: &str) -> Vec<&'a str> {
    head.split("\r\n")
        .skip(1)
        .filter_map(|l| l.split_once(':'))
        .filter(|(k, _)| k.trim().eq_ignore_ascii_case(name))
        .map(|(_, v)| v.trim())
        .collect()
}

/// Decide on a request head (`active`: clients connected now). Pure.
pub fn decide(head: &str, policy: &GatePolicy, active: usize) -> Verdict {
    let refuse = |status, reason: String| Verdict::Refuse { status, reason };
    let origins = header_values(head, "origin");
    if let Some(o) = origins
        .iter()
        .find(|o| !policy.origins.iter().any(|a| a == *o))
    {
        return refuse(
            "403 Forbidden",
            format!(
                "Origin {o} is not allowed (a web page may not read the vehicle's state): start \
                 finlog with --foxglove-origin {o} to allow it"
            ),
        );
    }
    if active >= policy.max_clients {
        return refuse(
            "503 Service Unavailable",
            format!(
                "{active} Foxglove clients are connected, the most finlog takes \
                 (--foxglove-max-clients {})",
                policy.max_clients
            ),
        );
    }
    let offered: Vec<&str> = header_values(head, "sec-websocket-protocol")
        .iter()
        .flat_map(|v| v.split(','))
        .map(str::trim)
        .collect();
    let modern = offered.iter().any(|p| *p == SDK_V1 || *p == SDK_V1_1);
    if modern || !offered.contains(&LEGACY_V1) {
        return Verdict::Forward {
            head: head.to_string(),
            legacy: false,
        };
    }
    // the older name alone: the server hears the newer one for the same protocol
    let mut out: Vec<String> = vec![];
    for (i, l) in head.split("\r\n").enumerate() {
        let is_protocol = i > 0
            && l.split_once(':')
                .is_some_and(|(k, _)| k.trim().eq_ignore_ascii_case("sec-websocket-protocol"));
        if !is_protocol {
            out.push(l.to_string());
        } else if !out
            .iter()
            .any(|o| o.starts_with("Sec-WebSocket-Protocol: "))
        {
            out.push(format!("Sec-WebSocket-Protocol: {SDK_V1}"));
        }
    }
    Verdict::Forward {
        head: out.join("\r\n"),
        legacy: true,
    }
}

/// The server's response head as a legacy client must hear it: its own protocol name.
pub fn legacy_response(head: &str) -> String {
    head.split("\r\n")
        .map(|l| match l.split_once(':') {
            Some((k, v))
                if k.trim().eq_ignore_ascii_case("sec-websocket-protocol")
                    && v.trim() == SDK_V1 =>
            {
                format!("{k}: {LEGACY_V1}")
            }
            _ => l.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\r\n")
}

/// Read up to the end of an HTTP head (`\r\n\r\n`) within [`HEAD_TIMEOUT`] in all: the head
/// (without its blank line) and any bytes after it; `None` when the peer closed, was too slow,
/// sent more than [`HEAD_MAX`], or not UTF-8.
fn read_head(s: &mut TcpStream) -> Option<(String, Vec<u8>)> {
    let end = std::time::Instant::now() + HEAD_TIMEOUT;
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        // a deadline for the whole head, not per read: a byte every few seconds holds nothing
        let left = end.saturating_duration_since(std::time::Instant::now());
        if left.is_zero() {
            return None;
        }
        s.set_read_timeout(Some(left)).ok()?;
        let n = s.read(&mut chunk).ok()?;
        if n == 0 {
            return None;
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(i + 4);
            buf.truncate(i);
            return String::from_utf8(buf).ok().map(|h| (h, rest));
        }
        if buf.len() > HEAD_MAX {
            return None;
        }
    }
}

/// The running gate.
pub struct Gate {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    acceptor: Option<JoinHandle<()>>,
    refused: Arc<AtomicUsize>,
}

impl Gate {
    /// Listen on `addr` and forward what `policy` lets through to `upstream`.
    pub fn start(
        addr: SocketAddr,
        upstream: SocketAddr,
        policy: GatePolicy,
    ) -> std::io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        let addr = listener.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let refused = Arc::new(AtomicUsize::new(0));
        let active = Arc::new(AtomicUsize::new(0));
        let pending = Arc::new(AtomicUsize::new(0));
        let (flag, count) = (stop.clone(), refused.clone());
        // polled, so that stopping never depends on a connection reaching it
        listener.set_nonblocking(true)?;
        let acceptor = std::thread::Builder::new()
            .name("finlog-live-gate".into())
            .spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    let s = match listener.accept() {
                        Ok((s, _)) => s,
                        // none waiting (or one that failed before it was taken)
                        Err(_) => {
                            std::thread::sleep(ACCEPT_POLL);
                            continue;
                        }
                    };
                    if s.set_nonblocking(false).is_err() {
                        continue;
                    }
                    if pending.fetch_add(1, Ordering::AcqRel) >= MAX_PENDING {
                        pending.fetch_sub(1, Ordering::AcqRel);
                        count.fetch_add(1, Ordering::Relaxed);
                        continue; // dropped: closed
                    }
                    let (policy, active, count) = (policy.clone(), active.clone(), count.clone());
                    let waiting = pending.clone();
                    let spawned = std::thread::Builder::new()
                        .name("finlog-live-client".into())
                        .spawn(move || serve(s, upstream, &policy, &active, &count, &waiting));
                    if spawned.is_err() {
                        pending.fetch_sub(1, Ordering::AcqRel);
                    }
                }
            })?;
        Ok(Self {
            addr,
            stop,
            acceptor: Some(acceptor),
            refused,
        })
    }

    /// Where it listens.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Clients refused so far.
    pub fn refused(&self) -> usize {
        self.refused.load(Ordering::Relaxed)
    }
}

impl Drop for Gate {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.acceptor.take() {
            let _ = t.join();
        }
    }
}

/// Holds one client slot while it lives.
struct Slot<'a>(&'a AtomicUsize);

impl Drop for Slot<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// One client: its head decided on, then forwarded both ways until either side closes.
fn serve(
    mut client: TcpStream,
    upstream: SocketAddr,
    policy: &GatePolicy,
    active: &AtomicUsize,
    refused: &AtomicUsize,
    pending: &AtomicUsize,
) {
    let head = read_head(&mut client);
    pending.fetch_sub(1, Ordering::AcqRel);
    let Some((head, rest)) = head else {
        return;
    };
    // the slot is taken before the verdict, so that two clients at once cannot both be the
    // last one admitted
    let now = active.fetch_add(1, Ordering::AcqRel);
    let slot = Slot(active);
    let (head, legacy) = match decide(&head, policy, now) {
        Verdict::Forward { head, legacy } => (head, legacy),
        Verdict::Refuse { status, reason } => {
            drop(slot);
            refused.fetch_add(1, Ordering::Relaxed);
            refuse(&mut client, status, &reason);
            return;
        }
    };
    let _ = client.set_read_timeout(None);
    let Some(mut server) = connect(&mut client, upstream, &head, &rest, legacy) else {
        return;
    };
    if pipe(&mut client, &mut server).is_none() {
        return;
    }
    drop(slot);
}

/// Answer a refused client with `status` and `reason`, in one write: a client reading once
/// sees the whole answer.
fn refuse(client: &mut TcpStream, status: &str, reason: &str) {
    let body = format!("{reason}\n");
    let answer = format!(
        "HTTP/1.1 {status}\r\nContent-Type: text/plain; charset=utf-8\r\nContent-Length: \
         {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = client.write_all(answer.as_bytes());
}

/// Connect to `upstream` and hand it the client's `head` and the bytes after it; for a
/// `legacy` client, relay the server's answer head with the client's protocol name. `None`
/// when either side fails.
fn connect(
    client: &mut TcpStream,
    upstream: SocketAddr,
    head: &str,
    rest: &[u8],
    legacy: bool,
) -> Option<TcpStream> {
    let mut server = TcpStream::connect(upstream).ok()?;
    if server
        .write_all(format!("{head}\r\n\r\n").as_bytes())
        .and_then(|()| server.write_all(rest))
        .is_err()
    {
        return None;
    }
    if legacy {
        // the server's answer, with the client's protocol name
        let (answer, after) = read_head(&mut server)?;
        let _ = server.set_read_timeout(None);
        let answer = legacy_response(&answer);
        if client
            .write_all(format!("{answer}\r\n\r\n").as_bytes())
            .and_then(|()| client.write_all(&after))
            .is_err()
        {
            return None;
        }
    }
    Some(server)
}

/// Copy bytes both ways, the client's on a thread of its own, until either side closes;
/// then shut both down. `None` when the streams could not be cloned (nothing copied).
fn pipe(client: &mut TcpStream, server: &mut TcpStream) -> Option<()> {
    let (Ok(mut c2), Ok(mut s2)) = (client.try_clone(), server.try_clone()) else {
        return None;
    };
    let up = std::thread::Builder::new()
        .name("finlog-live-up".into())
        .spawn(move || {
            let _ = std::io::copy(&mut c2, &mut s2);
            let _ = s2.shutdown(Shutdown::Write);
        });
    let _ = std::io::copy(server, client);
    let _ = client.shutdown(Shutdown::Both);
    let _ = server.shutdown(Shutdown::Both);
    if let Ok(t) = up {
        let _ = t.join();
    }
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn head(extra: &[&str]) -> String {
        let mut h = vec![
            "GET / HTTP/1.1",
            "Host: 127.0.0.1:8765",
            "Upgrade: websocket",
            "Connection: Upgrade",
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
            "Sec-WebSocket-Version: 13",
        ];
        h.extend_from_slice(extra);
        h.join("\r\n")
    }

    fn forwarded(v: Verdict) -> (String, bool) {
        match v {
            Verdict::Forward { head, legacy } => (head, legacy),
            r => panic!("refused: {r:?}"),
        }
    }

    #[test]
    fn a_browser_origin_is_refused_unless_allowed() {
        let p = GatePolicy::default();
        let h = head(&[
            "Origin: http://evil.example",
            "Sec-WebSocket-Protocol: foxglove.sdk.v1",
        ]);
        match decide(&h, &p, 0) {
            Verdict::Refuse { status, reason } => {
                assert_eq!(status, "403 Forbidden");
                assert!(
                    reason.contains("--foxglove-origin http://evil.example"),
                    "{reason}"
                );
            }
            v => panic!("{v:?}"),
        }
        // the header's name in any case, twice: each must be allowed
        let h = head(&[
            "origin: https://app.foxglove.dev",
            "ORIGIN: http://evil.example",
        ]);
        let allow = GatePolicy {
            origins: vec!["https://app.foxglove.dev".into()],
            ..GatePolicy::default()
        };
        assert!(matches!(decide(&h, &allow, 0), Verdict::Refuse { .. }));
        let h = head(&["Origin: https://app.foxglove.dev"]);
        assert!(!forwarded(decide(&h, &allow, 0)).1);
        // no Origin: not a browser
        assert_eq!(forwarded(decide(&head(&[]), &p, 0)), (head(&[]), false));
    }

    #[test]
    fn clients_beyond_the_limit_are_refused() {
        let p = GatePolicy {
            max_clients: 2,
            ..GatePolicy::default()
        };
        assert!(matches!(decide(&head(&[]), &p, 1), Verdict::Forward { .. }));
        match decide(&head(&[]), &p, 2) {
            Verdict::Refuse { status, reason } => {
                assert_eq!(status, "503 Service Unavailable");
                assert!(reason.contains("--foxglove-max-clients 2"), "{reason}");
            }
            v => panic!("{v:?}"),
        }
    }

    #[test]
    fn the_older_protocol_name_is_spoken_as_the_newer_one() {
        let p = GatePolicy::default();
        let h = head(&["Sec-WebSocket-Protocol: foxglove.websocket.v1"]);
        let (out, legacy) = forwarded(decide(&h, &p, 0));
        assert!(legacy);
        assert!(
            out.ends_with("Sec-WebSocket-Protocol: foxglove.sdk.v1"),
            "{out}"
        );
        assert!(!out.contains("websocket.v1"), "{out}");
        // offered beside a newer name, or as a second header line: the client speaks the newer
        for extra in [
            &["Sec-WebSocket-Protocol: foxglove.websocket.v1, foxglove.sdk.v1"][..],
            &[
                "sec-websocket-protocol: foxglove.websocket.v1",
                "Sec-WebSocket-Protocol: foxglove.sdk.v1.1",
            ],
        ] {
            let h = head(extra);
            assert_eq!(forwarded(decide(&h, &p, 0)), (h, false));
        }
        // the answer carries the client's name back; nothing else changes
        let answer = "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n\
                      sec-websocket-protocol: foxglove.sdk.v1\r\nSec-WebSocket-Accept: x";
        assert_eq!(
            legacy_response(answer),
            "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n\
             sec-websocket-protocol: foxglove.websocket.v1\r\nSec-WebSocket-Accept: x"
        );
    }

    #[test]
    fn a_head_ends_at_its_blank_line_and_is_bounded() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let a = l.local_addr().unwrap();
        let t = std::thread::spawn(move || {
            let mut c = TcpStream::connect(a).unwrap();
            c.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\nrest")
                .unwrap();
            let mut c = TcpStream::connect(a).unwrap();
            let _ = c.write_all(&vec![b'a'; HEAD_MAX + 2048]);
        });
        let (mut s, _) = l.accept().unwrap();
        let (h, rest) = read_head(&mut s).unwrap();
        assert_eq!(h, "GET / HTTP/1.1\r\nHost: x");
        // what came with the head's last read (the rest may come in a later one)
        assert!(b"rest".starts_with(&rest), "{rest:?}");
        let (mut s, _) = l.accept().unwrap();
        assert_eq!(read_head(&mut s), None);
        t.join().unwrap();
    }
}
