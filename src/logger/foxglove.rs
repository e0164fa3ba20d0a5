//! finlog's live view: the running daemon's state on a Foxglove WebSocket server (the Foxglove
//! SDK crate `foxglove`, its `WebSocketServer`, subprotocol `foxglove.sdk.v1`), so that
//! Foxglove shows the vehicle live as it shows finlog's files: topic `/finforce/state`, the
//! same JSON messages and `jsonschema` schema as the MCAP files ([`super::mcap::state_schema`]),
//! decimated to a rate the operator sets ([`Decimator`]: the first sample of every 1/rate slot
//! of the daemon's own time, so the rate is exact whatever the receive jitter).
//!
//! Constraints: it runs in finlog's process, never on the control thread. finlog's receive
//! loop offers each sample; only a decimated sample is serialised, and only while a client is
//! subscribed; the SDK's own threads send it, and a slow client's backlog drops messages
//! instead of blocking the logger. The SDK's server listens on a random loopback address and
//! a port the system picks; the operator's address is the gate's ([`super::foxglove_gate`]: the `Origin`
//! check, the client limit, the protocol's older name). Bound to loopback unless an address
//! is given.

use std::net::SocketAddr;
use std::sync::Arc;

use foxglove::{
    ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer,
    WebSocketServerHandle,
};
use thiserror::Error;

use super::foxglove_gate::{Gate, GatePolicy, MAX_CLIENTS_LIMIT};
use super::mcap::state_schema;
use crate::ipc::CycleState;
use crate::view;

/// Where the live view listens unless told otherwise: loopback only (Foxglove's usual port).
pub const DEFAULT_BIND: &str = "127.0.0.1:8765";
/// The topic, as in the MCAP files.
pub const TOPIC: &str = "/finforce/state";
/// The default rate, Hz.
pub const DEFAULT_HZ: f64 = 50.0;
/// The highest rate that may be asked for, Hz: the daemon's own highest rate (`rate_hz`).
pub const MAX_HZ: f64 = 2000.0;

/// What the live view refused.
#[derive(Debug, Error)]
pub enum LiveError {
    /// The address is not `IP:port`.
    #[error("--foxglove {text}: not an IP:port address (e.g. {DEFAULT_BIND}, 0.0.0.0:8765)")]
    Addr {
        /// What was given.
        text: String,
    },
    /// The rate is out of range.
    #[error("--foxglove-hz {hz}: out of range (above 0, at most {MAX_HZ}; the daemon's rate or more sends every sample)")]
    Rate {
        /// What was given, Hz.
        hz: f64,
    },
    /// An `--foxglove-origin` that is not a browser's origin.
    #[error(
        "--foxglove-origin {text}: not an origin as a browser sends it (scheme://host[:port], \
         no path: e.g. https://app.foxglove.dev)"
    )]
    Origin {
        /// What was given.
        text: String,
    },
    /// A client limit out of range.
    #[error("--foxglove-max-clients {n}: must be from 1 to {MAX_CLIENTS_LIMIT}")]
    MaxClients {
        /// What was given.
        n: usize,
    },
    /// The server could not start (the port in use, an address not on this machine).
    #[error("the Foxglove server on {addr}: {why}")]
    Start {
        /// Where it was to listen.
        addr: SocketAddr,
        /// The SDK's error.
        why: String,
    },
}

/// `--foxglove-origin` values and `--foxglove-max-clients`, checked.
pub fn policy(origins: &[String], max_clients: Option<usize>) -> Result<GatePolicy, LiveError> {
    for o in origins {
        let ok = o.split_once("://").is_some_and(|(scheme, rest)| {
            !scheme.is_empty()
                && scheme
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "+.-".contains(c))
                && !rest.is_empty()
                && !rest.contains(['/', ' ', '?', '#'])
        });
        if !ok {
            return Err(LiveError::Origin { text: o.clone() });
        }
    }
    let max_clients = max_clients.unwrap_or(super::foxglove_gate::DEFAULT_MAX_CLIENTS);
    if !(1..=MAX_CLIENTS_LIMIT).contains(&max_clients) {
        return Err(LiveError::MaxClients { n: max_clients });
    }
    Ok(GatePolicy {
        origins: origins.to_vec(),
        max_clients,
    })
}

/// A random address of 127.0.0.0/8 other than 127.0.0.x (Linux routes all of it to `lo`).
fn hidden_loopback() -> std::net::Ipv4Addr {
    use std::io::Read;
    let mut b = [0u8; 3];
    let random = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b));
    if random.is_err() {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        b = [(t >> 8) as u8, (t >> 16) as u8, (t >> 24) as u8];
    }
    std::net::Ipv4Addr::new(127, b[0].max(1), b[1], b[2].clamp(1, 254))
}

/// `--foxglove ADDR`, checked.
pub fn parse_addr(text: &str) -> Result<SocketAddr, LiveError> {
    text.parse().map_err(|_| LiveError::Addr {
        text: text.to_string(),
    })
}

/// Which samples the live view sends: the first one of every `1/hz` slot of the daemon's time
/// (cycle x period). A daemon restart (the cycle going back) starts over. Pure.
#[derive(Debug, Clone)]
pub struct Decimator {
    hz: f64,
    last: Option<(u64, u64)>,
}

impl Decimator {
    /// At `hz` (above 0, at most [`MAX_HZ`]).
    pub fn new(hz: f64) -> Result<Self, LiveError> {
        if !(hz > 0.0 && hz <= MAX_HZ) {
            return Err(LiveError::Rate { hz });
        }
        Ok(Self { hz, last: None })
    }

    /// Whether the sample of `cycle` (period `period_s`) goes out.
    pub fn take(&mut self, cycle: u64, period_s: f64) -> bool {
        // the tolerance puts a slot's boundary cycle (8 x 2.5 ms at 50 Hz) in its own slot
        let slot = (cycle as f64 * period_s * self.hz + 1e-6).floor() as u64;
        let go = match self.last {
            Some((c, s)) if cycle > c => slot > s,
            _ => true,
        };
        if go {
            self.last = Some((cycle, slot));
        }
        go
    }
}

/// The running server and its channel.
pub struct LiveView {
    // dropped first: no new client reaches the server while it stops
    gate: Option<Gate>,
    server: Option<WebSocketServerHandle>,
    // the channel and the server find each other through it: held for as long as they run
    _ctx: Arc<Context>,
    channel: Arc<RawChannel>,
    decimator: Decimator,
    addr: SocketAddr,
    /// Samples sent (to at least one subscribed client).
    pub sent: u64,
}

impl LiveView {
    /// Start serving on `addr` at `hz`, clients admitted by `policy`.
    pub fn start(addr: SocketAddr, hz: f64, policy: GatePolicy) -> Result<Self, LiveError> {
        let decimator = Decimator::new(hz)?;
        let start = |why: String| LiveError::Start { addr, why };
        // a context of its own: nothing else in the process logs to this server
        let ctx = Context::new();
        let schema = serde_json::to_vec(&state_schema()).expect("a JSON value serialises");
        let channel = ChannelBuilder::new(TOPIC)
            .message_encoding("json")
            .schema(Schema::new("finforce.CycleState", "jsonschema", schema))
            .add_metadata("schema_version", &crate::ipc::SCHEMA_VERSION.to_string())
            .context(&ctx)
            .build_raw()
            .map_err(|e| start(e.to_string()))?;
        // the SDK on a random loopback address and port, where the gate reaches it and a web
        // page cannot guess it (a local process can still find it: as it can reach the gate)
        let hidden = hidden_loopback();
        let server = WebSocketServer::new()
            .name("finforce finlog")
            .bind(hidden.to_string(), 0)
            .context(&ctx)
            .start_blocking()
            .map_err(|e| start(e.to_string()))?;
        let upstream = SocketAddr::new(hidden.into(), server.port());
        let gate = Gate::start(addr, upstream, policy).map_err(|e| start(e.to_string()))?;
        let addr = gate.addr();
        Ok(Self {
            gate: Some(gate),
            server: Some(server),
            _ctx: ctx,
            channel,
            decimator,
            addr,
            sent: 0,
        })
    }

    /// Where it listens (the port the system chose when asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Offer one received sample (`log_time_ns`: wall clock at receipt, as in the MCAP files).
    pub fn offer(&mut self, s: &CycleState, log_time_ns: u64) {
        if !self.decimator.take(s.cycle, s.period_s) || !self.channel.has_sinks() {
            return;
        }
        let data = serde_json::to_vec(&view::to_json(s)).expect("a JSON value serialises");
        self.channel.log_with_meta(
            &data,
            PartialMetadata {
                log_time: Some(log_time_ns),
            },
        );
        self.sent += 1;
    }

    /// Connected clients.
    pub fn clients(&self) -> usize {
        self.server.as_ref().map_or(0, |s| s.client_count())
    }

    /// Clients the gate refused (an origin not allowed, one too many).
    pub fn refused(&self) -> usize {
        self.gate.as_ref().map_or(0, Gate::refused)
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        drop(self.gate.take());
        if let Some(s) = self.server.take() {
            s.stop().wait_blocking();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sent(d: &mut Decimator, cycles: std::ops::Range<u64>, period: f64) -> Vec<u64> {
        cycles.filter(|&c| d.take(c, period)).collect()
    }

    #[test]
    fn fifty_hz_of_four_hundred_is_every_eighth_cycle() {
        let mut d = Decimator::new(50.0).unwrap();
        let got = sent(&mut d, 0..4000, 1.0 / 400.0);
        assert_eq!(got, (0..4000).step_by(8).collect::<Vec<_>>());
        // the daemon's rate (or more) is every sample
        let mut d = Decimator::new(400.0).unwrap();
        assert_eq!(sent(&mut d, 0..400, 1.0 / 400.0).len(), 400);
        let mut d = Decimator::new(MAX_HZ).unwrap();
        assert_eq!(sent(&mut d, 0..400, 1.0 / 400.0).len(), 400);
    }

    #[test]
    fn a_missed_sample_passes_its_slot_to_the_next_and_a_restart_starts_over() {
        let mut d = Decimator::new(50.0).unwrap();
        let p = 1.0 / 400.0;
        assert!(d.take(0, p));
        assert!(!d.take(7, p));
        // 8 never came: 9 is its slot's first
        assert!(d.take(9, p));
        assert!(!d.take(15, p));
        assert!(d.take(16, p));
        // the daemon restarted
        assert!(d.take(0, p));
        assert!(!d.take(1, p));
    }

    #[test]
    fn bad_rates_and_addresses_are_refused_by_name() {
        for hz in [0.0, -1.0, f64::NAN, f64::INFINITY, 2000.5] {
            let e = Decimator::new(hz).unwrap_err().to_string();
            assert!(e.contains("--foxglove-hz"), "{e}");
        }
        for a in ["localhost", "8765", "127.0.0.1", "1.2.3.4:99999", ""] {
            let e = parse_addr(a).unwrap_err().to_string();
            assert!(e.contains("--foxglove") && e.contains(a), "{e}");
        }
        assert!(parse_addr(DEFAULT_BIND).unwrap().ip().is_loopback());
        assert_eq!(parse_addr("[::1]:9").unwrap().port(), 9);
    }

    #[test]
    fn a_port_in_use_is_a_clear_error() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = taken.local_addr().unwrap();
        let e = LiveView::start(addr, 50.0, GatePolicy::default())
            .err()
            .expect("port in use")
            .to_string();
        assert!(e.contains(&addr.to_string()), "{e}");
    }

    #[test]
    fn origins_and_the_client_limit_are_checked() {
        let o = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let p = policy(
            &o(&["https://app.foxglove.dev", "http://127.0.0.1:8080"]),
            Some(2),
        )
        .unwrap();
        assert_eq!(p.max_clients, 2);
        assert_eq!(policy(&[], None).unwrap(), GatePolicy::default());
        for bad in [
            "app.foxglove.dev",
            "https://",
            "https://a/b",
            "://x",
            "https://a b",
            "*",
        ] {
            let e = policy(&o(&[bad]), None).unwrap_err().to_string();
            assert!(e.contains("--foxglove-origin") && e.contains(bad), "{e}");
        }
        for n in [0, MAX_CLIENTS_LIMIT + 1] {
            let e = policy(&[], Some(n)).unwrap_err().to_string();
            assert!(e.contains(&format!("--foxglove-max-clients {n}")), "{e}");
        }
    }

    /// `docs/foxglove-layout.json`'s message paths: `/finforce/state.a.b[2].c`.
    fn layout_paths(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    match x.as_str() {
                        Some(p) if (k == "value" || k == "topicPath") && p.starts_with(TOPIC) => {
                            out.push(p.to_string())
                        }
                        _ => layout_paths(x, out),
                    }
                }
            }
            serde_json::Value::Array(a) => a.iter().for_each(|x| layout_paths(x, out)),
            _ => {}
        }
    }

    #[test]
    fn every_path_of_the_shipped_layout_is_in_the_state() {
        let layout: serde_json::Value =
            serde_json::from_str(include_str!("../../docs/foxglove-layout.json")).unwrap();
        let mut paths = vec![];
        layout_paths(&layout, &mut paths);
        assert!(paths.len() >= 20, "{paths:?}");
        let state = view::to_json(&CycleState::default());
        for p in &paths {
            let mut v = &state;
            let rest = p[TOPIC.len()..].trim_start_matches('.');
            for part in rest.split('.').filter(|s| !s.is_empty()) {
                let (name, index) = match part.split_once('[') {
                    Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
                    None => (part, None),
                };
                v = v.get(name).unwrap_or_else(|| panic!("{p}: no {name}"));
                if let Some(i) = index {
                    v = v.get(i).unwrap_or_else(|| panic!("{p}: no [{i}]"));
                }
            }
        }
        // every link's force and reference, every valve command, the supply, the faults
        for n in 0..4 {
            for f in ["force_n", "reference", "u", "fault_name"] {
                let want = format!("{TOPIC}.links[{n}].{f}");
                assert!(paths.contains(&want), "{want}");
            }
        }
        assert!(paths.contains(&format!("{TOPIC}.supply_pa")));
    }

    proptest! {
        /// Every slot the run spans sends exactly its first sample when every sample comes:
        /// never faster than the rate, nothing more dropped.
        #[test]
        fn the_rate_is_the_slots(hz in 0.5f64..2000.0, rate in 100.0f64..2000.0, n in 1u64..5000) {
            let period = 1.0 / rate;
            let mut d = Decimator::new(hz).unwrap();
            let got = sent(&mut d, 0..n, period);
            let slot = |c: u64| (c as f64 * period * hz + 1e-6).floor() as u64;
            let mut slots: Vec<u64> = (0..n).map(slot).collect();
            slots.dedup();
            prop_assert_eq!(got.len(), slots.len());
            // each the first cycle of its slot
            for &c in &got {
                prop_assert!(c == 0 || slot(c - 1) < slot(c));
            }
        }
    }
}
