//! The e-stop's way in when `finforce/command` cannot be reached (every client slot taken,
//! the service gone, iceoryx2 refusing a new port): SIGUSR1 to every `finforced` process
//! this user can see, which latches the e-stop exactly as the command does (`finforced`'s
//! signal handling). Found from `/proc`, so it needs nothing of iceoryx2.
//!
//! Constraints: finctl only. The signal reaches a daemon of this user, or any as root
//! (CAP_KILL); a daemon of another user is named, with what to run instead.

/// A `finforced` process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Daemon {
    /// Its process id.
    pub pid: i32,
    /// Its real user id.
    pub uid: u32,
}

/// Every `finforced` process in `/proc` (`None` when `/proc` cannot be read).
pub fn daemons() -> Option<Vec<Daemon>> {
    let dir = std::fs::read_dir("/proc").ok()?;
    let mut out: Vec<Daemon> = dir
        .flatten()
        .filter_map(|e| {
            let pid: i32 = e.file_name().to_str()?.parse().ok()?;
            let st = std::fs::read_to_string(e.path().join("status")).ok()?;
            let field = |k: &str| {
                st.lines()
                    .find_map(|l| l.strip_prefix(k))
                    .and_then(|v| v.split_whitespace().next())
            };
            if field("Name:") != Some("finforced") {
                return None;
            }
            let uid = field("Uid:")?.parse().ok()?;
            Some(Daemon { pid, uid })
        })
        .collect();
    out.sort_by_key(|d| d.pid);
    Some(out)
}

/// What SIGUSR1 did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Signalled {
    /// The daemons that got it.
    pub sent: Vec<Daemon>,
    /// The daemons it could not reach, with the reason.
    pub refused: Vec<(Daemon, String)>,
}

/// Send SIGUSR1 (finforced's e-stop) to every `finforced` process.
pub fn signal_estop() -> Signalled {
    let mut out = Signalled {
        sent: vec![],
        refused: vec![],
    };
    for d in daemons().unwrap_or_default() {
        // SAFETY: kill(2) with a pid read from /proc and a valid signal number touches no
        // memory of this process; a pid that has gone meanwhile gives ESRCH.
        let rc = unsafe { libc::kill(d.pid, libc::SIGUSR1) };
        if rc == 0 {
            out.sent.push(d);
        } else {
            out.refused
                .push((d, std::io::Error::last_os_error().to_string()));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_process_of_this_test_is_taken_for_a_daemon() {
        let me = std::process::id() as i32;
        let d = daemons().expect("/proc is readable here");
        assert!(d.iter().all(|d| d.pid != me), "{d:?}");
    }
}
