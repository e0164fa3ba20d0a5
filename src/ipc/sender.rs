//! Who sent a command: the process behind the iceoryx2 client (its pid, program and user, read
//! from `/proc`) and the remote operator a bridge says it forwards for. The desk stamps every
//! request with it ([`super::command_service`]) and the audit records it ([`super::audit`]).
//!
//! Not real time: the daemon's main thread (reads `/proc`, allocates).

use serde::{Deserialize, Serialize};

/// Who sent a request.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Sender {
    /// The process behind the iceoryx2 client, when its node is still registered.
    pub pid: Option<i32>,
    /// Its program name (`/proc/PID/status`).
    pub program: Option<String>,
    /// Its real user id.
    pub uid: Option<u32>,
    /// The remote operator it forwards for (a bridge), as it says.
    pub remote_user: Option<String>,
}

impl Sender {
    /// The sender of a request from process `pid` (when known), forwarding for `remote`.
    pub fn of(pid: Option<i32>, remote: Option<&str>) -> Self {
        let (program, uid) = pid.map_or((None, None), process);
        Self {
            pid,
            program,
            uid,
            remote_user: remote.map(str::to_string),
        }
    }
}

impl std::fmt::Display for Sender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(u) = &self.remote_user {
            write!(f, "remote user {u:?} via ")?;
        }
        match (self.pid, &self.program) {
            (Some(p), Some(name)) => write!(f, "{name} (pid {p}")?,
            (Some(p), None) => write!(f, "pid {p} (gone")?,
            (None, _) => return write!(f, "an unknown local process (its node is not listed)"),
        }
        match self.uid {
            Some(u) => write!(f, ", uid {u})"),
            None => write!(f, ")"),
        }
    }
}

/// A process's name and real uid, from `/proc/PID/status`.
fn process(pid: i32) -> (Option<String>, Option<u32>) {
    let Ok(text) = std::fs::read_to_string(format!("/proc/{pid}/status")) else {
        return (None, None);
    };
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .map(str::trim)
            .map(str::to_string)
    };
    let uid = field("Uid:").and_then(|u| u.split_whitespace().next()?.parse().ok());
    (field("Name:"), uid)
}
