//! Contact over vcan0: `finsim can --lockstep` pushes on link 4's rod (a force pulse, the
//! plant's truth, never on the bus), finforced finds it from the load cells and DVRTs alone,
//! link 4 gives way (a soft spring) and the others hold, `finctl status`, the heartbeat frame
//! and finlog's file show the latched contact, the emulator's contact log holds the force, and
//! `finctl reset` returns every link to its configured mode.

use std::path::PathBuf;

use super::commands::{ok, status_until};
use super::daemon::{config_file, daemon, finlog, log_files, still};
use super::{vcan, Proc, Tap};
use finforce::can::codec::Msg;
use finforce::can::{decode, Rx};

#[test]
fn a_contact_in_the_emulator_is_found_shown_logged_and_reset() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("contact.toml", &still());
    let truth = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("contact-truth.csv");
    let _ = std::fs::remove_file(&truth);
    let emu = Proc::emu(&[
        "--lockstep",
        "--contact",
        "pulse:link=4,force=300,at=2,for=1",
        "--contact-log",
        truth.to_str().unwrap(),
    ]);
    let (dir, log) = finlog("finlog-contact", &[]);
    let rec = Tap::start();
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");

    let s = status_until("a contact on link 4", |s| {
        s["links"][3]["contact"]["latched"] == 1
    });
    let found_at = s["cycle"].as_u64().unwrap();
    assert_eq!(s["links"][3]["mode_name"], "spring", "link 4 gives: {s}");
    for n in [0, 1] {
        // position links held where they are, as stiff springs
        assert_eq!(s["links"][n]["mode_name"], "spring", "link {}: {s}", n + 1);
    }
    let text = ok(&["status"]);
    assert!(text.contains("contact: LATCHED on link"), "{text}");

    // after the push has ended, a reset resumes the configured modes
    status_until("the push over", |s| s["cycle"].as_u64().unwrap() >= 1400);
    let out = ok(&["reset"]);
    assert!(out.contains("links are healthy"), "{out}");
    let s = status_until("the contact cleared", |s| {
        (0..4).all(|n| s["links"][n]["contact"]["latched"] == 0)
    });
    for (n, mode) in ["position", "position", "spring", "position"]
        .iter()
        .enumerate()
    {
        assert_eq!(s["links"][n]["mode_name"], *mode, "link {}: {s}", n + 1);
    }

    d.signal(libc::SIGTERM);
    d.expect_line("stopped after");
    d.wait_success();
    log.signal(libc::SIGTERM);
    log.expect_line("stopped:");
    log.wait_success();
    let frames = rec.finish();
    let summary = emu.stop();
    // the heartbeat said so on the bus
    let beats: Vec<[bool; 4]> = frames
        .iter()
        .filter_map(|f| match decode(f) {
            Ok(Rx {
                msg: Msg::Heartbeat(h),
                ..
            }) => Some(h.contact),
            _ => None,
        })
        .collect();
    assert!(
        beats.iter().any(|c| c[3]),
        "{} heartbeats, none with link 4 in contact",
        beats.len()
    );
    // the emulator's clock counts periods in floating point: a pulse of 1 s is 400 +- 1
    let periods = super::number_before(&summary, "contact in ", " periods (peak 300.0 N)");
    assert!((399..=401).contains(&periods), "{summary}");

    // the log: latched from the cycle the status first showed (or before), cleared by the reset
    let mut latched = vec![];
    for f in log_files(&dir) {
        finforce::logger::mcap::scan(&f, |m| {
            if m["links"][3]["contact"]["latched"] == 1 {
                latched.push(m["cycle"].as_u64().unwrap());
            }
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
    }
    let first = *latched.first().expect("a latched contact in the log");
    // the push starts at the emulator's 2 s (cycle 800); the detector needs a few cycles
    assert!(
        (800..=found_at).contains(&first),
        "first latched at cycle {first}"
    );
    // the emulator's truth: 300 N from 2 s for 1 s
    let rows: Vec<(f64, f64)> = std::fs::read_to_string(&truth)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let (t, f) = l.split_once(',').unwrap();
            (t.parse().unwrap(), f.parse().unwrap())
        })
        .collect();
    let pushed: Vec<&(f64, f64)> = rows.iter().filter(|r| r.1 != 0.0).collect();
    assert!(
        (399..=401).contains(&pushed.len()),
        "{} rows pushed",
        pushed.len()
    );
    assert!(pushed
        .iter()
        .all(|r| r.1 == 300.0 && (2.0..3.01).contains(&r.0)));
}
