//! Operator commands end to end in one process: finctl's [`CommandClient`] on its own thread,
//! the daemon's [`Desk`] on the "main" thread, both over real iceoryx2 `finforce/command`, and
//! the daemon's loop on a third thread against the lock-step emulator ([`LocalBus`]).
//! Accepted changes apply at exactly the cycle the reply names; rejected ones change nothing
//! and say why. Across vcan0 with the real binaries: `tests/vcan/commands.rs`.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use finforce::contract::CycleState;
use finforce::daemon::advisory::Advisory;
use finforce::daemon::command::{Command, LinkChange, SwimChange};
use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run, Control, Daemon, LockstepClock, Params, Publisher};
use finforce::emu::{EmuConfig, Emulator, LocalBus};
use finforce::ipc::command_service::{
    stamp_ms, CommandClient, CommandReply, CommandRequest, CommandServer,
};
use finforce::ipc::desk::{Decision, Desk};
use finforce::model::presets;

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");

/// What the test keeps of each cycle (the loop runs fast; a whole state each would be large).
#[derive(Debug, Clone, Copy)]
struct Seen {
    cycle: u64,
    generation: u64,
    ks3: f64,
    x0_3: f64,
    amp2_rad: f64,
    estop: bool,
    u: [f64; 4],
}

#[derive(Default)]
struct Keep(Vec<Seen>);

impl Publisher for Keep {
    fn publish(&mut self, s: &CycleState) {
        self.0.push(Seen {
            cycle: s.cycle,
            generation: s.generation,
            ks3: s.links[2].setpoint.ks_n_per_m,
            x0_3: s.links[2].setpoint.x0_m,
            amp2_rad: s.links[1].setpoint.swim_amp_rad,
            estop: s.estop == 1,
            u: s.links.map(|l| l.u),
        });
    }
}

fn set3(change: LinkChange) -> Command {
    Command::SetLink { link: 2, change }
}

fn malformed() -> CommandRequest {
    // not an e-stop: an e-stop is latched whatever its version
    let mut r = CommandRequest::encode(&Command::Reset { mask: 0x0F });
    r.version = 9;
    r
}

#[test]
fn commands_apply_at_the_cycle_they_name_and_rejections_change_nothing() {
    let cfg = Config::from_toml(EXAMPLE, "example").unwrap();
    let ctl = Arc::new(Control::default());
    let params = Box::new(Params::build(&cfg).unwrap());
    let loop_ctl = Arc::clone(&ctl);
    let control = std::thread::spawn(move || {
        let emu = Emulator::new(presets::load("vcuuv").unwrap(), EmuConfig::lockstep(1));
        let mut bus = LocalBus::new(emu);
        let mut d = Daemon::new(params, Instant::now());
        let mut clock = LockstepClock {
            timeout: Duration::from_millis(1),
        };
        let mut keep = Keep::default();
        run(&mut d, &mut bus, &mut clock, &mut keep, &loop_ctl, None);
        keep.0
    });
    let mut desk = Desk::new(cfg.clone(), Some(CommandServer::create().unwrap()));
    // stiff enough to stay inside the soft limit beside the swim (at 35 kN/m and 1 mm the rod
    // is predicted at 13.5 mm, past it: a note)
    let spring = set3(LinkChange {
        ks_n_per_m: Some(40_000.0),
        x0_mm: Some(1.0),
        ..LinkChange::default()
    });
    let too_stiff = set3(LinkChange {
        ks_n_per_m: Some(5.0e6),
        ..LinkChange::default()
    });
    let no_link = Command::SetLink {
        link: 4,
        change: LinkChange {
            ks_n_per_m: Some(1.0),
            ..LinkChange::default()
        },
    };
    let mut wide = SwimChange::default();
    wide.amp_deg[0] = Some(40.0);
    let mut narrow = SwimChange::default();
    narrow.amp_deg[1] = Some(3.0);
    // valid, but faster than position mode was measured to follow: applied, with a note
    let fast = SwimChange {
        freq_hz: Some(3.0),
        ..SwimChange::default()
    };
    let script = vec![
        CommandRequest::encode(&spring),
        CommandRequest::encode(&too_stiff),
        CommandRequest::encode(&no_link),
        CommandRequest::encode(&Command::Swim(wide)),
        malformed(),
        CommandRequest::encode(&Command::Swim(narrow)),
        CommandRequest::encode(&Command::Swim(fast)),
        CommandRequest::encode(&Command::EStop),
        CommandRequest::encode(&Command::Reset { mask: 0x0F }),
    ];
    let operator = std::thread::spawn(move || {
        let c = CommandClient::open("finforce-test-operator").unwrap();
        let mut replies: Vec<CommandReply> = vec![];
        for r in &script {
            let t = Instant::now();
            replies.push(c.call_raw(r, Duration::from_secs(10)).unwrap());
            // a figure, not a check: the desk polls every 1 ms here (10 ms in finforced)
            eprintln!("command kind {}: answered in {:?}", r.kind, t.elapsed());
            // let the loop run between commands
            std::thread::sleep(Duration::from_millis(20));
        }
        // a recorded request, sent again as it is, and one past its expiry: refused
        let mut r = CommandRequest::encode(&Command::Reset { mask: 0x0F });
        (r.session, r.seq, r.expires_ms) = (42, 1, stamp_ms() + 30_000);
        let wait = Duration::from_secs(10);
        let again = [
            c.call_exact(&r, wait).unwrap(),
            c.call_exact(&r, wait).unwrap(),
        ];
        (r.seq, r.expires_ms) = (2, stamp_ms() - 1);
        let late = c.call_exact(&r, wait).unwrap();
        (replies, again, late)
    });
    let mut decisions = vec![];
    while !operator.is_finished() {
        decisions.extend(desk.poll(&ctl).unwrap());
        std::thread::sleep(Duration::from_millis(1));
    }
    let (replies, again, late) = operator.join().unwrap();
    // a few more cycles after the reset, then stop
    let after = ctl.cycles.load(Ordering::Relaxed) + 50;
    while ctl.cycles.load(Ordering::Relaxed) < after {
        std::thread::sleep(Duration::from_millis(1));
    }
    ctl.stop.store(true, Ordering::Relaxed);
    desk.close(&ctl);
    let seen = control.join().unwrap();

    let [sp, stiff, nolink, wide, bad, narrow, fast, estop, reset] = replies.try_into().unwrap();
    for (r, what) in [(&stiff, "stiff"), (&nolink, "no link"), (&wide, "wide")] {
        assert!(!r.is_accepted(), "{what}: {}", r.reason());
        assert!(r.reason().ends_with("nothing changed"), "{}", r.reason());
        assert_eq!(r.generation, 1, "{what}: the generation stays");
    }
    assert!(
        stiff.reason().starts_with("link 3: ks_n_per_m = 5000000"),
        "{}",
        stiff.reason()
    );
    assert!(
        stiff
            .reason()
            .contains("at most safety.ks_max_n_per_m = 100000"),
        "{}",
        stiff.reason()
    );
    assert!(
        nolink.reason().contains("unknown link 5"),
        "{}",
        nolink.reason()
    );
    assert!(
        wide.reason().contains("swim.amp_deg[0]") && wide.reason().contains("soft position"),
        "{}",
        wide.reason()
    );
    assert!(!bad.is_accepted() && bad.reason().contains("version 9"));
    assert!(sp.is_accepted() && narrow.is_accepted() && estop.is_accepted() && reset.is_accepted());
    assert!(fast.is_accepted(), "{}", fast.reason());
    assert_eq!(
        (sp.generation, narrow.generation, fast.generation),
        (1, 2, 3)
    );
    for r in [&sp, &narrow] {
        assert!(!r.reason().contains("NOTE"), "{}", r.reason());
    }
    assert!(
        fast.reason()
            .contains("NOTE swim.freq_hz = 3 Hz is above 2 Hz")
            && fast.reason().contains("links 1, 2, 4 will lag it"),
        "{}",
        fast.reason()
    );
    // the 3 Hz swim also pushes link 3's spring past the soft limit through the chain (no
    // spring up to 100 kN/m holds it there): logged, after the swim's own note in the reply
    let advice = desk.take_advisories();
    assert_eq!(advice.len(), 2, "logged once each: {advice:?}");
    assert!(
        matches!(advice[0], Advisory::SwimFasterThanTracked { .. })
            && matches!(
                advice[1],
                Advisory::SpringSwingsPastSoftLimit { link: 3, .. }
            ),
        "{advice:?}"
    );
    assert!(desk.take_advisories().is_empty());

    // each change applies at exactly the cycle its reply names, and never before
    for g in 0..=3 {
        assert!(seen.iter().any(|s| s.generation == g), "generation {g} ran");
    }
    for s in &seen {
        let g = if s.cycle >= fast.cycle {
            3
        } else if s.cycle >= narrow.cycle {
            2
        } else if s.cycle >= sp.cycle {
            1
        } else {
            0
        };
        assert_eq!(s.generation, g, "cycle {}", s.cycle);
        let (ks, x0) = if g >= 1 {
            (40_000.0, 1e-3)
        } else {
            (20_000.0, 0.0)
        };
        assert_eq!((s.ks3, s.x0_3), (ks, x0), "cycle {}", s.cycle);
        let amp = if g >= 2 { 3.0 } else { 6.0 };
        assert!((s.amp2_rad - f64::to_radians(amp)).abs() < 1e-12);
    }
    // the e-stop and the reset are answered at once with the loop's cycle counter, which the
    // loop may be in the middle of: each takes effect within one cycle of the one named (the
    // e-stop latched from the second cycle after its reply at the latest, until the reset)
    let stopped: Vec<&Seen> = seen
        .iter()
        .filter(|s| s.cycle > estop.cycle + 1 && s.cycle < reset.cycle)
        .collect();
    assert!(!stopped.is_empty());
    for s in &stopped {
        assert!(
            s.estop && s.u == [0.0; 4],
            "cycle {} (e-stop reply {}, reset reply {}) estop {} u {:?}",
            s.cycle,
            estop.cycle,
            reset.cycle,
            s.estop,
            s.u
        );
    }
    let last = seen.last().unwrap();
    assert!(!last.estop, "the reset of all links clears the e-stop");
    // the desk's running configuration holds the three accepted changes only
    let mut expect = cfg.clone();
    expect.link[2].ks_n_per_m = 40_000.0;
    expect.link[2].x0_mm = 1.0;
    expect.swim.amp_deg[1] = 3.0;
    expect.swim.freq_hz = 3.0;
    assert_eq!(desk.running(), &expect);
    assert!(again[0].is_accepted(), "{}", again[0].reason());
    assert!(
        !again[1].is_accepted() && again[1].reason().contains("already taken"),
        "{}",
        again[1].reason()
    );
    assert!(
        !late.is_accepted() && late.reason().contains("expired"),
        "{}",
        late.reason()
    );
    let rejected = decisions
        .iter()
        .filter(|d| matches!(d, Decision::Rejected { .. }))
        .count();
    assert_eq!(rejected, 6);
    // every decision names its sender: this test's own process
    let me = format!("(pid {}, uid ", std::process::id());
    for d in &decisions {
        let (Decision::Applied { from, .. } | Decision::Rejected { from, .. }) = d;
        assert!(from.to_string().contains(&me), "{from}");
        assert_eq!(from.remote_user, None);
    }
}
