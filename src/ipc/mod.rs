//! The iceoryx2 contract between finforced and the processes that attach to it (finlog,
//! finctl). Every service name is here:
//!
//! | service | pattern | payload | who |
//! |---|---|---|---|
//! | `finforce/state` | publish-subscribe | [`CycleState`] (schema [`SCHEMA_VERSION`]) | finforced publishes every cycle |
//! | `finforce/state-ready` | event | - | finforced notifies after each sample; subscribers that sleep wait on it ([`subscriber`]) |
//! | `finforce/view` | publish-subscribe | [`CycleState`], as the control thread stamped it | finforced's relay thread forwards every sample of `finforce/state` ([`relay`]); finctl and the bridge attach here |
//! | `finforce/view-ready` | event | - | the relay notifies after each sample it forwards |
//! | `finforce/log-progress` | publish-subscribe | [`progress::LogProgress`] | each finlog reports the cycles it has taken; a lock-step finforced waits for a logger that trails ([`progress`]) |
//! | `finforce/command` | request-response | [`command_service::CommandRequest`] -> [`command_service::CommandReply`] (version [`command_service::COMMAND_VERSION`]) | finctl asks, finforced's main thread answers |
//!
//! iceoryx2 creates its shared memory 0600: only processes of the daemon's own user can
//! attach (on the vehicle `sudo -u finforce finctl ...`). Nodes are created with signal
//! handling disabled (iceoryx2 would otherwise take SIGTERM from signal-hook). The publisher
//! never blocks: a subscriber that does not keep up loses its oldest samples (safe overflow),
//! which it sees as a gap in the cycle counter. Only a lock-step daemon (tests, the demo),
//! before a cycle, waits for a logger that trails by half its buffer ([`progress`]).
//!
//! Two feeds of the same states ([`Feed`]): a subscriber that arrives while the control thread
//! runs costs that thread the new connection in its next publish (shared-memory segments
//! opened and mapped, a socket connected, about 100 allocations: 150-210 us here), and its
//! leave as much. So only finlog, which starts before the daemon (its unit orders it so) and
//! needs every sample soonest, attaches to `finforce/state` itself; every viewer that comes
//! and goes (finctl status, attach, echo; the zenoh bridge) attaches to `finforce/view`, whose
//! publisher is the daemon's relay thread: the control thread never sees it.
//!
//! Every port is of finforce's own service variant, [`Service`] (`ipc::Service` in all that
//! iceoryx2 shares between processes; each loan's small shared state from a pool the control
//! thread fills before its loop, so that its publish allocates nothing: `pool_rc`).

pub mod audit;
pub mod command_service;
pub mod config_feed;
pub mod desk;
pub mod dir;
pub mod estop;
pub mod latency;
pub mod launch;
pub mod pace;
pub mod pool_rc;
pub mod progress;
pub mod relay;
pub mod sender;
pub mod service;
pub mod subscriber;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::prelude::*;
use thiserror::Error;

pub use crate::contract::{CycleState, LinkSample, SCHEMA_VERSION};
use crate::daemon::cycle::Publisher;
pub use service::Service;
pub use subscriber::{Receive, StateSubscriber};

/// The state service.
pub const STATE_SERVICE: &str = "finforce/state";
/// The event raised after each state sample (for subscribers that sleep until the next one).
pub const STATE_EVENT: &str = "finforce/state-ready";
/// The viewers' copy of the state service, published by the daemon's relay thread.
pub const VIEW_SERVICE: &str = "finforce/view";
/// The event raised after each sample of [`VIEW_SERVICE`].
pub const VIEW_EVENT: &str = "finforce/view-ready";

/// Which of the daemon's two feeds of the same states a port is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feed {
    /// `finforce/state`, published by the control thread: finlog's.
    Direct,
    /// `finforce/view`, every sample forwarded by the relay thread: the viewers'.
    View,
}

impl Feed {
    /// The publish-subscribe service's name.
    pub fn service(self) -> &'static str {
        match self {
            Self::Direct => STATE_SERVICE,
            Self::View => VIEW_SERVICE,
        }
    }

    /// The event service's name.
    pub fn event(self) -> &'static str {
        match self {
            Self::Direct => STATE_EVENT,
            Self::View => VIEW_EVENT,
        }
    }
}
/// Samples a subscriber can hold (5 s at 400 Hz: a logger that stalls for a file rotation or a
/// slow disk, or trails a lock-step daemon in the emulated VM, loses nothing; 8 subscribers'
/// buffers are about 18 MB of shared memory).
pub const STATE_BUFFER: usize = 2000;
/// Subscribers the state service admits.
pub const MAX_SUBSCRIBERS: usize = 8;

/// What went wrong with the shared memory.
#[derive(Debug, Error)]
pub enum IpcError {
    /// No daemon publishes.
    #[error(
        "no finforced is running for this user (no finforce/* service); on the vehicle the \
         daemon runs as user finforce: attach as that user (`sudo -u finforce ...`)"
    )]
    NoDaemon,
    /// A daemon runs, but as another user: its shared memory is 0600.
    #[error(
        "finforced runs as another user and its shared memory is private to it (0600): attach \
         as that user (`sudo -u finforce ...`)"
    )]
    OtherUser,
    /// iceoryx2's directory belongs to another user although no finforced runs as that user:
    /// a process of that user (root running `finctl status`, say) left it behind.
    #[error(
        "{path} belongs to uid {uid} and no finforced runs as that user: a process of that \
         user (for example `sudo finctl status`) left iceoryx2's directory behind, and nobody \
         else can use it; remove it (`sudo rm -rf {path}`) and start again"
    )]
    ForeignDirectory {
        /// The directory.
        path: String,
        /// Its owner.
        uid: u32,
    },
    /// iceoryx2's directory cannot be used (`dir`).
    #[error("iceoryx2's directory: {why}")]
    Directory {
        /// What is wrong, naming the directory.
        why: String,
    },
    /// The daemon did not answer a command in time.
    #[error("finforced did not answer within {seconds} s (is its control loop running?)")]
    Timeout {
        /// How long we waited.
        seconds: f64,
    },
    /// Any other iceoryx2 failure.
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx {
        /// What was being done.
        what: &'static str,
        /// iceoryx2's reason.
        detail: String,
    },
}

pub(crate) fn iox<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::Iceoryx {
        what,
        detail: format!("{e:?}"),
    }
}

/// A node named `name`, with iceoryx2's own signal handling off and its logging quiet.
pub fn node(name: &str) -> Result<Node<Service>, IpcError> {
    set_log_level_from_env_or(LogLevel::Error);
    let name = NodeName::new(name).map_err(iox("node name"))?;
    let config = dir::config()?;
    NodeBuilder::new()
        .name(&name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Service>()
        .map_err(|e| {
            // another user's iceoryx2 directories (0750, files 0600) refuse even a new node;
            // iceoryx2 reports that as an internal error, so look for ourselves
            let denied = dir::dir().is_ok_and(|d| {
                std::fs::read_dir(d.join("nodes"))
                    .is_err_and(|e| e.kind() == std::io::ErrorKind::PermissionDenied)
            });
            if denied || format!("{e:?}").contains("Permission") {
                permission_error()
            } else {
                iox("create node")(e)
            }
        })
}

/// Remove what processes that died (SIGKILL) left registered in iceoryx2's directory.
pub(crate) fn clean_dead_nodes() {
    let Ok(config) = dir::config() else { return };
    let _ = Node::<Service>::list(&config, |state| {
        if let iceoryx2::node::NodeState::<Service>::Dead(view) = state {
            let _ = view.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
}

/// Another user's iceoryx2 files refused us: a daemon of that user, or a directory left behind.
fn permission_error() -> IpcError {
    use std::os::unix::fs::MetadataExt;
    // /proc/self belongs to this process's effective user
    let Ok(me) = std::fs::metadata("/proc/self").map(|m| m.uid()) else {
        return IpcError::OtherUser;
    };
    // iceoryx2's own directories in ours (ours may well be another user's: root's, the
    // service user's)
    let Ok(root) = dir::dir() else {
        return IpcError::OtherUser;
    };
    let foreign = ["nodes", "services"].iter().find_map(|p| {
        let p = root.join(p);
        let uid = std::fs::metadata(&p).ok()?.uid();
        (uid != me).then(|| (p.display().to_string(), uid))
    });
    match foreign {
        Some((path, uid)) if !finforced_runs_as(uid) => IpcError::ForeignDirectory { path, uid },
        _ => IpcError::OtherUser,
    }
}

/// Whether a process named `finforced` runs as user `uid` (from `/proc/*/status`).
fn finforced_runs_as(uid: u32) -> bool {
    match estop::daemons() {
        Some(d) => d.iter().any(|p| p.uid == uid),
        None => true, // cannot tell: say what is most likely
    }
}

pub(crate) type StateService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, CycleState, ()>;

pub(crate) fn state_builder(
    node: &Node<Service>,
    feed: Feed,
) -> Result<iceoryx2::service::builder::publish_subscribe::Builder<CycleState, (), Service>, IpcError>
{
    let name = ServiceName::new(feed.service()).map_err(iox("service name"))?;
    Ok(node
        .service_builder(&name)
        .publish_subscribe::<CycleState>()
        .max_publishers(1)
        .max_subscribers(MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(STATE_BUFFER)
        .history_size(1)
        .enable_safe_overflow(true))
}

pub(crate) type EventService = iceoryx2::service::port_factory::event::PortFactory<Service>;

pub(crate) fn event_builder(
    node: &Node<Service>,
    feed: Feed,
) -> Result<iceoryx2::service::builder::event::Builder<Service>, IpcError> {
    let name = ServiceName::new(feed.event()).map_err(iox("service name"))?;
    Ok(node
        .service_builder(&name)
        .event()
        .max_notifiers(1)
        .max_listeners(MAX_SUBSCRIBERS))
}

/// finforced's side: publishes each cycle's state and raises the event; never blocks.
pub struct StatePublisher {
    _node: Node<Service>,
    _service: StateService,
    _events: EventService,
    publisher: IoxPublisher<Service, CycleState, ()>,
    notifier: Notifier<Service>,
    /// Samples that could not be loaned or sent.
    pub failed: u64,
    /// Samples sent.
    pub sent: u64,
    /// Events that could not be raised.
    pub notify_failed: u64,
    /// Lock-step: the loggers it waits for.
    pace: Option<progress::LoggerPace>,
}

impl StatePublisher {
    /// Create `finforce/state` and its publisher (on the thread that will publish: iceoryx2's
    /// ports are not `Send`): the control thread's.
    pub fn create() -> Result<Self, IpcError> {
        Self::create_for(Feed::Direct)
    }

    /// Create `feed`'s service and its publisher, on the thread that will publish.
    pub fn create_for(feed: Feed) -> Result<Self, IpcError> {
        // this thread's loans take their shared state from a pool, filled here, before the loop
        pool_rc::reserve(pool_rc::POOL_BLOCKS);
        let node = node(match feed {
            Feed::Direct => "finforced",
            Feed::View => "finforced-relay",
        })?;
        let service = state_builder(&node, feed)?
            .open_or_create()
            .map_err(iox(match feed {
                Feed::Direct => "create finforce/state",
                Feed::View => "create finforce/view",
            }))?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(iox("create publisher"))?;
        let events = event_builder(&node, feed)?
            .open_or_create()
            .map_err(iox(match feed {
                Feed::Direct => "create finforce/state-ready",
                Feed::View => "create finforce/view-ready",
            }))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(iox("create notifier"))?;
        Ok(Self {
            _node: node,
            _service: service,
            _events: events,
            publisher,
            notifier,
            failed: 0,
            sent: 0,
            notify_failed: 0,
            pace: None,
        })
    }

    /// Lock-step only: wait for the loggers before each cycle ([`progress`]), giving one up
    /// after `wait` without progress. Made on the control thread, as the publisher is.
    pub fn pace_loggers(&mut self, wait: std::time::Duration) -> Result<(), IpcError> {
        self.pace = Some(progress::LoggerPace::create(wait)?);
        Ok(())
    }

    /// What the waits for the loggers came to (`None` unless [`Self::pace_loggers`]).
    pub fn pace_stats(&self) -> Option<progress::PaceStats> {
        self.pace.as_ref().map(|p| p.stats)
    }

    /// Send `s` with the stamp it has (`published_mono_ns`), then raise the event.
    pub fn forward(&mut self, s: &CycleState) {
        self.send(s, false);
    }

    /// Connect the subscribers that came since the last send, handing each the service's
    /// history (the last state): a finctl that attaches while the daemon is held (a
    /// lock-step daemon waiting for its logger) still sees where it stands.
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.publisher.update_connections();
    }

    fn send(&mut self, s: &CycleState, stamp: bool) {
        let Ok(sample) = self.publisher.loan_uninit() else {
            self.failed += 1;
            return;
        };
        // one copy, into shared memory; the stamp is written in place just before the send
        let mut sample = sample.write_payload(*s);
        if stamp {
            sample.payload_mut().published_mono_ns = crate::daemon::rt::monotonic_now_ns();
        }
        match sample.send() {
            Ok(_) => self.sent += 1,
            Err(_) => self.failed += 1,
        }
        // a few atomics; a datagram only to a listener that consumed the previous event (one
        // that waits), none to one that polls (`subscriber`)
        if self.notifier.notify().is_err() {
            self.notify_failed += 1;
        }
    }
}

impl Publisher for StatePublisher {
    /// Send `s`, stamped with the time of the send.
    fn publish(&mut self, s: &CycleState) {
        self.send(s, true);
    }

    fn keep_pace(&mut self, next: u64, now: &dyn Fn() -> bool) {
        if let Some(p) = &mut self.pace {
            p.keep_pace(next, now);
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The state service admits one publisher: the tests of this binary that create it take
    /// turns.
    pub(crate) static PUBLISHING: std::sync::Mutex<()> = std::sync::Mutex::new(());

    #[test]
    fn published_states_arrive_in_order_and_a_slow_reader_sees_gaps_only() {
        let _one = PUBLISHING.lock().unwrap_or_else(|e| e.into_inner());
        let mut p = StatePublisher::create().unwrap();
        let sub = StateSubscriber::open("finforce-test", Feed::Direct).unwrap();
        for k in 0..10u64 {
            p.publish(&CycleState {
                cycle: k,
                schema: SCHEMA_VERSION,
                ..CycleState::default()
            });
        }
        let mut got = vec![];
        sub.drain(&mut got).unwrap();
        assert_eq!(
            got.iter().map(|s| s.cycle).collect::<Vec<_>>(),
            (0..10).collect::<Vec<_>>()
        );
        // more than the buffer without reading: the publisher never blocks; the oldest go
        for k in 10..(10 + 2 * STATE_BUFFER as u64) {
            p.publish(&CycleState {
                cycle: k,
                ..CycleState::default()
            });
        }
        assert_eq!(p.failed, 0);
        got.clear();
        sub.drain(&mut got).unwrap();
        assert_eq!(got.len(), STATE_BUFFER);
        assert_eq!(got.last().unwrap().cycle, 9 + 2 * STATE_BUFFER as u64);
        assert!(got.windows(2).all(|w| w[1].cycle == w[0].cycle + 1));
    }
}
