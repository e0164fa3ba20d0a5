//! Replay of a logged run through the daemon's own cycle code. A run of the
//! daemon's real cycle ([`run_cycle`]) against the in-process emulator, with a configuration
//! change, an overrun's skipped periods, an e-stop and a reset in it, is logged by finlog's own
//! writer ([`McapLog`], rotated into several files, each configuration as `finforce/config`
//! publishes it), read back and replayed: every command is bit-identical. With another
//! controller the differences are reported; a log with cycles missing or starting mid-run says
//! why it cannot be identical.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use finforce::contract::CycleState;
use finforce::control::force::ControllerKind;
use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run_cycle, Daemon, LockstepClock, Params};
use finforce::daemon::fault::Requests;
use finforce::emu::{EmuConfig, Emulator, LocalBus};
use finforce::ipc::config_feed::config_text;
use finforce::logger::mcap::McapLog;
use finforce::model::presets;
use finforce::sim::log_replay::{self, Options, ReplayError};

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");
const CYCLES: u64 = 2400;
/// The configuration change (generation 1) applies from this cycle.
const CHANGE: u64 = 700;
/// Three periods are skipped before this cycle (an overrun).
const GAP: u64 = 1000;
const ESTOP: u64 = 1300;
const RESET: u64 = 1500;

fn configs() -> [Config; 2] {
    let stiffer = EXAMPLE.replace("ks_n_per_m = 20000.0", "ks_n_per_m = 35000.0");
    assert_ne!(stiffer, EXAMPLE);
    [EXAMPLE, &stiffer].map(|t| Config::from_toml(t, "finforced.toml").unwrap())
}

/// The daemon's cycle on the example configuration, against the emulator, in lock-step.
fn record() -> Vec<CycleState> {
    let [cfg0, cfg1] = configs();
    let emu = Emulator::new(presets::load("vcuuv").unwrap(), EmuConfig::lockstep(7));
    let mut bus = LocalBus::new(emu);
    let mut clock = LockstepClock {
        timeout: Duration::from_millis(50),
    };
    let mut d = Daemon::new(Box::new(Params::build(&cfg0).unwrap()), Instant::now());
    let mut states: Vec<CycleState> = vec![];
    for k in 0..=CYCLES {
        if k == CHANGE {
            let mut p = Params::build(&cfg1).unwrap();
            p.generation = 1;
            d.apply(Box::new(p));
        }
        if k == GAP {
            d.skipped(3);
        }
        let req = Requests {
            estop: k == ESTOP,
            reset: if k == RESET { 0x0F } else { 0 },
        };
        run_cycle(
            &mut d,
            &mut bus,
            &mut clock,
            &mut states,
            req,
            Instant::now(),
            k == CYCLES,
        );
    }
    states
}

/// Log `states` as finlog does, rotated every megabyte of messages; the files in order.
fn write_log(name: &str, states: &[CycleState], with_configs: bool) -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    let mut l = McapLog::new(&dir, 1).unwrap();
    let texts = configs().map(|c| config_text(0, &c).unwrap());
    if with_configs {
        l.write_config(0, &texts[0], 1).unwrap();
    }
    let mut changed = false;
    for s in states {
        if with_configs && s.cycle >= CHANGE - 3 && !changed {
            // the desk publishes a change before the loop takes it (and a finlog that
            // attaches later gets it from the service's history)
            l.write_config(1, &texts[1], s.cycle + 1).unwrap();
            changed = true;
        }
        l.write(s, s.cycle + 1).unwrap();
    }
    l.finish_file().unwrap();
    l.paths.clone()
}

#[test]
fn a_logged_run_replays_bit_identical_and_another_controller_shows_its_differences() {
    let states = record();
    // the run did what the test says it did
    assert!(states.iter().any(|s| s.estop == 1));
    assert_eq!(states.last().unwrap().estop, 0, "reset cleared the e-stop");
    assert_eq!(states[GAP as usize].inputs.gap, 3);
    assert!(states
        .iter()
        .all(|s| s.inputs.gap == u32::from(s.cycle == GAP) * 3));
    assert_eq!(states[CHANGE as usize].generation, 1);
    assert!(states[200..CYCLES as usize]
        .iter()
        .all(|s| s.valve_enable != 0 || s.estop == 1));
    assert_eq!(
        states.last().unwrap().valve_enable,
        0,
        "the final cycle is neutral"
    );
    let files = write_log("replay-same", &states, true);
    assert!(files.len() >= 3, "rotated into {} file(s)", files.len());

    let log = log_replay::load(&files).unwrap();
    assert_eq!(log.cycles.len(), states.len());
    let same = log_replay::replay(&log, &Options::default()).unwrap();
    assert!(same.notes.is_empty(), "{:?}", same.notes);
    assert_eq!(same.compared, CYCLES + 1);
    assert_eq!(same.generations, vec![(1, CHANGE)]);
    assert!(
        same.identical(),
        "first difference {:?}",
        same.first_difference
    );
    assert!(same
        .links
        .iter()
        .all(|l| l.diff_rms == 0.0 && l.logged_rms > 0.0));

    // link 3 (the spring) on the linear controller instead of arc
    let other = log_replay::replay(
        &log,
        &Options {
            controller: Some(ControllerKind::Linear),
            ..Options::default()
        },
    )
    .unwrap();
    assert!(!other.identical());
    let l3 = &other.links[2];
    assert!(l3.differing > CYCLES / 2, "{l3:?}");
    assert!(l3.diff_rms > 0.0 && l3.diff_max.0 >= l3.diff_rms, "{l3:?}");
    let (cycle, link) = other.first_difference.unwrap();
    assert_eq!(link, 2);
    assert!(cycle < 50, "{cycle}");
    // position links do not use the force controller: the same commands
    assert_eq!(other.links[0].differing, 0, "{:?}", other.links[0]);

    // a window: the cycles before it run, only those inside are compared
    let part = log_replay::replay(
        &log,
        &Options {
            from_s: Some(1.0),
            to_s: Some(2.0),
            ..Options::default()
        },
    )
    .unwrap();
    assert!(part.identical());
    assert_eq!(part.span, Some((400, 800)));
    assert_eq!(part.run, 801);
}

#[test]
fn a_log_that_cannot_replay_exactly_says_why() {
    let states = record();
    // finlog lost cycles 900..=909
    let mut holed = states.clone();
    holed.drain(900..910);
    let log = log_replay::load(&write_log("replay-holed", &holed, true)).unwrap();
    let r = log_replay::replay(&log, &Options::default()).unwrap();
    assert_eq!(r.compared, 900);
    assert!(r.identical());
    assert!(
        r.notes
            .iter()
            .any(|n| n.contains("cycles 900..=909 are missing")),
        "{:?}",
        r.notes
    );

    // finlog attached at cycle 1600 (after the change, the configuration history held both)
    let late = log_replay::load(&write_log("replay-late", &states[1600..], true)).unwrap();
    let r = log_replay::replay(&late, &Options::default()).unwrap();
    assert!(r.notes[0].contains("starts at cycle 1600"), "{:?}", r.notes);
    assert_eq!(r.compared, CYCLES + 1 - 1600);

    // no configuration logged: named, with the way out
    let bare = log_replay::load(&write_log("replay-bare", &states[..100], false)).unwrap();
    let e = log_replay::replay(&bare, &Options::default()).unwrap_err();
    assert!(
        matches!(e, ReplayError::NoConfig { generation: 0, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("--config"), "{e}");
    // ... and with --config it runs, identical up to the change it was not told about
    let [cfg0, _] = configs();
    let r = log_replay::replay(
        &bare,
        &Options {
            config: Some(cfg0),
            ..Options::default()
        },
    )
    .unwrap();
    assert!(r.identical());
}

/// The tail controller is composed once: the daemon's cycle across the bus (codec, receiver,
/// fault logic around it), the controller `finsim config` steps (a [`TailController`] on the
/// configuration's [`Params`]) and the one `finsim run` steps ([`ScenarioController`] on the
/// scenario's study of that configuration) compute the same commands, bit for bit, from the
/// same inputs. (The offline loops hand it their plant's readings as an input whose every
/// frame passed, `CycleInput::measured`: its own unit test.)
#[test]
fn the_daemon_finsim_config_and_finsim_run_command_alike() {
    use finforce::daemon::cycle::{CycleInput, TailController};
    use finforce::sim::closed_loop::ScenarioController;
    let mut scn = finforce::sim::scenario::by_name("spring-1.0hz").unwrap();
    scn.controller = ControllerKind::Arc;
    let plant = presets::load(&scn.plant).unwrap();
    let cfg = scn.config();
    let studied = Params::build_study(&cfg, &plant, &scn.studies(&plant).unwrap()).unwrap();
    for (what, params) in [("config", Params::build(&cfg).unwrap()), ("run", studied)] {
        let emu = Emulator::new(plant.clone(), EmuConfig::lockstep(3));
        let mut bus = LocalBus::new(emu);
        let mut clock = LockstepClock {
            timeout: Duration::from_millis(50),
        };
        let mut d = Daemon::new(Box::new(params.clone()), Instant::now());
        let mut states: Vec<CycleState> = vec![];
        for _ in 0..2000 {
            let (req, now) = (Requests::default(), Instant::now());
            run_cycle(&mut d, &mut bus, &mut clock, &mut states, req, now, false);
        }
        let mut offline = TailController::new(Box::new(params));
        let mut scenario = (what == "run").then(|| ScenarioController::new(&scn, &plant).unwrap());
        let mut moved = 0.0f64;
        for s in &states {
            let input = CycleInput::from_sample(&s.inputs);
            let cmds = offline.step(&input);
            let sc = scenario.as_mut().map(|c| c.step_input(&input));
            for n in 0..4 {
                let logged = s.links[n].u;
                moved = moved.max(logged.abs());
                assert_eq!(
                    cmds.outs[n].u.to_bits(),
                    logged.to_bits(),
                    "finsim {what}, cycle {} link {}",
                    s.cycle,
                    n + 1
                );
                if let Some(sc) = &sc {
                    assert_eq!(sc.u[n].to_bits(), logged.to_bits(), "cycle {}", s.cycle);
                }
            }
            assert_eq!(
                cmds.enable
                    .map(u8::from)
                    .iter()
                    .enumerate()
                    .fold(0, |a, (n, &e)| a | e << n),
                s.valve_enable
            );
        }
        assert!(moved > 0.05, "finsim {what}: the valves moved ({moved})");
    }
}
