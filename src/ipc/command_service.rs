//! `finforce/command`: operator commands over iceoryx2 request-response, one explicit reply per
//! request (accepted, with the configuration generation and the first cycle it applies to; or
//! rejected, with the reason). The wire types are fixed-size `#[repr(C)]` ([`CommandRequest`],
//! [`CommandReply`]); [`Command`] is the typed form the daemon decides on
//! (`daemon::command`). The daemon's main thread polls the [`CommandServer`] without blocking;
//! the control thread never sees a request, only the parameters it produces.

use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;

use super::sender::Sender;
use super::{iox, node, IpcError, Service};
use crate::contract::controller_of;
use crate::contract::LinkMode;
use crate::control::excitation::{ExcitationConfig, Signal};
use crate::control::model::{Estimates, Identified, LinkEstimates};
use crate::control::spring::RestPoint;
use crate::daemon::command::{Command, LinkChange, Rejected, SwimChange};
use crate::daemon::ident::IdentConfig;
use crate::model::N_LINKS;

/// The command service.
pub const COMMAND_SERVICE: &str = "finforce/command";
/// Bumped on every change of the wire types.
pub const COMMAND_VERSION: u32 = 3;
/// The longest a request may live (its expiry from when it was sent), ms.
pub const MAX_LIFETIME_MS: u64 = 60_000;
/// Clients the service admits at once.
pub const MAX_CLIENTS: usize = 8;
/// "Keep the running value" in the `mode` and `controller` fields.
pub const KEEP: u8 = 0xFF;

const KIND_SET: u8 = 1;
const KIND_SWIM: u8 = 2;
const KIND_ESTOP: u8 = 3;
const KIND_RESET: u8 = 4;
const KIND_IDENT: u8 = 5;
const KIND_ESTIMATES: u8 = 6;

/// Values of an ident request: amp, f0, f1, amp_f1, step, duration, max excursion.
const IDENT_FIELDS: usize = 7;
/// Values of an estimates request: the five hydraulic ones (required), then the overlap,
/// spool bandwidth and damping, Coulomb friction.
const ESTIMATE_FIELDS: usize = 9;

/// Indices into [`CommandRequest::values`] of a set-link request.
const SET_FIELDS: usize = 7;

/// A request on the wire (and, as JSON, over zenoh: `finforce::remote`).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("finforce::CommandRequest")]
pub struct CommandRequest {
    /// [`COMMAND_VERSION`].
    pub version: u32,
    /// 1 set link, 2 swim, 3 e-stop, 4 reset, 5 ident, 6 estimates.
    pub kind: u8,
    /// Set: the link, 1-based. Reset: the link mask.
    pub link: u8,
    /// Set: the mode code (the DBC's `Mode` table) or [`KEEP`]. Ident: the signal code.
    pub mode: u8,
    /// Set: the controller index (`ControllerKind::ALL`) or [`KEEP`].
    pub controller: u8,
    /// Bit i: `values[i]` is given.
    pub present: u32,
    /// Padding.
    pub _pad: u32,
    /// Set: ks N/m, x0 mm, x0 amplitude mm, x0 frequency Hz, force N, position mm, the rest
    /// point's code (`RestPoint::code`).
    /// Swim: frequency Hz, amplitude deg x4, phase deg x4.
    /// Ident: amplitude, f0 Hz, f1 Hz, amplitude at f1, step s, duration s, excursion mm.
    /// Estimates: area m^2, Kt, Ps Pa, volume m^3, bulk modulus Pa, overlap, spool Hz, spool
    /// damping, Coulomb friction N.
    pub values: [f64; 9],
    /// The sending client's session: random, one per client ([`CommandClient`] stamps it).
    pub session: u64,
    /// The request's number in its session, from 1; the daemon takes each number once.
    pub seq: u64,
    /// When the daemon stops taking it, [`stamp_ms`] (a recorded request cannot be replayed
    /// later).
    pub expires_ms: u64,
    /// Bytes of `origin` used.
    pub origin_len: u32,
    /// Padding.
    pub _pad2: u32,
    /// Who the sender forwards for (the bridge: the remote operator's zenoh user), UTF-8;
    /// empty from a local finctl.
    pub origin: [u8; ORIGIN_LEN],
}

/// Longest remote user name a request carries, bytes.
pub const ORIGIN_LEN: usize = 32;

/// Longest reason a reply carries, bytes.
pub const REASON_LEN: usize = 240;

/// What ends a reason cut to [`REASON_LEN`].
const CUT: &str = "...";

/// A reply on the wire.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("finforce::CommandReply")]
pub struct CommandReply {
    /// [`COMMAND_VERSION`].
    pub version: u32,
    /// 1 accepted, 0 rejected.
    pub accepted: u8,
    /// Padding.
    pub _pad: [u8; 3],
    /// Configuration generation in force once it applied.
    pub generation: u64,
    /// The first cycle it applies to.
    pub cycle: u64,
    /// Bytes of `reason` used.
    pub reason_len: u32,
    /// Why it was rejected (UTF-8), or a note on acceptance.
    pub reason: [u8; REASON_LEN],
}

impl CommandReply {
    /// Accepted: applies from `cycle` with configuration `generation`.
    pub fn accepted(generation: u64, cycle: u64, note: &str) -> Self {
        Self::new(true, generation, cycle, note)
    }

    /// Rejected: nothing changed.
    pub fn rejected(generation: u64, cycle: u64, reason: &str) -> Self {
        Self::new(false, generation, cycle, reason)
    }

    fn new(accepted: bool, generation: u64, cycle: u64, text: &str) -> Self {
        let mut reason = [0u8; REASON_LEN];
        // cut at a character boundary, and say so: a text longer than the reply ends in "..."
        // (finforced's log has every note whole)
        let fits = text.len() <= REASON_LEN;
        let mut n = if fits {
            text.len()
        } else {
            REASON_LEN - CUT.len()
        };
        while !text.is_char_boundary(n) {
            n -= 1;
        }
        reason[..n].copy_from_slice(&text.as_bytes()[..n]);
        if !fits {
            reason[n..n + CUT.len()].copy_from_slice(CUT.as_bytes());
            n += CUT.len();
        }
        Self {
            version: COMMAND_VERSION,
            accepted: u8::from(accepted),
            _pad: [0; 3],
            generation,
            cycle,
            reason_len: n as u32,
            reason,
        }
    }

    /// Was it accepted?
    pub fn is_accepted(&self) -> bool {
        self.accepted == 1
    }

    /// The reason or note.
    pub fn reason(&self) -> &str {
        let n = (self.reason_len as usize).min(REASON_LEN);
        std::str::from_utf8(&self.reason[..n]).unwrap_or("(reason not UTF-8)")
    }
}

/// A 0-based link as the wire's 1-based one; out-of-range links go as 0 or 255, for the
/// daemon to name.
fn wire_link(link: usize) -> u8 {
    link.checked_add(1)
        .map_or(0, |l| u8::try_from(l).unwrap_or(u8::MAX))
}

fn opt(present: u32, i: usize, v: &[f64]) -> Option<f64> {
    (present & (1 << i) != 0).then(|| v[i])
}

impl CommandRequest {
    /// Whether it asks for the e-stop (whatever else it holds).
    pub fn is_estop(&self) -> bool {
        self.kind == KIND_ESTOP
    }

    /// Say whom it is forwarded for (a remote operator's user name); `false`, nothing set,
    /// when the name is longer than [`ORIGIN_LEN`] bytes.
    pub fn set_origin(&mut self, who: &str) -> bool {
        let Some(dst) = self.origin.get_mut(..who.len()) else {
            return false;
        };
        dst.copy_from_slice(who.as_bytes());
        self.origin[who.len()..].fill(0);
        self.origin_len = who.len() as u32;
        true
    }

    /// Whom it is forwarded for (`None`: a local sender, or a length or text that is not
    /// valid).
    pub fn origin(&self) -> Option<&str> {
        let n = usize::try_from(self.origin_len).ok()?;
        std::str::from_utf8(self.origin.get(..n)?)
            .ok()
            .filter(|s| !s.is_empty())
    }

    /// The wire form of a command.
    pub fn encode(c: &Command) -> Self {
        let mut r = Self {
            version: COMMAND_VERSION,
            mode: KEEP,
            controller: KEEP,
            ..Self::default()
        };
        match c {
            Command::SetLink { link, change: ch } => r.encode_set(*link, ch),
            Command::Swim(s) => r.encode_swim(s),
            Command::Ident { link, exp: e } => r.encode_ident(*link, e),
            Command::Estimates { link, est: e } => r.encode_estimates(*link, e),
            Command::EStop => r.kind = KIND_ESTOP,
            Command::Reset { mask } => {
                r.kind = KIND_RESET;
                r.link = *mask;
            }
        }
        r
    }

    /// The typed command, or why it cannot be one. An e-stop is an e-stop whatever its version
    /// or its other fields hold: a finctl of another release, or a garbled request, still
    /// stops the tail.
    pub fn decode(&self) -> Result<Command, Rejected> {
        let bad = |what: String| Err(Rejected::Malformed(what));
        if self.is_estop() {
            return Ok(Command::EStop);
        }
        if self.version != COMMAND_VERSION {
            return bad(format!(
                "command version {} (this finforced speaks {COMMAND_VERSION}): use the finctl \
                 of the same release",
                self.version
            ));
        }
        let v = &self.values;
        let p = self.present;
        match self.kind {
            KIND_SET => self.decode_set(),
            KIND_SWIM if p >> (1 + 2 * N_LINKS) != 0 => {
                bad(format!("swim: unknown value bits {p:#x}"))
            }
            KIND_SWIM => Ok(Command::Swim(SwimChange {
                freq_hz: opt(p, 0, v),
                amp_deg: std::array::from_fn(|n| opt(p, 1 + n, v)),
                phase_deg: std::array::from_fn(|n| opt(p, 1 + N_LINKS + n, v)),
            })),
            KIND_IDENT | KIND_ESTIMATES => self.decode_link_data(),
            KIND_ESTOP => Ok(Command::EStop),
            KIND_RESET => Ok(Command::Reset { mask: self.link }),
            k => bad(format!("unknown command kind {k}")),
        }
    }
}

impl CommandRequest {
    /// Value `i`, marked present, when `v` is given.
    fn put(&mut self, i: usize, v: Option<f64>) {
        if let Some(v) = v {
            self.values[i] = v;
            self.present |= 1 << i;
        }
    }

    /// Values `0..N` from `vs`, each one that is given.
    fn put_all<const N: usize>(&mut self, vs: [Option<f64>; N]) {
        for (i, v) in vs.into_iter().enumerate() {
            self.put(i, v);
        }
    }

    /// A set-link request's fields.
    fn encode_set(&mut self, link: usize, ch: &LinkChange) {
        self.put_all([
            ch.ks_n_per_m,
            ch.x0_mm,
            ch.x0_amp_mm,
            ch.x0_freq_hz,
            ch.force_n,
            ch.position_mm,
            ch.x0.map(|r| f64::from(r.code())),
        ]);
        self.kind = KIND_SET;
        self.link = wire_link(link);
        self.mode = ch.mode.map_or(KEEP, LinkMode::code);
        self.controller = ch.controller.map_or(KEEP, crate::contract::controller_code);
    }

    /// A swim request's fields: the frequency, then every link's amplitude, then every
    /// link's phase.
    fn encode_swim(&mut self, s: &SwimChange) {
        self.put(0, s.freq_hz);
        for n in 0..N_LINKS {
            self.put(1 + n, s.amp_deg[n]);
            self.put(1 + N_LINKS + n, s.phase_deg[n]);
        }
        self.kind = KIND_SWIM;
    }

    /// An ident request's fields, the signal in `mode`.
    fn encode_ident(&mut self, link: usize, e: &IdentConfig) {
        self.put_all([
            Some(e.excitation.amp),
            Some(e.excitation.f0_hz),
            Some(e.excitation.f1_hz),
            e.excitation.amp_f1,
            Some(e.excitation.step_s),
            Some(e.excitation.duration_s),
            Some(e.max_excursion_mm),
        ]);
        self.kind = KIND_IDENT;
        self.link = wire_link(link);
        self.mode = e.excitation.signal.code();
    }

    /// An estimates request's fields.
    fn encode_estimates(&mut self, link: usize, e: &LinkEstimates) {
        self.put_all([
            Some(e.hydraulics.area_m2),
            Some(e.hydraulics.kt),
            Some(e.hydraulics.ps_pa),
            Some(e.hydraulics.volume_m3),
            Some(e.hydraulics.bulk_modulus_pa),
            e.identified.dead_zone,
            e.identified.spool_hz,
            e.identified.spool_damping,
            e.identified.coulomb_n,
        ]);
        self.kind = KIND_ESTIMATES;
        self.link = wire_link(link);
    }

    /// A set-link request: its link, its value bits, its mode and controller codes.
    fn decode_set(&self) -> Result<Command, Rejected> {
        let bad = |what: String| Err(Rejected::Malformed(what));
        let (v, p) = (&self.values, self.present);
        if self.link == 0 || usize::from(self.link) > N_LINKS {
            return Err(Rejected::UnknownLink {
                link: usize::from(self.link),
            });
        }
        if p >> SET_FIELDS != 0 {
            return bad(format!("set: unknown value bits {p:#x}"));
        }
        let mode = match self.mode {
            KEEP => None,
            m => match LinkMode::from_code(m) {
                Some(m) => Some(m),
                None => return bad(format!("unknown mode code {m}")),
            },
        };
        let controller = match self.controller {
            KEEP => None,
            c => match controller_of(c) {
                Some(k) => Some(k),
                None => return bad(format!("unknown controller code {c}")),
            },
        };
        let x0 = match opt(p, 6, v) {
            None => None,
            Some(c) => match (c.fract() == 0.0 && (0.0..256.0).contains(&c))
                .then(|| RestPoint::from_code(c as u8))
                .flatten()
            {
                Some(r) => Some(r),
                None => return bad(format!("unknown rest-point code {c}")),
            },
        };
        Ok(Command::SetLink {
            link: usize::from(self.link) - 1,
            change: LinkChange {
                mode,
                controller,
                ks_n_per_m: opt(p, 0, v),
                x0_mm: opt(p, 1, v),
                x0_amp_mm: opt(p, 2, v),
                x0_freq_hz: opt(p, 3, v),
                force_n: opt(p, 4, v),
                position_mm: opt(p, 5, v),
                x0,
            },
        })
    }

    fn decode_link_data(&self) -> Result<Command, Rejected> {
        let bad = |what: String| Err(Rejected::Malformed(what));
        if self.link == 0 || usize::from(self.link) > N_LINKS {
            return Err(Rejected::UnknownLink {
                link: usize::from(self.link),
            });
        }
        let link = usize::from(self.link) - 1;
        let (v, p) = (&self.values, self.present);
        let need = |i: usize, name: &str| {
            opt(p, i, v).ok_or_else(|| Rejected::Malformed(format!("{name} missing")))
        };
        if self.kind == KIND_IDENT {
            if p >> IDENT_FIELDS != 0 {
                return bad(format!("ident: unknown value bits {p:#x}"));
            }
            let Some(signal) = Signal::ALL.get(usize::from(self.mode)).copied() else {
                return bad(format!("unknown signal code {}", self.mode));
            };
            return Ok(Command::Ident {
                link,
                exp: IdentConfig {
                    excitation: ExcitationConfig {
                        signal,
                        amp: need(0, "ident amp")?,
                        f0_hz: need(1, "ident f0_hz")?,
                        f1_hz: need(2, "ident f1_hz")?,
                        amp_f1: opt(p, 3, v),
                        step_s: need(4, "ident step_s")?,
                        duration_s: need(5, "ident duration_s")?,
                    },
                    max_excursion_mm: need(6, "ident max_excursion_mm")?,
                    // the daemon sets it from the running mode
                    then: LinkMode::Off,
                },
            });
        }
        if p >> ESTIMATE_FIELDS != 0 {
            return bad(format!("estimates: unknown value bits {p:#x}"));
        }
        Ok(Command::Estimates {
            link,
            est: LinkEstimates {
                hydraulics: Estimates {
                    area_m2: need(0, "estimates area_m2")?,
                    kt: need(1, "estimates kt")?,
                    ps_pa: need(2, "estimates ps_pa")?,
                    volume_m3: need(3, "estimates volume_m3")?,
                    bulk_modulus_pa: need(4, "estimates bulk_modulus_pa")?,
                },
                identified: Identified {
                    dead_zone: opt(p, 5, v),
                    spool_hz: opt(p, 6, v),
                    spool_damping: opt(p, 7, v),
                    coulomb_n: opt(p, 8, v),
                },
            },
        })
    }
}

type CommandService = iceoryx2::service::port_factory::request_response::PortFactory<
    Service,
    CommandRequest,
    (),
    CommandReply,
    (),
>;

fn command_builder(
    node: &Node<Service>,
) -> Result<
    iceoryx2::service::builder::request_response::Builder<
        CommandRequest,
        (),
        CommandReply,
        (),
        Service,
    >,
    IpcError,
> {
    let name = ServiceName::new(COMMAND_SERVICE).map_err(iox("service name"))?;
    Ok(node
        .service_builder(&name)
        .request_response::<CommandRequest, CommandReply>()
        .max_servers(1)
        .max_clients(MAX_CLIENTS)
        .max_active_requests_per_client(2)
        .enable_fire_and_forget_requests(false))
}

/// finforced's side, polled by its main thread.
pub struct CommandServer {
    _node: Node<Service>,
    _service: CommandService,
    server: Server<Service, CommandRequest, (), CommandReply, ()>,
}

/// A received request that still owes its reply.
pub struct Incoming {
    req: ActiveRequest<Service, CommandRequest, (), CommandReply, ()>,
    from: Sender,
}

impl Incoming {
    /// The request as sent.
    pub fn request(&self) -> &CommandRequest {
        self.req.payload()
    }

    /// Who sent it.
    pub fn sender(&self) -> &Sender {
        &self.from
    }

    /// Is the client still waiting?
    pub fn is_connected(&self) -> bool {
        self.req.is_connected()
    }

    /// Answer it.
    pub fn reply(self, r: &CommandReply) -> Result<(), IpcError> {
        self.req.send_copy(*r).map_err(iox("reply"))
    }
}

impl CommandServer {
    /// Create the service and its one server (finforced, on the thread that polls it).
    pub fn create() -> Result<Self, IpcError> {
        let node = node("finforced-command")?;
        let mut service = command_builder(&node)?.open_or_create();
        // a client of a process killed with SIGKILL keeps the last daemon's service marked for
        // destruction until its dead node is cleaned up: clean, then once more
        if service.is_err() {
            super::clean_dead_nodes();
            service = command_builder(&node)?.open_or_create();
        }
        let service = service.map_err(iox("create finforce/command"))?;
        let server = service
            .server_builder()
            .create()
            .map_err(iox("create server"))?;
        Ok(Self {
            _node: node,
            _service: service,
            server,
        })
    }

    /// The next request, if one is queued; never blocks.
    pub fn receive(&self) -> Result<Option<Incoming>, IpcError> {
        let Some(req) = self.server.receive().map_err(iox("receive a command"))? else {
            return Ok(None);
        };
        let from = Sender::of(self.pid_of(req.origin()), req.payload().origin());
        Ok(Some(Incoming { req, from }))
    }

    /// The process whose client sent a request (from the service's list of clients).
    fn pid_of(&self, client: iceoryx2::identifiers::UniqueClientId) -> Option<i32> {
        use iceoryx2::service::port_factory::PortFactory;
        let mut node = None;
        self._service.dynamic_config().list_clients(|c| {
            if c.client_id == client {
                node = Some(c.node_id);
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        node?.pid::<Service>().ok().map(|p| p.value())
    }
}

/// finctl's side. Every request it sends is stamped with its session, the next sequence
/// number and an expiry (see [`CommandRequest::seq`]).
pub struct CommandClient {
    node: Node<Service>,
    _service: CommandService,
    client: Client<Service, CommandRequest, (), CommandReply, ()>,
    session: u64,
    seq: std::cell::Cell<u64>,
}

/// A random session number (never 0).
fn new_session() -> u64 {
    use std::io::Read;
    let mut b = [0u8; 8];
    let random = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b));
    let n = match random {
        Ok(()) => u64::from_le_bytes(b),
        // no /dev/urandom: distinct enough between the clients of one computer
        Err(_) => {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64);
            t ^ (u64::from(std::process::id()) << 40)
        }
    };
    n.max(1)
}

/// The clock of a request's expiry, ms: `CLOCK_BOOTTIME`, which every process of this
/// computer shares and which never steps back (a wall clock set back would make a forgotten
/// session's recorded requests young again). Stamps never leave this computer: the bridge
/// stamps what it forwards. 0 when the clock cannot be read: every expiry is then refused.
pub fn stamp_ms() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through the pointer, which is valid for it.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_BOOTTIME, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64).saturating_mul(1000) + ts.tv_nsec as u64 / 1_000_000
}

/// Unix time now, ms (0 before 1970), for the audit's records.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl CommandClient {
    /// Connect to a running daemon's command service.
    pub fn open(name: &str) -> Result<Self, IpcError> {
        let node = node(name)?;
        let service = command_builder(&node)?.open().map_err(|e| {
            use iceoryx2::service::builder::request_response::RequestResponseOpenError as E;
            match e {
                E::DoesNotExist => IpcError::NoDaemon,
                E::InsufficientPermissions => IpcError::OtherUser,
                E::IncompatibleRequestOrResponseType => IpcError::Iceoryx {
                    what: "open finforce/command",
                    detail: "finctl and finforced are different releases".into(),
                },
                e => IpcError::Iceoryx {
                    what: "open finforce/command",
                    detail: format!("{e:?}"),
                },
            }
        })?;
        let client = service
            .client_builder()
            .create()
            .map_err(iox("create client"))?;
        Ok(Self {
            node,
            _service: service,
            client,
            session: new_session(),
            seq: std::cell::Cell::new(0),
        })
    }

    /// Send one command and wait up to `timeout` for the daemon's reply.
    pub fn call(&self, cmd: &Command, timeout: Duration) -> Result<CommandReply, IpcError> {
        self.call_raw(&CommandRequest::encode(cmd), timeout)
    }

    /// Send a wire request (a forwarded one, or a malformed one from a test), stamped with
    /// this client's session, its next number, and an expiry `timeout` from now.
    pub fn call_raw(
        &self,
        req: &CommandRequest,
        timeout: Duration,
    ) -> Result<CommandReply, IpcError> {
        let mut r = *req;
        self.seq.set(self.seq.get() + 1);
        r.session = self.session;
        r.seq = self.seq.get();
        let lifetime = u64::try_from(timeout.as_millis()).unwrap_or(u64::MAX);
        r.expires_ms = stamp_ms().saturating_add(lifetime.min(MAX_LIFETIME_MS));
        self.call_exact(&r, timeout)
    }

    /// Send a wire request exactly as it is, stamps and all (a test replays one).
    pub fn call_exact(
        &self,
        req: &CommandRequest,
        timeout: Duration,
    ) -> Result<CommandReply, IpcError> {
        let end = Instant::now() + timeout;
        // a server that just started may not be connected yet
        let pending = loop {
            let p = self.client.send_copy(*req).map_err(iox("send a command"))?;
            if p.number_of_server_connections() > 0 || Instant::now() >= end {
                break p;
            }
            let _ = self.node.wait(Duration::from_millis(10));
        };
        if pending.number_of_server_connections() == 0 {
            return Err(IpcError::NoDaemon);
        }
        loop {
            if let Some(r) = pending.receive().map_err(iox("receive the reply"))? {
                return Ok(*r.payload());
            }
            if Instant::now() >= end {
                return Err(IpcError::Timeout {
                    seconds: timeout.as_secs_f64(),
                });
            }
            let _ = self.node.wait(Duration::from_millis(1));
        }
    }
}

/// A client of `finforce/command` opened once and kept (the bridge's, `finctl attach`'s): a
/// later command, the e-stop above all, does not pay for opening an iceoryx2 node and service
/// (hundreds of ms on a loaded computer). Reopened when the daemon restarts.
pub struct KeptClient {
    me: String,
    client: Option<CommandClient>,
}

impl KeptClient {
    /// Open now when the daemon runs; otherwise the first request opens it.
    pub fn new(me: &str) -> Self {
        Self {
            me: me.to_string(),
            client: CommandClient::open(me).ok(),
        }
    }

    /// Forward one request. A kept client that reaches no server (the daemon restarted, and
    /// so nothing was delivered) is replaced once; any failure but a late answer drops it.
    pub fn call(
        &mut self,
        req: &CommandRequest,
        timeout: Duration,
    ) -> Result<CommandReply, IpcError> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::force::ControllerKind;

    fn roundtrip(c: Command) {
        assert_eq!(CommandRequest::encode(&c).decode(), Ok(c));
    }

    #[test]
    fn an_unknown_rest_point_code_is_malformed() {
        let mut r = CommandRequest::encode(&Command::SetLink {
            link: 1,
            change: LinkChange {
                x0: Some(RestPoint::Swim),
                ..LinkChange::default()
            },
        });
        for bad in [2.0, 0.5, -1.0, f64::NAN, 1e300] {
            r.values[6] = bad;
            assert!(
                matches!(r.decode(), Err(Rejected::Malformed(m)) if m.contains("rest-point")),
                "{bad}"
            );
        }
    }

    #[test]
    fn every_command_survives_the_wire() {
        roundtrip(Command::EStop);
        roundtrip(Command::Reset { mask: 0b0100 });
        roundtrip(Command::SetLink {
            link: 2,
            change: LinkChange {
                mode: Some(LinkMode::Spring),
                controller: Some(ControllerKind::Slide2),
                ks_n_per_m: Some(20_000.0),
                x0_amp_mm: Some(4.0),
                x0_freq_hz: Some(1.5),
                ..LinkChange::default()
            },
        });
        for x0 in RestPoint::ALL {
            roundtrip(Command::SetLink {
                link: 1,
                change: LinkChange {
                    x0: Some(x0),
                    ..LinkChange::default()
                },
            });
        }
        roundtrip(Command::SetLink {
            link: 0,
            change: LinkChange {
                position_mm: Some(-3.0),
                force_n: Some(12.5),
                x0_mm: Some(1.0),
                ..LinkChange::default()
            },
        });
        let mut s = SwimChange {
            freq_hz: Some(0.8),
            ..SwimChange::default()
        };
        s.amp_deg = [Some(1.0), None, Some(3.0), Some(4.0)];
        s.phase_deg[3] = Some(-90.0);
        roundtrip(Command::Swim(s));
    }

    #[test]
    fn malformed_requests_are_named() {
        let mut r = CommandRequest::encode(&Command::Swim(SwimChange::default()));
        r.version = 7;
        assert!(matches!(r.decode(), Err(Rejected::Malformed(m)) if m.contains("version 7")));
        let mut r = CommandRequest::encode(&Command::EStop);
        r.kind = 9;
        assert!(matches!(r.decode(), Err(Rejected::Malformed(m)) if m.contains("kind 9")));
        let mut r = CommandRequest::encode(&Command::SetLink {
            link: 0,
            change: LinkChange::default(),
        });
        r.link = 0;
        assert_eq!(r.decode(), Err(Rejected::UnknownLink { link: 0 }));
        r.link = 5;
        assert_eq!(r.decode(), Err(Rejected::UnknownLink { link: 5 }));
        // finctl sends `--link 0` as usize::MAX: no overflow, named by the daemon
        let zero = CommandRequest::encode(&Command::SetLink {
            link: usize::MAX,
            change: LinkChange::default(),
        });
        assert_eq!(zero.decode(), Err(Rejected::UnknownLink { link: 0 }));
        r.link = 1;
        r.mode = 5;
        assert!(matches!(r.decode(), Err(Rejected::Malformed(m)) if m.contains("mode code 5")));
        r.mode = KEEP;
        r.controller = ControllerKind::ALL.len() as u8;
        assert!(matches!(r.decode(), Err(Rejected::Malformed(m)) if m.contains("controller")));
    }

    #[test]
    fn an_e_stop_is_latched_whatever_else_it_holds() {
        let garbled = [
            CommandRequest {
                version: 0,
                kind: KIND_ESTOP,
                ..CommandRequest::default()
            },
            CommandRequest {
                version: u32::MAX,
                kind: KIND_ESTOP,
                link: 200,
                mode: 9,
                controller: 77,
                present: u32::MAX,
                _pad: 5,
                values: [f64::NAN; 9],
                session: 0,
                seq: 0,
                expires_ms: 0,
                origin_len: 99,
                _pad2: 1,
                origin: [0xFF; ORIGIN_LEN],
            },
        ];
        for r in garbled {
            assert_eq!(r.decode(), Ok(Command::EStop), "{r:?}");
        }
    }

    #[test]
    fn a_request_names_whom_it_is_forwarded_for() {
        let mut r = CommandRequest::default();
        assert_eq!(r.origin(), None);
        assert!(r.set_origin("op"));
        assert_eq!(r.origin(), Some("op"));
        assert!(!r.set_origin(&"x".repeat(ORIGIN_LEN + 1)));
        assert_eq!(r.origin(), Some("op"), "unchanged");
        assert!(r.set_origin(""));
        assert_eq!(r.origin(), None);
        r.origin_len = ORIGIN_LEN as u32 + 1;
        assert_eq!(r.origin(), None);
    }

    #[test]
    fn replies_carry_their_reason_cut_at_a_character() {
        let r = CommandReply::rejected(3, 10, "link 3: ks_n_per_m = 5e6: must be in [0, 1e5]");
        assert!(!r.is_accepted());
        assert_eq!(r.reason(), "link 3: ks_n_per_m = 5e6: must be in [0, 1e5]");
        let long = "é".repeat(200);
        let r = CommandReply::accepted(1, 2, &long);
        assert!(r.is_accepted());
        // 237 bytes for the text: 118 two-byte characters, then the cut's mark
        assert_eq!(
            r.reason(),
            format!("{}...", "é".repeat((REASON_LEN - 3) / 2))
        );
        assert!(r.reason().len() <= REASON_LEN);
        // exactly full: not cut
        let full = "a".repeat(REASON_LEN);
        assert_eq!(CommandReply::accepted(1, 2, &full).reason(), full);
        let over = "a".repeat(REASON_LEN + 1);
        let r = CommandReply::accepted(1, 2, &over);
        assert_eq!(r.reason().len(), REASON_LEN);
        assert!(r.reason().ends_with("a..."), "{}", r.reason());
    }
}
