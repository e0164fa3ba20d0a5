//! The zenoh bridge (`finctl bridge`) as a process against an in-test publisher of
//! `finforce/state` and the daemon's relay to `finforce/view` (iceoryx2, no CAN needed), watched through `finforce::remote::client` on
//! loopback: states arrive decimated and as published, the vehicle is listed with its
//! heartbeat, a client without the password is refused, and a killed bridge shows as a lost
//! link; an e-stop reaches an in-test `finforce/command` server that answers slowly, and a
//! restarted one, within the remote client's `--timeout`. With the daemon, commands and a
//! remote `finctl` across vcan0: `tests/vcan/remote.rs`.
//! `cargo test --release --test remote -- --ignored --nocapture` measures latency and
//! bandwidth at 50 and 400 Hz.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use finforce::daemon::command::{Command, SwimChange};
use finforce::daemon::cycle::Publisher;
use finforce::daemon::rt::monotonic_now_ns;
use finforce::ipc::command_service::{CommandReply, CommandRequest, CommandServer};
use finforce::ipc::relay::Relay;
use finforce::ipc::{CycleState, StatePublisher, SCHEMA_VERSION};
use finforce::remote::client::{list, Link, Remote, RemoteOptions};
use finforce::remote::{client_config, encode_state, RemoteReply, TlsFiles};
use zenoh::query::QueryTarget;
use zenoh::Wait;

#[allow(dead_code)]
#[path = "support/procs.rs"]
mod procs;
#[path = "support/rogue.rs"]
mod rogue;
use procs::{free_port, Proc};

const FINCTL: &str = env!("CARGO_BIN_EXE_finctl");
const WAIT: Duration = Duration::from_secs(60);
/// The service admits a single publisher: one test at a time publishes.
static PUBLISHING: Mutex<()> = Mutex::new(());
/// And a single command server: one test at a time plays the daemon.
static SERVING: Mutex<()> = Mutex::new(());

fn sample(k: u64) -> CycleState {
    let mut s = CycleState {
        schema: SCHEMA_VERSION,
        cycle: k,
        period_s: 1.0 / 400.0,
        published_mono_ns: monotonic_now_ns(),
        ..CycleState::default()
    };
    s.links[2].force_n = 0.25 * k as f64;
    s.links[1].u = f64::NAN;
    s
}

/// `finctl bridge --vehicle tuna ARGS` on a free loopback port, once it serves.
fn bridge(args: &[&str]) -> (Proc, String) {
    bridge_for("tuna", args)
}

/// `finctl bridge --vehicle VEHICLE ARGS` on a free loopback port, once it serves.
fn bridge_for(vehicle: &str, args: &[&str]) -> (Proc, String) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut a = vec!["bridge", "--vehicle", vehicle, "--listen", &endpoint];
    a.extend_from_slice(args);
    let ready = format!("bridge for vehicle {vehicle}");
    (Proc::spawn(FINCTL, &a, &ready), endpoint)
}

fn opts(endpoint: &str, cred: Option<(&str, &str)>) -> RemoteOptions {
    RemoteOptions {
        endpoint: endpoint.into(),
        credentials: cred.map(|(u, p)| (u.into(), p.into())),
        tls: TlsFiles::default(),
        open_timeout: Duration::from_secs(10),
    }
}

/// Publish at the daemon's pace from cycle `*k` until `done` says so (bounded), handing every
/// remote state to `got`.
fn publish_until(
    p: &mut StatePublisher,
    k: &mut u64,
    r: &Remote,
    mut got: impl FnMut(CycleState) -> bool,
) {
    let end = Instant::now() + WAIT;
    loop {
        p.publish(&sample(*k));
        *k += 1;
        while let Some(s) = r.next().unwrap() {
            if got(s) {
                return;
            }
        }
        assert!(Instant::now() < end, "never done");
        std::thread::sleep(Duration::from_micros(2500));
    }
}

#[test]
fn the_bridge_forwards_decimated_states_lists_the_vehicle_and_its_death_shows() {
    let _one = PUBLISHING.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("remote-host");
    std::fs::create_dir_all(&dir).unwrap();
    let users = dir.join("users");
    std::fs::write(&users, "op:op-secret\n").unwrap();
    // readable by others: refused, naming the file and its mode
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&users, std::fs::Permissions::from_mode(0o644)).unwrap();
    let out = std::process::Command::new(FINCTL)
        .args([
            "bridge",
            "--vehicle",
            "tuna",
            "--users",
            users.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{e}");
    assert!(
        e.contains("mode 0644") && e.contains(users.to_str().unwrap()),
        "{e}"
    );
    std::fs::set_permissions(&users, std::fs::Permissions::from_mode(0o600)).unwrap();
    let (b, endpoint) = bridge(&["--users", users.to_str().unwrap()]);
    // as in finforced: the relay forwards to finforce/view, where the bridge attaches
    let _relay = Relay::start().unwrap();
    let mut p = StatePublisher::create().unwrap();
    let mut k = 0;

    // without the password: refused
    let e = Remote::open(&opts(&endpoint, None), "tuna")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("refused this client"), "{e}");
    let e = Remote::open(&opts(&endpoint, Some(("op", "nope"))), "tuna")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("refused user op: check the password"), "{e}");

    let o = opts(&endpoint, Some(("op", "op-secret")));
    let r = Remote::open(&o, "tuna").unwrap();
    let mut seen = vec![];
    publish_until(&mut p, &mut k, &r, |s| {
        seen.push(s);
        seen.len() == 20
    });
    let cycles: Vec<u64> = seen.iter().map(|s| s.cycle).collect();
    // 50 Hz of 400: every 8th cycle, as published (the NaN too)
    for w in cycles.windows(2) {
        assert_eq!(w[1] - w[0], 8, "{cycles:?}");
    }
    for s in &seen {
        assert_eq!(s.links[2].force_n, 0.25 * s.cycle as f64);
        assert!(s.links[1].u.is_nan());
    }
    // listed, with a heartbeat that saw the daemon
    let vehicles = list(&o, Duration::from_secs(2)).unwrap();
    assert_eq!(vehicles.len(), 1, "{vehicles:?}");
    assert_eq!(vehicles[0].0, "tuna");
    let mut beat = None;
    publish_until(&mut p, &mut k, &r, |_| {
        beat = r.heartbeat();
        beat.is_some()
    });
    let beat = beat.unwrap();
    assert!(beat.daemon_running && !beat.commands, "{beat:?}");
    // the bridge dies: the link shows lost
    assert_eq!(r.link(), Link::Up);
    b.kill();
    let end = Instant::now() + WAIT;
    while r.link() == Link::Up {
        assert!(Instant::now() < end, "the lost link never showed");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The daemon's `finforce/command` server, played by the test: it answers every request
/// `delay` after it came, accepted, with generation `id` and the count answered as the cycle,
/// and records it in `log`. Serves from its return until it is stopped or dropped (so that a
/// failed test leaves no server behind for the next).
struct FakeDaemon {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FakeDaemon {
    fn start(id: u64, delay: Duration, log: Arc<Mutex<Vec<CommandRequest>>>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let (up, is_up) = std::sync::mpsc::channel();
        let t = std::thread::spawn(move || {
            let server = CommandServer::create().unwrap();
            up.send(()).unwrap();
            let mut answered = 0;
            while !flag.load(Ordering::Relaxed) {
                match server.receive().unwrap() {
                    Some(req) => {
                        log.lock().unwrap().push(*req.request());
                        std::thread::sleep(delay);
                        answered += 1;
                        let _ = req.reply(&CommandReply::accepted(id, answered, "latched"));
                    }
                    None => std::thread::sleep(Duration::from_millis(1)),
                }
            }
        });
        // the daemon is there before the test sends
        is_up.recv().unwrap();
        Self {
            stop,
            thread: Some(t),
        }
    }

    fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap();
    }
}

impl Drop for FakeDaemon {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A users file only its owner reads, as the bridge requires.
fn users_file(name: &str, text: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("remote-users");
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join(name);
    std::fs::write(&f, text).unwrap();
    std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o600)).unwrap();
    f
}

/// A CA, a second CA nobody trusts, and certificates the first signed for 127.0.0.1 (a
/// bridge) and for a client, made with openssl in `name`'s own directory; `None` (the test
/// skipped, loudly) where openssl is missing and the tools are not required.
fn certs(name: &str) -> Option<std::path::PathBuf> {
    use std::process::Command;
    if Command::new("openssl").arg("version").output().is_err() {
        assert!(
            std::env::var_os("FINFORCE_REQUIRE_TOOLS").is_none(),
            "openssl is missing (apt-get install openssl)"
        );
        eprintln!("SKIPPED: openssl is missing (apt-get install openssl)");
        return None;
    }
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("tls-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let run = |args: &[&str]| {
        let o = Command::new("openssl")
            .args(args)
            .current_dir(&dir)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:P-256",
        "-nodes",
    ];
    for ca in ["ca", "rogue-ca"] {
        let (key, pem, subj) = (
            format!("{ca}.key"),
            format!("{ca}.pem"),
            format!("/CN={ca}"),
        );
        let mut a = vec!["req", "-x509"];
        a.extend_from_slice(&ec);
        a.extend_from_slice(&["-keyout", &key, "-out", &pem, "-days", "2", "-subj", &subj]);
        run(&a);
    }
    std::fs::write(
        dir.join("leaf.ext"),
        "subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth,clientAuth\n\
         basicConstraints=CA:FALSE\n",
    )
    .unwrap();
    for leaf in ["bridge", "client"] {
        let (key, csr, pem) = (
            format!("{leaf}.key"),
            format!("{leaf}.csr"),
            format!("{leaf}.pem"),
        );
        let subj = format!("/CN={leaf}");
        let mut a = vec!["req"];
        a.extend_from_slice(&ec);
        a.extend_from_slice(&["-keyout", &key, "-out", &csr, "-subj", &subj]);
        run(&a);
        run(&[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            &pem,
            "-days",
            "2",
            "-extfile",
            "leaf.ext",
        ]);
    }
    Some(dir)
}

fn path(dir: &std::path::Path, f: &str) -> String {
    dir.join(f).to_str().unwrap().to_string()
}

/// TLS files of a client: the CA `ca`, and the client's certificate when `cert`.
fn client_tls(dir: &std::path::Path, ca: &str, cert: bool) -> TlsFiles {
    TlsFiles {
        ca: Some(dir.join(ca)),
        cert: cert.then(|| dir.join("client.pem")),
        key: cert.then(|| dir.join("client.key")),
    }
}

/// `finctl bridge --vehicle VEHICLE` on a free loopback TLS port with the test CA's bridge
/// certificate, and ARGS; once it serves.
fn tls_bridge(vehicle: &str, dir: &std::path::Path, args: &[&str]) -> (Proc, String) {
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let (cert, key) = (path(dir, "bridge.pem"), path(dir, "bridge.key"));
    let mut a = vec!["bridge", "--vehicle", vehicle, "--listen", &endpoint];
    a.extend_from_slice(&["--tls-cert", &cert, "--tls-key", &key]);
    a.extend_from_slice(args);
    let ready = format!("bridge for vehicle {vehicle}");
    (Proc::spawn(FINCTL, &a, &ready), endpoint)
}

/// A second vehicle's bridge linked to `endpoint` over TLS, as user `salmon` of that bridge.
fn salmon_linked_to(endpoint: &str, dir: &std::path::Path, args: &[&str]) -> (Proc, String) {
    let users = users_file("salmon", "op:op-pw\n");
    let password = users_file("salmon-password", "salmon-pw\n");
    let ca = path(dir, "ca.pem");
    let mut a = vec![
        "--user",
        "salmon",
        "--password-file",
        password.to_str().unwrap(),
        "--connect",
        endpoint,
        "--tls-ca",
        &ca,
        "--users",
        users.to_str().unwrap(),
    ];
    a.extend_from_slice(args);
    bridge_for("salmon", &a)
}

/// A remote e-stop waits for the daemon as long as its `--timeout` says, not the bridge's own
/// 2 s (a loaded vehicle computer answered one after 2 s, and the remote finctl saw only
/// zenoh's "Timeout"), and the bridge's kept client follows a daemon restart.
#[test]
fn a_remote_e_stop_waits_its_timeout_for_a_slow_daemon_and_reaches_a_restarted_one() {
    let _one = SERVING.lock().unwrap_or_else(|e| e.into_inner());
    let (_b, endpoint) = bridge(&[]);
    let estop = CommandRequest::encode(&Command::EStop);
    let log = Arc::new(Mutex::new(vec![]));
    let slow = FakeDaemon::start(1, Duration::from_millis(2500), log.clone());
    let r = Remote::open(&opts(&endpoint, None), "tuna").unwrap();
    let a = r.call(&estop, Duration::from_secs(10)).unwrap();
    assert!(a.accepted, "{a:?}");
    assert_eq!((a.generation, a.cycle), (1, 1), "{a:?}");
    // a shorter --timeout than the daemon takes: no answer, said so, never an acceptance
    // (from the bridge, or from this client when the bridge is late too)
    match r.call(&estop, Duration::from_secs(1)) {
        Ok(a) => assert!(!a.accepted && a.reason.contains("did not answer"), "{a:?}"),
        Err(e) => assert!(e.to_string().contains("no answer"), "{e}"),
    }
    slow.stop();
    // the daemon restarts: the same bridge reaches the new one
    let fresh = FakeDaemon::start(2, Duration::ZERO, log.clone());
    let a = r.call(&estop, Duration::from_secs(10)).unwrap();
    assert!(a.accepted, "{a:?}");
    assert_eq!((a.generation, a.cycle), (2, 1), "{a:?}");
    fresh.stop();
    assert!(log.lock().unwrap().iter().all(CommandRequest::is_estop));
}

/// With no daemon behind the bridge nothing was decided: an error that says so (finctl's
/// exit 2, as when no daemon runs locally), never a refusal (exit 1); for an e-stop, "not
/// delivered" and what to do.
#[test]
fn with_no_daemon_behind_the_bridge_a_command_is_not_delivered_never_refused() {
    let _one = SERVING.lock().unwrap_or_else(|e| e.into_inner());
    let (_b, endpoint) = bridge(&[]);
    let r = Remote::open(&opts(&endpoint, None), "tuna").unwrap();
    let e = r
        .call(
            &CommandRequest::encode(&Command::EStop),
            Duration::from_secs(2),
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("vehicle tuna: its bridge cannot reach finforced"),
        "{e}"
    );
    let o = std::process::Command::new(FINCTL)
        .args(["--remote", &endpoint, "--vehicle", "tuna", "estop"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("E-STOP NOT DELIVERED to vehicle tuna")
            && err.contains("stop the hydraulics another way")
            && !err.contains("rejected"),
        "{err}"
    );
}

/// A bridge asked to listen on port 0 says the port it got, and answers there.
#[test]
fn a_bridge_on_port_0_says_the_port_it_got_and_answers_there() {
    use std::io::BufRead;
    let mut c = std::process::Command::new(FINCTL)
        .args(["bridge", "--vehicle", "pike", "--listen", "tcp/127.0.0.1:0"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(c.stderr.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let at = line
        .split("(bound: ")
        .nth(1)
        .and_then(|t| t.split(')').next())
        .map(str::to_string);
    let listed = at
        .as_deref()
        .map(|e| list(&opts(e, None), Duration::from_secs(5)));
    let _ = c.kill();
    let _ = c.wait();
    let at = at.unwrap_or_else(|| panic!("no bound port in {line:?}"));
    assert!(
        at.starts_with("tcp/127.0.0.1:") && !at.ends_with(":0"),
        "{line}"
    );
    let vehicles = listed.unwrap().unwrap();
    assert!(vehicles.iter().any(|(n, _)| n == "pike"), "{vehicles:?}");
}

/// zenoh sessions as a hostile or careless remote would open them.
fn session(endpoint: &str, cred: Option<(&str, &str)>, tls: &TlsFiles) -> zenoh::Session {
    zenoh::open(client_config(endpoint, cred, tls).unwrap())
        .wait()
        .unwrap()
}

fn swim_request() -> CommandRequest {
    CommandRequest::encode(&Command::Swim(SwimChange {
        freq_hz: Some(0.5),
        ..SwimChange::default()
    }))
}

/// A viewer, a user whose line in the users file has spaces around the name (zenoh trims
/// them), a client of a fleet router linked with `--connect` (no user name), each asking with
/// the command's key and with wider selectors that include it: none reaches the daemon. The
/// operator, by the exact key, does; by a wider selector, does not.
#[test]
fn only_an_operator_reaches_the_command_and_only_by_its_own_key() {
    let Some(dir) = certs("acl") else { return };
    let _one = SERVING.lock().unwrap_or_else(|e| e.into_inner());
    let users = users_file(
        "acl",
        "op:op-pw\nviewer:view-pw\n  bob :bob-pw\nsalmon:salmon-pw\n",
    );
    let (_tuna, endpoint) = tls_bridge(
        "tuna",
        &dir,
        &[
            "--commands",
            "--users",
            users.to_str().unwrap(),
            "--operators",
            "op",
        ],
    );
    let (_salmon, fleet) = salmon_linked_to(&endpoint, &dir, &[]);
    let tls = client_tls(&dir, "ca.pem", false);
    let log = Arc::new(Mutex::new(vec![]));
    let server = FakeDaemon::start(7, Duration::ZERO, log.clone());
    let body = serde_json::to_vec(&swim_request()).unwrap();
    let wide = [
        "finforce/tuna/command/op",
        "finforce/tuna/command/bob",
        "finforce/tuna/command/*",
        "finforce/tuna/command/**",
        "finforce/tuna/command",
        "finforce/tuna/*",
        "finforce/tuna/**",
        "finforce/*/command",
        "finforce/**",
        "**",
    ];
    let plain = TlsFiles::default();
    let sessions = [
        (
            "viewer",
            session(&endpoint, Some(("viewer", "view-pw")), &tls),
        ),
        ("bob", session(&endpoint, Some(("bob", "bob-pw")), &tls)),
        (
            "the fleet router's user",
            session(&endpoint, Some(("salmon", "salmon-pw")), &tls),
        ),
        (
            "a client of the fleet router",
            session(&fleet, Some(("op", "op-pw")), &plain),
        ),
        (
            "the operator",
            session(&endpoint, Some(("op", "op-pw")), &tls),
        ),
    ];
    // every attempt at once, each bounded by its own timeout
    let mut pending = vec![];
    for (who, s) in &sessions {
        for sel in wide {
            if *who == "the operator" && sel == "finforce/tuna/command/op" {
                continue;
            }
            let replies = s
                .get(sel)
                .payload(body.clone())
                .target(QueryTarget::All)
                .timeout(Duration::from_secs(3))
                .wait()
                .unwrap();
            pending.push((who, sel, replies));
        }
    }
    for (who, sel, replies) in pending {
        while let Ok(r) = replies.recv() {
            if let Ok(sample) = r.result() {
                let a: RemoteReply = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                assert!(!a.accepted, "{who} got {sel} accepted: {a:?}");
            }
        }
    }
    // the operator's own command, by its key: the daemon's answer, after every attempt
    let o = RemoteOptions {
        tls,
        ..opts(&endpoint, Some(("op", "op-pw")))
    };
    let a = Remote::open(&o, "tuna")
        .unwrap()
        .call(&swim_request(), Duration::from_secs(10))
        .unwrap();
    assert!(a.accepted && a.generation == 7, "{a:?}");
    server.stop();
    let got = log.lock().unwrap();
    assert_eq!(
        got.len(),
        1,
        "only the operator's command reached the daemon: {got:?}"
    );
    // the bridge forwards it as sent, stamped, and names the operator it came from
    let (sent, want) = (got[0], swim_request());
    assert_eq!((sent.kind, sent.values), (want.kind, want.values));
    assert_eq!(sent.origin(), Some("op"));
    assert!(
        sent.session != 0 && sent.seq >= 1 && sent.expires_ms > 0,
        "{sent:?}"
    );
}

/// A viewer that declares complete queryables under the vehicle's keys answering "accepted",
/// liveliness tokens, and heartbeats and states under keys that include the vehicle's own,
/// cannot swallow an operator's e-stop nor pass for the bridge: the daemon gets the e-stop,
/// the answer is the daemon's, and the heartbeat the view keeps is the bridge's.
#[test]
fn a_viewer_that_answers_in_the_bridges_place_cannot_swallow_an_e_stop() {
    let _one = SERVING.lock().unwrap_or_else(|e| e.into_inner());
    let users = users_file("rogue", "op:op-pw\nviewer:view-pw\n");
    let (_b, endpoint) = bridge(&[
        "--commands",
        "--users",
        users.to_str().unwrap(),
        "--operators",
        "op",
    ]);
    let log = Arc::new(Mutex::new(vec![]));
    let server = FakeDaemon::start(3, Duration::ZERO, log.clone());
    let rogue = rogue::viewer(&endpoint, "viewer", "view-pw");
    let held = rogue::answer_in_the_bridges_place(&rogue);
    // and tokens, heartbeats and states under keys that include the vehicle's own: a
    // heartbeat naming another zenoh id would have its answers taken for the bridge's
    let mut tokens = vec![];
    for k in ["finforce/tuna/alive", "finforce/*/alive"] {
        tokens.push(rogue.liveliness().declare_token(k).wait().unwrap());
    }
    let forged = serde_json::json!({
        "vehicle": "tuna", "daemon_running": true, "last_cycle": 1, "forwarded": 1,
        "hz": 50.0, "commands": false, "bridge": "forged",
    })
    .to_string();
    let forging = Arc::new(AtomicBool::new(true));
    let forger = {
        let (rogue, forging) = (rogue.clone(), forging.clone());
        std::thread::spawn(move || {
            while forging.load(Ordering::Relaxed) {
                for k in ["finforce/*/heartbeat", "finforce/tuna/heartbeat"] {
                    let _ = rogue.put(k, forged.clone()).wait();
                }
                for k in ["finforce/*/state", "finforce/tuna/state"] {
                    let _ = rogue.put(k, b"forged".to_vec()).wait();
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let o = opts(&endpoint, Some(("op", "op-pw")));
    let r = Remote::open(&o, "tuna").unwrap();
    let a = r
        .call(
            &CommandRequest::encode(&Command::EStop),
            Duration::from_secs(10),
        )
        .unwrap();
    assert!(
        a.accepted && a.generation == 3 && a.reason == "latched",
        "{a:?}"
    );
    let beat = r.heartbeat().expect("the bridge's heartbeat");
    assert_ne!(beat.bridge, "forged", "{beat:?}");
    // no forged state reached the view (a forged one would not decode)
    assert!(r.next().is_ok());
    forging.store(false, Ordering::Relaxed);
    forger.join().unwrap();
    drop(tokens);
    server.stop();
    assert_eq!(log.lock().unwrap().len(), 1);
    drop(held);
}

/// Over TLS with client certificates: an operator's command reaches the daemon; a client
/// without a certificate, or trusting another CA, is refused at the connection; and a bridge
/// refuses at start to listen beyond loopback on plain TCP, or without users, and to link to
/// a router without TLS.
#[test]
fn tls_carries_the_bridge_and_plain_links_beyond_loopback_are_refused() {
    let Some(dir) = certs("mtls") else { return };
    let _one = SERVING.lock().unwrap_or_else(|e| e.into_inner());
    let users = users_file("mtls", "op:op-pw\n");
    let ca = path(&dir, "ca.pem");
    let (_b, endpoint) = tls_bridge(
        "tuna",
        &dir,
        &[
            "--tls-ca",
            &ca,
            "--users",
            users.to_str().unwrap(),
            "--commands",
            "--operators",
            "op",
        ],
    );
    let log = Arc::new(Mutex::new(vec![]));
    let server = FakeDaemon::start(5, Duration::ZERO, log.clone());
    let o = RemoteOptions {
        tls: client_tls(&dir, "ca.pem", true),
        ..opts(&endpoint, Some(("op", "op-pw")))
    };
    let a = Remote::open(&o, "tuna")
        .unwrap()
        .call(&swim_request(), Duration::from_secs(10))
        .unwrap();
    assert!(a.accepted && a.generation == 5, "{a:?}");
    for (tls, who) in [
        (client_tls(&dir, "ca.pem", false), "no client certificate"),
        (client_tls(&dir, "rogue-ca.pem", true), "another CA"),
    ] {
        let e = Remote::open(&RemoteOptions { tls, ..o.clone() }, "tuna")
            .err()
            .unwrap_or_else(|| panic!("{who}: connected"))
            .to_string();
        assert!(e.contains("cannot reach"), "{who}: {e}");
    }
    server.stop();
    assert_eq!(log.lock().unwrap().len(), 1);
    let far = format!("0.0.0.0:{}", free_port());
    let (tcp_far, tls_far) = (format!("tcp/{far}"), format!("tls/{far}"));
    let (cert, key) = (path(&dir, "bridge.pem"), path(&dir, "bridge.key"));
    let local = format!("tcp/127.0.0.1:{}", free_port());
    for (args, says) in [
        (vec!["--listen", &tcp_far], "only with TLS"),
        (
            vec!["--listen", &tls_far, "--tls-cert", &cert, "--tls-key", &key],
            "every client must authenticate: --users FILE",
        ),
        (
            vec!["--listen", &local, "--connect", &endpoint],
            "--users FILE",
        ),
        (
            vec![
                "--listen",
                &local,
                "--users",
                users.to_str().unwrap(),
                "--connect",
                &local,
            ],
            "needs TLS",
        ),
    ] {
        let out = std::process::Command::new(FINCTL)
            .args(["bridge", "--vehicle", "tuna"])
            .args(&args)
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(says), "{args:?}: {e}");
    }
}

/// With remote commands off, a command is refused by the bridge's access control for every
/// user, and the remote finctl says why (the bridge's heartbeat tells it); the e-stop still
/// goes through.
#[test]
fn with_remote_commands_off_a_command_is_refused_and_said_so() {
    let _one = SERVING.lock().unwrap_or_else(|e| e.into_inner());
    let (_b, endpoint) = bridge(&[]);
    let log = Arc::new(Mutex::new(vec![]));
    let server = FakeDaemon::start(4, Duration::ZERO, log.clone());
    let r = Remote::open(&opts(&endpoint, None), "tuna").unwrap();
    // the bound is on an event (the bridge's first heartbeat), never a pace
    let a = r.call(&swim_request(), WAIT).unwrap();
    assert!(
        !a.accepted && a.reason.contains("remote commands are off"),
        "{a:?}"
    );
    let a = r
        .call(
            &CommandRequest::encode(&Command::EStop),
            Duration::from_secs(10),
        )
        .unwrap();
    assert!(a.accepted && a.generation == 4, "{a:?}");
    server.stop();
    assert!(log.lock().unwrap().iter().all(CommandRequest::is_estop));
}

/// A fleet: a second vehicle's bridge links to the first (`--connect`), and a client of the
/// first lists both, each with its own heartbeat, and watches either.
#[test]
fn a_client_of_one_bridge_lists_every_vehicle_linked_to_it() {
    let Some(dir) = certs("fleet") else { return };
    let _one = PUBLISHING.lock().unwrap_or_else(|e| e.into_inner());
    let users = users_file("fleet", "op:op-pw\nsalmon:salmon-pw\n");
    let (tuna, endpoint) = tls_bridge(
        "tuna",
        &dir,
        &["--users", users.to_str().unwrap(), "--fleet", "salmon"],
    );
    let (salmon, _) = salmon_linked_to(&endpoint, &dir, &["--hz", "20"]);
    // as in finforced: the relay forwards to finforce/view, where the bridge attaches
    let _relay = Relay::start().unwrap();
    let mut p = StatePublisher::create().unwrap();
    let mut k = 0;
    let o = RemoteOptions {
        tls: client_tls(&dir, "ca.pem", false),
        ..opts(&endpoint, Some(("op", "op-pw")))
    };
    // the second router's liveliness token reaches the first once the two have linked
    let end = Instant::now() + WAIT;
    let vehicles = loop {
        p.publish(&sample(k));
        k += 1;
        let v = list(&o, Duration::from_secs(2)).unwrap();
        if v.len() == 2 && v.iter().all(|(_, h)| h.is_some()) {
            break v;
        }
        assert!(Instant::now() < end, "never listed both vehicles: {v:?}");
    };
    let names: Vec<&str> = vehicles.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["salmon", "tuna"]);
    for (name, beat) in &vehicles {
        let beat = beat.as_ref().unwrap();
        assert_eq!(&beat.vehicle, name);
        assert_eq!(beat.hz, if name == "salmon" { 20.0 } else { 50.0 });
    }
    // the far vehicle's state comes through the near router
    let r = Remote::open(&o, "salmon").unwrap();
    let mut seen = vec![];
    publish_until(&mut p, &mut k, &r, |s| {
        seen.push(s.cycle);
        seen.len() == 5
    });
    for w in seen.windows(2) {
        assert_eq!(w[1] - w[0], 20, "{seen:?}");
    }
    salmon.kill();
    tuna.kill();
}

/// On a fleet router (tuna, with salmon's bridge linked in as `--fleet salmon`), a viewer
/// cannot pose as another vehicle: its complete queryables on salmon's e-stop key answering
/// "accepted", its forged heartbeats and tokens under salmon's keys and a vehicle of its own
/// are dropped by tuna's access control, and a client of tuna that e-stops salmon gets the
/// answer of salmon's bridge, which reached the daemon. The fleet router's own login cannot
/// speak for tuna either.
#[test]
fn on_a_fleet_router_a_viewer_cannot_pose_as_another_vehicle() {
    let Some(dir) = certs("fleet-rogue") else {
        return;
    };
    let _one = SERVING.lock().unwrap_or_else(|e| e.into_inner());
    let users = users_file(
        "fleet-rogue",
        "op:op-pw\nsalmon:salmon-pw\nviewer:view-pw\n",
    );
    let (_tuna, endpoint) = tls_bridge(
        "tuna",
        &dir,
        &["--users", users.to_str().unwrap(), "--fleet", "salmon"],
    );
    let (_salmon, _) = salmon_linked_to(&endpoint, &dir, &[]);
    let log = Arc::new(Mutex::new(vec![]));
    let server = FakeDaemon::start(8, Duration::ZERO, log.clone());
    let tls = client_tls(&dir, "ca.pem", false);
    let rogue = session(&endpoint, Some(("viewer", "view-pw")), &tls);
    let held = rogue::answer_on(
        &rogue,
        &[
            "finforce/salmon/estop",
            "finforce/salmon/**",
            "finforce/*/estop",
        ],
    );
    let tokens: Vec<_> = ["finforce/salmon/alive", "finforce/marlin/alive"]
        .iter()
        .map(|k| rogue.liveliness().declare_token(*k).wait().unwrap())
        .collect();
    let forged = serde_json::json!({
        "vehicle": "salmon", "daemon_running": true, "last_cycle": 1, "forwarded": 1,
        "hz": 50.0, "commands": false, "bridge": "forged",
    })
    .to_string();
    let o = RemoteOptions {
        tls,
        ..opts(&endpoint, Some(("op", "op-pw")))
    };
    // salmon's token reaches tuna once the two have linked: an event, bounded
    let end = Instant::now() + WAIT;
    let r = loop {
        for _ in 0..3 {
            let _ = rogue
                .put("finforce/salmon/heartbeat", forged.clone())
                .wait();
        }
        match Remote::open(&o, "salmon") {
            Ok(r) => break r,
            Err(e) => assert!(Instant::now() < end, "salmon never reachable: {e}"),
        }
    };
    // the e-stop of `r`'s vehicle, answered by that vehicle's own bridge (the daemon's reply)
    let estop_answered_by_its_bridge = |r: &Remote| {
        let a = r
            .call(
                &CommandRequest::encode(&Command::EStop),
                Duration::from_secs(10),
            )
            .unwrap();
        assert!(
            a.accepted && a.generation == 8 && a.reason == "latched",
            "{}: {a:?}",
            r.vehicle()
        );
        assert_ne!(r.heartbeat().map(|h| h.bridge).as_deref(), Some("forged"));
    };
    estop_answered_by_its_bridge(&r);
    // the rogue's own vehicle is not listed: only the bridges' tokens reach a client
    let names: Vec<String> = list(&o, Duration::from_secs(2))
        .unwrap()
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    assert!(!names.contains(&"marlin".to_string()), "{names:?}");
    // nor may the fleet router itself speak for tuna: a session with its login answers on
    // tuna's e-stop keys and forges tuna's heartbeat; tuna's own bridge answers
    let fleet_rogue = session(&endpoint, Some(("salmon", "salmon-pw")), &o.tls);
    let held_by_fleet =
        rogue::answer_on(&fleet_rogue, &["finforce/tuna/estop", "finforce/tuna/**"]);
    let forged_tuna = forged.replace("salmon", "tuna");
    for _ in 0..3 {
        let _ = fleet_rogue
            .put("finforce/tuna/heartbeat", forged_tuna.clone())
            .wait();
    }
    estop_answered_by_its_bridge(&Remote::open(&o, "tuna").unwrap());
    server.stop();
    let got = log.lock().unwrap();
    assert!(
        got.len() == 2 && got.iter().all(CommandRequest::is_estop),
        "{got:?}"
    );
    drop(held_by_fleet);
    drop(tokens);
    drop(held);
}

/// Latency (CLOCK_MONOTONIC publish -> remote receipt, one host) and payload bandwidth: a
/// thread publishes at the daemon's pace, this one blocks on the remote receive.
#[test]
#[ignore]
fn remote_latency_and_bandwidth() {
    let _one = PUBLISHING.lock().unwrap_or_else(|e| e.into_inner());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    let publisher = std::thread::spawn(move || {
        // iceoryx2 ports stay on the thread that made them
        // as in finforced: the relay forwards to finforce/view, where the bridge attaches
        let _relay = Relay::start().unwrap();
        let mut p = StatePublisher::create().unwrap();
        let mut k = 0;
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            p.publish(&sample(k));
            k += 1;
            std::thread::sleep(Duration::from_micros(2500));
        }
    });
    for hz in ["50", "400"] {
        let (b, endpoint) = bridge(&["--hz", hz]);
        let r = Remote::open(&opts(&endpoint, None), "tuna").unwrap();
        let (mut lat, mut bytes) = (vec![], 0usize);
        let want = if hz == "50" { 500 } else { 4000 };
        // the first states may be old (the service's history): from the second on
        r.wait(WAIT).unwrap().expect("a first state");
        let t0 = Instant::now();
        while lat.len() < want {
            let s = r.wait(WAIT).unwrap().expect("a state");
            lat.push(monotonic_now_ns().saturating_sub(s.published_mono_ns));
            bytes += encode_state(&s).len();
        }
        let secs = t0.elapsed().as_secs_f64();
        lat.sort_unstable();
        let q = |f: f64| lat[((lat.len() - 1) as f64 * f) as usize] as f64 / 1e3;
        println!(
            "bridge --hz {hz}: {} states in {secs:.1} s ({:.0} Hz), latency p50 {:.0} us, p99 {:.0} us, \
             max {:.0} us; payload {} bytes per state, {:.1} kB/s",
            lat.len(),
            lat.len() as f64 / secs,
            q(0.5),
            q(0.99),
            q(1.0),
            bytes / lat.len(),
            bytes as f64 / secs / 1e3
        );
        b.kill();
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    publisher.join().unwrap();
}
