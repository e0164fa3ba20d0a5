//! finforced and `finsim can` survive their bus: vcan0 taken down for a
//! second and brought back, then deleted and re-created, under a running lock-step pair. Both
//! processes keep running, the daemon says once that the bus is failing and once that it is
//! back, its links fault on the missing inputs, and a reset (SIGUSR2) brings them back. Every
//! wait is for a line the daemon prints; the one second the interface stays down is the
//! injected fault, not a race.

use std::process::Command;
use std::time::{Duration, Instant};

use super::daemon::lockstep_pair;
use super::{vcan, Proc, IFACE, WAIT};

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// vcan0 exists and is up again when the test ends, passed or not.
struct Restore;

impl Drop for Restore {
    fn drop(&mut self) {
        if !std::path::Path::new(&format!("/sys/class/net/{IFACE}")).exists() {
            ip(&["link", "add", "dev", IFACE, "type", "vcan"]);
        }
        ip(&["link", "set", IFACE, "up"]);
    }
}

/// Reset (SIGUSR2) until every link's fault is cleared: a reset is refused while a link's
/// inputs are still missing, and the emulator may reopen its socket up to a second after the
/// daemon is back.
fn reset_all(d: &Proc) {
    let end = Instant::now() + WAIT;
    let mut cleared = [false; 4];
    while cleared != [true; 4] {
        assert!(Instant::now() < end, "links {cleared:?} never came back");
        d.signal(libc::SIGUSR2);
        while let Some(l) = d.line_within("fault cleared", Duration::from_millis(500)) {
            for (n, c) in cleared.iter_mut().enumerate() {
                *c |= l.contains(&format!("link {}:", n + 1));
            }
            if cleared == [true; 4] {
                break;
            }
        }
    }
}

/// Wait for the daemon to say the bus is failing and every link to fault on its missing
/// inputs, in whichever order the lines come.
fn failing_and_faulted(d: &Proc) {
    let end = Instant::now() + WAIT;
    let (mut failing, mut faulted) = (false, [false; 4]);
    while !(failing && faulted == [true; 4]) {
        let left = end.saturating_duration_since(Instant::now());
        let l = d
            .line_within("", left)
            .unwrap_or_else(|| panic!("failing {failing}, faulted {faulted:?}"));
        failing |= l.contains("CAN bus failing");
        for (n, f) in faulted.iter_mut().enumerate() {
            // sensor-missing, or hpu-low-pressure where the HPU's frame is missing too
            *f |= l.contains(&format!("link {}: FAULT ", n + 1));
        }
    }
}

#[test]
fn the_daemon_and_the_emulator_survive_the_interface_going_down_and_being_recreated() {
    let Some(_bus) = vcan() else { return };
    let required = std::env::var("FINFORCE_VCAN").as_deref() == Ok("require");
    let (emu, d, _cfg) = lockstep_pair("still-bus.toml");
    let _restore = Restore;
    if !ip(&["link", "set", IFACE, "down"]) {
        assert!(
            !required,
            "FINFORCE_VCAN=require but `ip link set {IFACE} down` failed"
        );
        eprintln!("not allowed to take {IFACE} down here: not checked");
        return;
    }
    failing_and_faulted(&d);
    std::thread::sleep(std::time::Duration::from_secs(1));
    assert!(ip(&["link", "set", IFACE, "up"]));
    d.expect_line("CAN bus back");
    reset_all(&d);

    // deleted and re-created: a new interface index, so both sockets must be reopened
    assert!(ip(&["link", "delete", IFACE]));
    failing_and_faulted(&d);
    assert!(ip(&["link", "add", "dev", IFACE, "type", "vcan"]));
    assert!(ip(&["link", "set", IFACE, "up"]));
    let back = d.expect_line("CAN bus back");
    assert!(!back.contains("reopened 0 time"), "{back}");
    reset_all(&d);

    d.signal(libc::SIGTERM);
    let summary = d.lines_until("stopped after");
    let bus = d.expect_line("bus errors:");
    d.wait_success();
    assert!(
        summary.iter().all(|l| !l.contains("panicked")),
        "{summary:?}"
    );
    assert!(
        bus.contains("interface-down") && !bus.contains(" 0 interface-down"),
        "{bus}"
    );
    assert!(!bus.contains("reopened 0 time"), "{bus}");
    let line = emu.stop();
    assert!(
        line.contains("socket reopens") && !line.contains(" 0 socket reopens"),
        "{line}"
    );
}

/// vcan0's queueing discipline back to none when the test ends, passed or not.
struct NoQdisc;

impl Drop for NoQdisc {
    fn drop(&mut self) {
        let _ = Command::new("tc")
            .args(["qdisc", "del", "dev", IFACE, "root"])
            .status();
    }
}

#[test]
fn a_saturated_transmit_queue_faults_the_links_and_never_stops_the_daemon() {
    let Some(_bus) = vcan() else { return };
    let required = std::env::var("FINFORCE_VCAN").as_deref() == Ok("require");
    let (emu, d, _cfg) = lockstep_pair("still-txfull.toml");
    // a bus far too slow for its traffic: an 8 kbit/s token bucket (about 60 frames/s)
    // holding 1 kB. The pair's own frames (nine a cycle) fill it at any speed the machine
    // runs lock-step; a rate near the offered load (200 kbit/s once) made the test depend
    // on how fast a loaded VM runs
    let limited = Command::new("tc")
        .args(["qdisc", "replace", "dev", IFACE, "root", "tbf"])
        .args(["rate", "8kbit", "burst", "2k", "limit", "1k"])
        .status()
        .is_ok_and(|s| s.success());
    if !limited {
        assert!(
            !required,
            "FINFORCE_VCAN=require but tc could not limit {IFACE}"
        );
        eprintln!("cannot add a qdisc to {IFACE} here: not checked");
        return;
    }
    let _restore = NoQdisc;
    // a frame a millisecond, far past the bucket's rate: a gap of 0 spun a virtual CPU of a
    // slow VM on refused writes and starved the pair past the wait below
    let mut flood = Command::new("cangen")
        .args([IFACE, "-g", "1", "-I", "123", "-L", "8", "-i"])
        .spawn()
        .expect("cangen (can-utils)");
    // the queue's line and every link's fault, in whichever order they come: on a loaded
    // VM the pair reaches the full queue only after many slow cycles, so the wait is long
    let end = Instant::now() + 4 * WAIT;
    let (mut full, mut faulted) = (None, [false; 4]);
    while full.is_none() || faulted != [true; 4] {
        let left = end.saturating_duration_since(Instant::now());
        let l = d
            .line_within("", left)
            .unwrap_or_else(|| panic!("queue full said: {full:?}, faulted {faulted:?}"));
        if l.contains("CAN transmit queue full") {
            full = Some(l.clone());
        }
        for (n, f) in faulted.iter_mut().enumerate() {
            *f |= l.contains(&format!("link {}: FAULT ", n + 1));
        }
    }
    let full = full.unwrap();
    let _ = flood.kill();
    let _ = flood.wait();
    drop(_restore);
    d.expect_line("transmit queue accepts frames again");
    reset_all(&d);
    d.signal(libc::SIGTERM);
    let summary = d.lines_until("stopped after");
    let bus = d.expect_line("bus errors:");
    d.wait_success();
    emu.stop();
    eprintln!("{full}\n{bus}");
    assert!(
        summary.iter().all(|l| !l.contains("panicked")),
        "{summary:?}"
    );
    assert!(
        bus.contains("tx-queue-full") && !bus.contains(" 0 tx-queue-full"),
        "{bus}"
    );
}
