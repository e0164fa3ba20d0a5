//! Tests across a real vcan0: `finsim can` and `finforced` as separate processes, clients
//! on SocketCAN sockets, can-utils on the same bus. `tools/test` runs them on this kernel's
//! vcan0 when it can make one and otherwise inside a VM with a stock Debian kernel
//! (`FINFORCE_VCAN=require` there, so a missing vcan0 fails instead of skipping). Nothing here
//! depends on wall-clock timing: the closed loops run in lock-step and every wait is only a
//! bound on a dead process.

mod bus;
mod commands;
mod contact;
mod daemon;
mod disk;
mod emulator;
mod fuzz;
mod ident;
mod remote;
mod replay;
mod sweep;

#[allow(dead_code)]
#[path = "../support/procs.rs"]
mod procs;

#[path = "../support/example.rs"]
mod example;
#[allow(dead_code)]
#[path = "../support/rogue.rs"]
mod rogue;

use std::process::Command;
use std::sync::{Mutex, MutexGuard};

pub use procs::{forward, Proc, Tap, FINSIM, IFACE, WAIT};

static BUS: Mutex<()> = Mutex::new(());

/// The bus for one test at a time, or `None` (with a loud note) when there is no vcan0.
pub fn vcan() -> Option<MutexGuard<'static, ()>> {
    let up = std::fs::read_to_string(format!("/sys/class/net/{IFACE}/flags"))
        .ok()
        .and_then(|f| u32::from_str_radix(f.trim().trim_start_matches("0x"), 16).ok())
        .is_some_and(|f| f & 1 == 1);
    match std::env::var("FINFORCE_VCAN").as_deref() {
        _ if up => Some(BUS.lock().unwrap_or_else(|e| e.into_inner())),
        Ok("require") => panic!("FINFORCE_VCAN=require but {IFACE} is not up"),
        Ok("defer") => {
            eprintln!("vcan test deferred: tools/test runs it on {IFACE} (or in the VM) next");
            None
        }
        _ => {
            eprintln!(
                "\n!!!! SKIPPED: no {IFACE} on this machine. Run `sudo tools/vcan-up` or \
                 `tools/test` (which boots a VM with vcan when the kernel has none). !!!!\n"
            );
            None
        }
    }
}

/// `bin args` run as user and group 65534 (nobody), no supplementary groups: another user.
pub fn as_nobody(bin: &str, args: &[&str]) -> std::process::Output {
    Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", bin])
        .args(args)
        .output()
        .expect("setpriv (util-linux)")
}

/// The number between `before` and `after` in `out`.
pub fn number_before(out: &str, before: &str, after: &str) -> u64 {
    let i = out
        .find(before)
        .unwrap_or_else(|| panic!("{before:?} in {out}"))
        + before.len();
    let j = out[i..]
        .find(after)
        .unwrap_or_else(|| panic!("{after:?} in {out}"));
    out[i..i + j]
        .trim()
        .parse()
        .unwrap_or_else(|e| panic!("{before:?}: {e}: {out}"))
}
