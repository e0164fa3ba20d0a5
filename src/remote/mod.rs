//! Supervision from another machine over zenoh (the pub/sub engine of ROS 2's rmw_zenoh;
//! crate `zenoh`): the key layout, the wire forms and the zenoh configurations that the
//! vehicle's bridge (`bridge`, run by `finctl bridge`) and a remote finctl (`client`,
//! `finctl --remote`) share.
//!
//! Keys, per vehicle `V` (a name of letters, digits, `-` and `_`):
//! - `finforce/V/state`: every decimated state, a [`CycleState`] as MessagePack with field
//!   names (non-finite floats survive it; JSON would write them as null);
//! - `finforce/V/heartbeat`: [`Heartbeat`] as JSON, once a second;
//! - `finforce/V/alive`: the bridge's liveliness token: it disappears when the bridge dies or
//!   its link breaks, which is how a remote view tells a lost link from a silent daemon;
//! - `finforce/V/command` and `finforce/V/estop`: queryables; the request is the daemon's own
//!   wire request ([`CommandRequest`], as JSON), forwarded unchanged to `finforce/command`, so
//!   it meets the same validation and gets the same answer ([`RemoteReply`]) as a local one.
//!
//! Constraints: none of this runs on the control thread; the bridge is a process of its own
//! beside finlog and finctl.

pub mod acl;
pub mod bridge;
pub mod client;
pub mod config;

pub use acl::read_users;
pub use config::{bridge_config, client_config, BridgeLinks, TlsFiles, DEFAULT_LISTEN};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::contract::{CycleState, SCHEMA_VERSION};
use crate::ipc::command_service::CommandReply;

/// Every vehicle's liveliness token.
pub const ALIVE_ALL: &str = "finforce/*/alive";

/// What went wrong on the remote side.
#[derive(Debug, Error)]
pub enum RemoteError {
    /// A vehicle name that cannot be a key.
    #[error("--vehicle {name:?}: 1 to 64 letters, digits, '-' or '_'")]
    Vehicle {
        /// What was given.
        name: String,
    },
    /// A bad endpoint.
    #[error(
        "{flag} {text}: not a zenoh TCP endpoint (tcp/HOST:PORT, e.g. {DEFAULT_LISTEN}): {why}"
    )]
    Endpoint {
        /// The flag.
        flag: &'static str,
        /// What was given.
        text: String,
        /// zenoh's reason.
        why: String,
    },
    /// The credentials (file or user) are unusable.
    #[error("{what}")]
    Credentials {
        /// What is wrong.
        what: String,
    },
    /// zenoh refused or failed.
    #[error("{what}: {why}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// zenoh's reason.
        why: String,
    },
    /// The vehicle's bridge answered, but could not ask its daemon.
    #[error("vehicle {vehicle}: its bridge cannot reach finforced ({why}): is the daemon running there? (`finctl --remote ... list` shows it)")]
    NoDaemon {
        /// The vehicle.
        vehicle: String,
        /// The bridge's reason.
        why: String,
    },
    /// A sample that does not decode.
    #[error("a state from vehicle {vehicle} does not decode: {why}")]
    Decode {
        /// The vehicle.
        vehicle: String,
        /// Why.
        why: String,
    },
    /// A sample of another schema.
    #[error("vehicle {vehicle} publishes state schema {got}, this finctl reads {SCHEMA_VERSION}: use the finctl of the vehicle's release")]
    Schema {
        /// The vehicle.
        vehicle: String,
        /// Its schema.
        got: u32,
    },
}

/// `what` failed in zenoh.
pub(crate) fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> RemoteError {
    let what = what.into();
    move |e| RemoteError::Zenoh {
        what,
        why: zenoh_why(&e),
    }
}

/// zenoh's reason without the source location it appends (`  at /path/to/zenoh/...rs:447.`).
pub(crate) fn zenoh_why(e: &zenoh::Error) -> String {
    let text = e.to_string();
    match text.find("  at /") {
        Some(i) => text[..i].trim_end().to_string(),
        None => text,
    }
}

/// A checked vehicle name.
pub fn check_vehicle(name: &str) -> Result<&str, RemoteError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(name)
    } else {
        Err(RemoteError::Vehicle { name: name.into() })
    }
}

/// The selector parameter that carries a remote client's `--timeout` (s) to the bridge, which
/// waits that long for the daemon's answer.
pub const TIMEOUT_PARAMETER: &str = "timeout";

/// How long past its `--timeout` a remote client waits for the bridge's answer: the network
/// both ways and the bridge's own turn.
pub const BRIDGE_MARGIN: std::time::Duration = std::time::Duration::from_secs(1);

/// The keys of vehicle `v`.
pub fn key(v: &str, what: &str) -> String {
    format!("finforce/{v}/{what}")
}

/// The vehicle of a `finforce/V/...` key, when V is a vehicle's name: a key with a
/// wildcard or any other chunk there names none (a remote may put under `finforce/*/...`,
/// never under a vehicle's own keys, so only an exact key is the bridge's).
pub fn vehicle_of(key: &str) -> Option<&str> {
    let v = key.strip_prefix("finforce/")?.split('/').next()?;
    check_vehicle(v).ok()
}

/// Whether `got` is exactly vehicle `v`'s key `what`.
pub fn is_key(got: &str, v: &str, what: &str) -> bool {
    got.strip_prefix("finforce/")
        .and_then(|r| r.strip_prefix(v))
        .and_then(|r| r.strip_prefix('/'))
        == Some(what)
}

/// The bridge's news once a second.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// The vehicle.
    pub vehicle: String,
    /// Whether the daemon published within the last second.
    pub daemon_running: bool,
    /// The daemon's last cycle the bridge saw.
    pub last_cycle: Option<u64>,
    /// States forwarded since the bridge started.
    pub forwarded: u64,
    /// The decimated rate, Hz.
    pub hz: f64,
    /// Whether remote commands (other than the e-stop) are open.
    pub commands: bool,
    /// The bridge's zenoh id: a remote finctl takes a command's answer from it alone.
    #[serde(default)]
    pub bridge: String,
}

/// A command's answer on the wire (the daemon's [`CommandReply`], or the bridge's refusal).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RemoteReply {
    /// Accepted.
    pub accepted: bool,
    /// The configuration generation in force once it applied.
    pub generation: u64,
    /// The first cycle it applies to.
    pub cycle: u64,
    /// The reason, or a note.
    pub reason: String,
    /// The bridge could not ask the daemon (none runs, or it did not answer): nothing was
    /// decided, so this is no refusal (`reason` says why).
    #[serde(default)]
    pub unreachable: bool,
}

impl From<&CommandReply> for RemoteReply {
    fn from(r: &CommandReply) -> Self {
        Self {
            accepted: r.is_accepted(),
            generation: r.generation,
            cycle: r.cycle,
            reason: r.reason().to_string(),
            unreachable: false,
        }
    }
}

impl From<&RemoteReply> for CommandReply {
    fn from(r: &RemoteReply) -> Self {
        if r.accepted {
            CommandReply::accepted(r.generation, r.cycle, &r.reason)
        } else {
            CommandReply::rejected(r.generation, r.cycle, &r.reason)
        }
    }
}

/// A state on the wire.
pub fn encode_state(s: &CycleState) -> Vec<u8> {
    rmp_serde::to_vec_named(s).expect("a CycleState serialises")
}

/// A state off the wire, checked for this finctl's schema.
pub fn decode_state(vehicle: &str, bytes: &[u8]) -> Result<CycleState, RemoteError> {
    let s: CycleState = rmp_serde::from_slice(bytes).map_err(|e| RemoteError::Decode {
        vehicle: vehicle.into(),
        why: e.to_string(),
    })?;
    if s.schema != SCHEMA_VERSION {
        return Err(RemoteError::Schema {
            vehicle: vehicle.into(),
            got: s.schema,
        });
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_keys_and_endpoints_are_checked() {
        assert!(check_vehicle("tuna-1_b").is_ok());
        for bad in ["", "a/b", "a*", "ä", &"x".repeat(65)] {
            let e = check_vehicle(bad).unwrap_err().to_string();
            assert!(e.contains("--vehicle"), "{e}");
        }
        assert_eq!(key("tuna", "state"), "finforce/tuna/state");
        assert_eq!(vehicle_of("finforce/tuna/alive"), Some("tuna"));
        for forged in [
            "finforce/*/alive",
            "finforce/**",
            "finforce/tu$*/alive",
            "x/tuna/alive",
        ] {
            assert_eq!(vehicle_of(forged), None, "{forged}");
        }
        assert!(is_key("finforce/tuna/heartbeat", "tuna", "heartbeat"));
        for other in [
            "finforce/*/heartbeat",
            "finforce/tuna/heartbeat/x",
            "finforce/tunas/heartbeat",
            "finforce/tuna/**",
        ] {
            assert!(!is_key(other, "tuna", "heartbeat"), "{other}");
        }
    }

    #[test]
    fn a_state_round_trips_with_its_non_finite_values() {
        let mut s = CycleState {
            schema: SCHEMA_VERSION,
            cycle: 77,
            ..CycleState::default()
        };
        s.links[1].force_n = f64::NAN;
        s.links[2].u = -0.25;
        s.links[3].contact.latched = 1;
        s.links[3].contact.force_n = 88.0;
        let back = decode_state("v", &encode_state(&s)).unwrap();
        assert!(back.links[1].force_n.is_nan());
        assert_eq!(back.links[2].u, -0.25);
        // a contact reaches the shore as the vehicle latched it
        assert_eq!(back.links[3].contact, s.links[3].contact);
        assert_eq!(back.cycle, 77);
        s.schema = SCHEMA_VERSION + 1;
        let e = decode_state("v", &encode_state(&s))
            .unwrap_err()
            .to_string();
        assert!(e.contains("schema"), "{e}");
        assert!(decode_state("v", b"junk").is_err());
    }

    #[test]
    fn users_files_and_operators_are_checked() {
        let dir = std::env::temp_dir().join(format!("finforce-users-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("users");
        std::fs::write(&f, "op:secret\nview:pw\n").unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(read_users(&f).unwrap(), ["op", "view"]);
        let l = [DEFAULT_LISTEN.to_string()];
        let (op, nobody) = (["op".to_string()], ["nobody".to_string()]);
        let with = |ops: &[String]| {
            bridge_config(
                "t",
                &BridgeLinks {
                    listen: &l,
                    users: Some((&f, ops)),
                    ..BridgeLinks::default()
                },
            )
        };
        assert!(with(&op).is_ok());
        let e = with(&nobody).unwrap_err().to_string();
        assert!(e.contains("--operators nobody"), "{e}");
        std::fs::write(&f, "op\n").unwrap();
        assert!(read_users(&f).unwrap_err().to_string().contains("line 1"));
        std::fs::remove_dir_all(&dir).unwrap();
        let e = read_users(&dir).unwrap_err().to_string();
        assert!(e.contains("--users"), "{e}");
    }
}
