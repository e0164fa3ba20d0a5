//! `finforce/config`: the configuration of every generation, as TOML. The
//! desk (finforced's main thread) publishes one whenever it hands a new generation to the loop,
//! and generation 0 at start; the service keeps the last [`CONFIG_HISTORY`] for a subscriber
//! that attaches later. finlog writes each into its MCAP files (`/finforce/config`), and
//! `finsim replay` rebuilds the daemon's parameters of each generation from them, so that a
//! logged run replays through the daemon's own code.
//!
//! Not real time: main thread and finlog only (the TOML text allocates). The payload is
//! fixed-size (`#[repr(C)]`, [`CONFIG_BYTES`] of UTF-8); a configuration that does not fit is
//! refused with its size, never cut.

use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use thiserror::Error;

use super::{iox, node, IpcError, Service, MAX_SUBSCRIBERS};
use crate::daemon::config::Config;

/// The configuration service.
pub const CONFIG_SERVICE: &str = "finforce/config";
/// Largest configuration text, bytes (an annotated configuration without its comments is a
/// few kB).
pub const CONFIG_BYTES: usize = 32 * 1024;
/// Generations kept for a subscriber that attaches later (the one in force and any handed
/// over but not yet applied).
pub const CONFIG_HISTORY: usize = 8;

/// One generation's configuration on the wire.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("finforce::ConfigSample")]
pub struct ConfigSample {
    /// The configuration generation (`CycleState::generation` while it is in force).
    pub generation: u64,
    /// Bytes of `toml` used.
    pub len: u32,
    /// Padding.
    pub _pad: u32,
    /// The configuration as TOML (UTF-8).
    pub toml: [u8; CONFIG_BYTES],
}

/// Why a configuration could not be published or read.
#[derive(Debug, Error)]
pub enum ConfigFeedError {
    /// Its TOML is longer than the payload.
    #[error(
        "configuration generation {generation} is {bytes} bytes as TOML, more than \
         finforce/config carries ({CONFIG_BYTES}): it is not logged, and a replay of this run \
         cannot rebuild it"
    )]
    TooLarge {
        /// The generation.
        generation: u64,
        /// Its size.
        bytes: usize,
    },
    /// It does not serialise (a bug: every configuration does).
    #[error("configuration generation {generation} does not serialise to TOML: {detail}")]
    Serialise {
        /// The generation.
        generation: u64,
        /// toml's reason.
        detail: String,
    },
    /// The shared memory failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// `cfg` (generation `generation`) as the feed carries it and finlog logs it: TOML that
/// [`Config::from_toml`] reads back to the same configuration.
pub fn config_text(generation: u64, cfg: &Config) -> Result<String, ConfigFeedError> {
    toml::to_string(cfg).map_err(|e| ConfigFeedError::Serialise {
        generation,
        detail: e.to_string(),
    })
}

impl ConfigSample {
    /// `cfg` as generation `generation`.
    pub fn new(generation: u64, cfg: &Config) -> Result<Box<Self>, ConfigFeedError> {
        let text = config_text(generation, cfg)?;
        let bytes = text.len();
        if bytes > CONFIG_BYTES {
            return Err(ConfigFeedError::TooLarge { generation, bytes });
        }
        let mut s = Box::new(Self {
            generation,
            len: bytes as u32,
            _pad: 0,
            toml: [0; CONFIG_BYTES],
        });
        s.toml[..bytes].copy_from_slice(text.as_bytes());
        Ok(s)
    }

    /// The TOML text (`None` when the length or the bytes are not valid).
    pub fn text(&self) -> Option<&str> {
        let n = usize::try_from(self.len).ok()?;
        std::str::from_utf8(self.toml.get(..n)?).ok()
    }
}

type ConfigService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, ConfigSample, ()>;

fn builder(
    node: &Node<Service>,
) -> Result<
    iceoryx2::service::builder::publish_subscribe::Builder<ConfigSample, (), Service>,
    IpcError,
> {
    let name = ServiceName::new(CONFIG_SERVICE).map_err(iox("service name"))?;
    Ok(node
        .service_builder(&name)
        .publish_subscribe::<ConfigSample>()
        .max_publishers(1)
        .max_subscribers(MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(CONFIG_HISTORY)
        .history_size(CONFIG_HISTORY)
        .enable_safe_overflow(true))
}

/// finforced's side (the main thread's desk).
pub struct ConfigPublisher {
    _node: Node<Service>,
    _service: ConfigService,
    publisher: IoxPublisher<Service, ConfigSample, ()>,
}

impl ConfigPublisher {
    /// Create the service and its publisher.
    pub fn create() -> Result<Self, IpcError> {
        let node = node("finforced-config")?;
        let service = builder(&node)?
            .open_or_create()
            .map_err(iox("create finforce/config"))?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(iox("create the configuration publisher"))?;
        Ok(Self {
            _node: node,
            _service: service,
            publisher,
        })
    }

    /// Publish generation `generation`.
    pub fn publish(&self, generation: u64, cfg: &Config) -> Result<(), ConfigFeedError> {
        let sample = ConfigSample::new(generation, cfg)?;
        let loan = self
            .publisher
            .loan_uninit()
            .map_err(iox("loan a configuration sample"))?;
        loan.write_payload(*sample)
            .send()
            .map_err(iox("send a configuration sample"))?;
        Ok(())
    }

    /// Hand the kept generations to subscribers that attached since the last call.
    pub fn update(&self) -> Result<(), IpcError> {
        self.publisher
            .update_connections()
            .map_err(iox("update the configuration subscribers"))
    }
}

/// finlog's side.
pub struct ConfigSubscriber {
    _node: Node<Service>,
    _service: ConfigService,
    sub: IoxSubscriber<Service, ConfigSample, ()>,
}

impl ConfigSubscriber {
    /// Subscribe, creating the service if no daemon runs yet (as finlog does for the state).
    pub fn open_or_create(name: &str) -> Result<Self, IpcError> {
        let node = node(name)?;
        let service = builder(&node)?
            .open_or_create()
            .map_err(iox("open or create finforce/config"))?;
        let sub = service
            .subscriber_builder()
            .create()
            .map_err(iox("subscribe to finforce/config"))?;
        Ok(Self {
            _node: node,
            _service: service,
            sub,
        })
    }

    /// Every generation received since the last call, in order: `(generation, TOML)` (a text
    /// that is not valid UTF-8 is skipped, counted in the returned number).
    pub fn drain(&self) -> Result<(Vec<(u64, String)>, usize), IpcError> {
        let (mut out, mut bad) = (Vec::new(), 0);
        while let Some(s) = self.sub.receive().map_err(iox("receive a configuration"))? {
            match s.payload().text() {
                Some(t) => out.push((s.payload().generation, t.to_string())),
                None => bad += 1,
            }
        }
        Ok((out, bad))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_configuration_round_trips_through_its_sample() {
        let cfg =
            Config::from_toml(include_str!("../../systemd/finforced.toml"), "t.toml").unwrap();
        let s = ConfigSample::new(3, &cfg).unwrap();
        assert_eq!(s.generation, 3);
        let back = Config::from_toml(s.text().unwrap(), "back.toml").unwrap();
        assert_eq!(back, cfg);
        assert!((s.len as usize) < CONFIG_BYTES / 2, "{} bytes", s.len);
    }

    #[test]
    fn a_bad_length_reads_as_no_text() {
        let cfg =
            Config::from_toml(include_str!("../../systemd/finforced.toml"), "t.toml").unwrap();
        let mut s = ConfigSample::new(0, &cfg).unwrap();
        s.len = CONFIG_BYTES as u32 + 1;
        assert_eq!(s.text(), None);
        s.len = 1;
        s.toml[0] = 0xFF;
        assert_eq!(s.text(), None);
    }
}
