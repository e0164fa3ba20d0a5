//! Tests across a real vcan0: `finsim can` and `finforced` as separate processes, clients
//! on SocketCAN sockets, can-utils on the same bus. `tools/test` runs them on this kernel's
//! vcan0 when it can make one and otherwise inside a VM with a stock Debian kernel
//! (`FINFORCE_VCAN=require` there, so a missing vcan0 fails instead of skipping). Nothing here
//! depends on wall-clock timing: the closed loops run in lock-step and every wait is only a
//! bound on a dead process.

mod bus;
mod commands;
mod daemon;
mod disk;
mod emulator;
mod fuzz;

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

/// `bin args` run as user and group 65534 (nobody), no supplementary groups: another user.
pub fn as_nobody(bin: &str, args: &[&str]) -> std::process::Output {
    Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", bin])
        .args(args)
        .output()
        .expect("setpriv (util-linux)")
}

/// A child process (`finsim can`, `finforced`) whose stderr is forwarded and watched; killed
/// when dropped.
pub struct Proc {
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl Proc {
    /// Start `bin args` and wait for a stderr line containing `ready`.
    pub fn spawn(bin: &str, args: &[&str], ready: &str) -> Self {
        let mut child = Command::new(bin)
            .args(args)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {bin}: {e}"));
        let lines = forward(child.stderr.take().unwrap());
        let p = Self { child, lines };
        p.expect_line(ready);
        p
    }

    /// `finsim can --iface vcan0 ARGS`, once it listens.
    pub fn emu(args: &[&str]) -> Self {
        let mut a = vec!["can", "--iface", IFACE];
        a.extend_from_slice(args);
        Self::spawn(FINSIM, &a, "ready on")
    }

    /// The next stderr line containing `what` (panics after [`WAIT`]).
    pub fn expect_line(&self, what: &str) -> String {
        self.lines_until(what).pop().unwrap()
    }

    /// The next stderr line containing `what` within `timeout`, or `None` (the lines before
    /// it are consumed either way).
    pub fn line_within(&self, what: &str, timeout: Duration) -> Option<String> {
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) if l.contains(what) => return Some(l),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
    }

    /// Every stderr line up to and including the next one containing `what`.
    pub fn lines_until(&self, what: &str) -> Vec<String> {
        let end = Instant::now() + WAIT;
        let mut seen = vec![];
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) => {
                    let done = l.contains(what);
                    seen.push(l);
                    if done {
                        return seen;
                    }
                }
                Err(_) => panic!("never said {what:?}"),
            }
        }
    }

    /// Send a signal.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid; no memory is touched.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// Wait for the exit; it must be a success.
    pub fn wait_success(mut self) {
        let st = self.child.wait().unwrap();
        assert!(st.success(), "exit status {st}");
    }

    /// SIGTERM, wait for the exit summary line (`finsim can`'s "stopped at"), exit 0.
    pub fn stop(self) -> String {
        self.signal(libc::SIGTERM);
        let line = self.expect_line("stopped at");
        self.wait_success();
        line
    }
}

impl Drop for Proc {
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

/// Every frame on vcan0 from [`Tap::start`] to [`Tap::finish`], read by a thread on its
/// own socket with a 64 MB receive buffer (a lock-step run floods the bus faster than
/// `candump` prints).
pub struct Tap {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    handle: std::thread::JoinHandle<Vec<finforce::can::Frame>>,
}

impl Tap {
    /// Listening when this returns.
    pub fn start() -> Self {
        use socketcan::{CanFrame, CanSocket, EmbeddedFrame, ShouldRetry, Socket, SocketOptions};
        use std::sync::atomic::{AtomicBool, Ordering};
        let sock = CanSocket::open(IFACE).expect("tap socket");
        // SO_RCVBUFFORCE needs CAP_NET_ADMIN (root in the VM); else the default buffer
        let _ = sock.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, 64 << 20);
        sock.set_read_timeout(Duration::from_millis(200)).unwrap();
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::spawn(move || {
            let mut frames = Vec::with_capacity(100_000);
            loop {
                match sock.read_frame() {
                    Ok(CanFrame::Data(d)) => {
                        let id = match d.id() {
                            embedded_can::Id::Standard(i) => i.as_raw(),
                            embedded_can::Id::Extended(_) => continue,
                        };
                        if let Some(f) = finforce::can::Frame::new(id, d.data()) {
                            frames.push(f);
                        }
                    }
                    Ok(_) => {}
                    Err(e) if e.should_retry() => {
                        if flag.load(Ordering::Relaxed) {
                            break;
                        }
                    }
                    Err(e) => panic!("tap: {e}"),
                }
            }
            frames
        });
        Self { stop, handle }
    }

    /// Everything so far, once the bus has been quiet for 200 ms.
    pub fn finish(self) -> Vec<finforce::can::Frame> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.handle.join().expect("tap thread")
    }
}
