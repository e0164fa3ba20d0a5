//! Tests across a real vcan0: `finsim can` and `finforced` as separate processes, clients
//! on SocketCAN sockets, can-utils on the same bus. `tools/test` runs them on this kernel's
//! vcan0 when it can make one and otherwise inside a VM with a stock Debian kernel
//! (`FINFORCE_VCAN=require` there, so a missing vcan0 fails instead of skipping). Nothing here
//! depends on wall-clock timing: the closed loops run in lock-step and every wait is only a
//! bound on a dead process.

mod daemon;
mod emulator;

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStderr, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

pub const IFACE: &str = "vcan0";
pub const FINSIM: &str = env!("CARGO_BIN_EXE_finsim");
pub const WAIT: Duration = Duration::from_secs(30);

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

/// `finsim can` running until dropped (SIGTERM, then it must exit 0).
pub struct Emu {
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl Emu {
    pub fn start(args: &[&str]) -> Self {
        let mut child = Command::new(FINSIM)
            .args(["can", "--iface", IFACE])
            .args(args)
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn finsim can");
        let lines = forward(child.stderr.take().unwrap());
        let emu = Self { child, lines };
        emu.expect_line("ready on");
        emu
    }

    pub fn expect_line(&self, what: &str) -> String {
        let end = Instant::now() + WAIT;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) if l.contains(what) => return l,
                Ok(_) => {}
                Err(_) => panic!("finsim can never said {what:?}"),
            }
        }
    }

    /// SIGTERM; returns the exit summary line.
    pub fn stop(mut self) -> String {
        // SAFETY: kill(2) on our own child's pid; no memory is touched.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let line = self.expect_line("stopped at");
        let st = self.child.wait().unwrap();
        assert!(st.success(), "finsim can exit status {st}");
        line
    }
}

impl Drop for Emu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn forward(r: ChildStderr) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(r).lines().map_while(Result::ok) {
            eprintln!("  [finsim] {l}");
            let _ = tx.send(l);
        }
    });
    rx
}

