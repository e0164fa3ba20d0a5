//! Child processes with watched stderr and a tap on vcan0: what the vcan tests
//! (`tests/vcan`), the host tests of finlog, its live view and the zenoh bridge, and the
//! fault matrix (`benches/faults.rs`, `tools/faults`) share. Included by
//! path; every wait is a bound on a dead process, never a timing assumption.

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStderr, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub const IFACE: &str = "vcan0";
pub const FINSIM: &str = env!("CARGO_BIN_EXE_finsim");
pub const WAIT: Duration = Duration::from_secs(30);

/// A child process (`finsim can`, `finforced`) whose stderr is forwarded and watched; killed
/// when dropped.
pub struct Proc {
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: std::cell::RefCell<Vec<String>>,
}

impl Proc {
    /// Start `bin args` and wait for a stderr line containing `ready`.
    pub fn spawn(bin: &str, args: &[&str], ready: &str) -> Self {
        let p = Self::start(Command::new(bin).args(args), bin);
        p.expect_line(ready);
        p
    }

    /// Start `cmd` (its stderr forwarded, tagged with the program's file name), not waiting
    /// for anything.
    pub fn start(cmd: &mut Command, bin: &str) -> Self {
        let mut child = cmd
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {bin}: {e}"));
        let tag = bin.rsplit('/').next().unwrap_or(bin).to_string();
        let lines = forward(child.stderr.take().unwrap(), tag);
        Self {
            child,
            lines,
            seen: Default::default(),
        }
    }

    /// The child itself (its stdout, `try_wait`).
    pub fn child(&mut self) -> &mut Child {
        &mut self.child
    }

    /// SIGKILL and reap.
    pub fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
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
                Ok(l) => {
                    self.seen.borrow_mut().push(l.clone());
                    if l.contains(what) {
                        return Some(l);
                    }
                }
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
                    self.seen.borrow_mut().push(l.clone());
                    seen.push(l);
                    if done {
                        return seen;
                    }
                }
                Err(_) => panic!("never said {what:?}"),
            }
        }
    }

    /// Every stderr line so far: those the waits consumed and those still queued.
    pub fn history(&self) -> Vec<String> {
        while let Ok(l) = self.lines.try_recv() {
            self.seen.borrow_mut().push(l);
        }
        self.seen.borrow().clone()
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Send a signal.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid; no memory is touched.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// Wait for the exit; its status.
    pub fn wait(mut self) -> std::process::ExitStatus {
        self.child.wait().unwrap()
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

/// A TCP port free on loopback just now (for a server the test starts next).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Each line of `r`, echoed to this stderr tagged `[tag]` and queued.
pub fn forward(r: ChildStderr, tag: String) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(r).lines().map_while(Result::ok) {
            eprintln!("  [{tag}] {l}");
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
        let open = || {
            let sock = CanSocket::open(IFACE).ok()?;
            // SO_RCVBUFFORCE needs CAP_NET_ADMIN (root in the VM); else the default buffer
            let _ = sock.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, 64 << 20);
            sock.set_read_timeout(Duration::from_millis(200)).ok()?;
            Some(sock)
        };
        let mut sock = open().expect("tap socket");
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
                    // the interface went down or away (a fault the matrix injects): what
                    // passes once it is back is still recorded
                    Err(_) => loop {
                        if flag.load(Ordering::Relaxed) {
                            return frames;
                        }
                        std::thread::sleep(Duration::from_millis(50));
                        if let Some(s) = open() {
                            sock = s;
                            break;
                        }
                    },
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
