//! Identification against plants the fit has not seen: the daemon's own `ident`
//! mode over the emulator's nodes in-process (`finforce::sim::ident_run`), the fit told only
//! the nominal geometry (area, volume). Release only (`tools/test` runs it so: each
//! experiment is 20 s of the coupled plant).

use finforce::control::excitation::ExcitationConfig;
use finforce::daemon::config::Config;
use finforce::daemon::ident::IdentConfig;
use finforce::model::valve::SpoolDynamics;
use finforce::model::{presets, PlantParams};
use finforce::sim::fit::{fit, Fit, FitOptions, Range, Record};
use finforce::sim::ident_run::{record, record_after, with_experiment};
use finforce::sim::ringing::{chirp_beside, completed, swim_beside, ChirpOutcome, Settling};

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");

/// The example configuration with the other links holding still (position, no swim).
fn still_config() -> Config {
    let mut cfg = Config::from_toml(EXAMPLE, "t.toml").unwrap();
    cfg.swim.freq_hz = 0.0;
    cfg.swim.amp_deg = [0.0; 4];
    cfg
}

/// The bench set-up docs/identification.md asks for: the other links off (valves closed, so
/// their cylinders are locked), the link under test alone.
fn bench_config(link: usize) -> Config {
    let mut cfg = still_config();
    for (n, l) in cfg.link.iter_mut().enumerate() {
        if n != link {
            l.mode = finforce::contract::LinkMode::Off;
        }
    }
    cfg
}

fn experiment(plant: PlantParams, link: usize, exp: IdentConfig) -> Record {
    let cfg = with_experiment(&bench_config(link), link, exp);
    let r = record(&cfg, plant, 1, 0.5).unwrap();
    let v: Vec<serde_json::Value> = r
        .states
        .iter()
        .map(|s| serde_json::to_value(s).unwrap())
        .collect();
    Record::from_json(&v, link, Range::default()).unwrap()
}

fn opts(plant: &PlantParams, n: usize) -> FitOptions {
    FitOptions {
        area_m2: plant.links[n].area_m2,
        volume_m3: plant.links[n].volume_m3,
        lowpass_hz: 60.0,
        velocity_hz: 30.0,
    }
}

/// The fit of link 3 on `plant`, told the nominal plant's geometry.
fn fit_link3(plant: PlantParams) -> Fit {
    let nominal = presets::vcuuv();
    let rec = experiment(plant, 2, IdentConfig::default());
    assert_eq!(rec.status, Some(finforce::contract::IdentStatus::Done));
    fit(&rec, opts(&nominal, 2)).unwrap()
}

fn spool_hz(p: &PlantParams) -> f64 {
    match p.links[2].valve.dynamics {
        SpoolDynamics::SecondOrder { bandwidth_hz, .. } => bandwidth_hz,
        _ => unreachable!("vcuuv's spools are second order"),
    }
}

fn check(plant: PlantParams, what: &str) {
    let l = plant.links[2];
    let f = fit_link3(plant.clone());
    let stiffness = 4.0 * l.bulk_modulus_pa / l.volume_m3;
    let rel = |a: f64, b: f64| (a / b - 1.0).abs();
    eprintln!(
        "{what}: Kt {:+.1} %, stiffness {:+.1} %, overlap {:+.2} % of stroke, spool {:+.1} %",
        (f.kt.value / l.valve.kt - 1.0) * 100.0,
        (f.stiffness_pa_per_m3.value / stiffness - 1.0) * 100.0,
        (f.dead_zone.value - l.valve.dead_zone) * 100.0,
        (f.spool_hz.value / spool_hz(&plant) - 1.0) * 100.0
    );
    assert!(
        rel(f.kt.value, l.valve.kt) < 0.10,
        "{what}: Kt {} vs {}",
        f.kt.value,
        l.valve.kt
    );
    assert!(
        rel(f.stiffness_pa_per_m3.value, stiffness) < 0.10,
        "{what}: stiffness {} vs {stiffness}",
        f.stiffness_pa_per_m3.value
    );
    assert!(
        (f.dead_zone.value - l.valve.dead_zone).abs() < 0.005,
        "{what}: overlap {} vs {}",
        f.dead_zone.value,
        l.valve.dead_zone
    );
    assert!(
        rel(f.spool_hz.value, spool_hz(&plant)) < 0.20,
        "{what}: spool {} vs {}",
        f.spool_hz.value,
        spool_hz(&plant)
    );
    // every estimate carries a finite, positive standard error
    for e in [
        f.kt,
        f.stiffness_pa_per_m3,
        f.dead_zone,
        f.spool_hz,
        f.coulomb_n,
    ] {
        assert!(e.se.is_finite() && e.se > 0.0, "{what}: {e:?}");
    }
}

#[test]
fn the_nominal_plant_is_recovered() {
    check(presets::vcuuv(), "vcuuv");
}

#[test]
fn plants_the_fit_has_not_seen_are_recovered() {
    let edit = |f: &dyn Fn(&mut finforce::model::ActuatorParams)| {
        let mut p = presets::vcuuv();
        f(&mut p.links[2]);
        p
    };
    check(edit(&|l| l.bulk_modulus_pa *= 0.6), "bulk modulus -40 %");
    check(edit(&|l| l.volume_m3 *= 1.5), "hose volume +50 %");
    check(edit(&|l| l.valve.kt *= 0.75), "Kt -25 %");
    check(edit(&|l| l.valve.dead_zone = 0.04), "overlap 4 %");
    check(
        edit(&|l| {
            l.valve.dynamics = SpoolDynamics::SecondOrder {
                bandwidth_hz: 35.0,
                damping: 0.7,
            }
        }),
        "spool 35 Hz",
    );
    check(edit(&|l| l.seal_coulomb_n = 15.0), "Coulomb 15 N");
}

/// `exc` on `link` (0-based) with every other link holding still in position mode:
/// `position_hz` 3, the example's loop over `arc`, or 0, the PID; link 3's spring at rest
/// when it is excited.
fn excite_beside_holds(link: usize, position_hz: f64, exc: ExcitationConfig) -> ChirpOutcome {
    let mut cfg = still_config();
    for (n, l) in cfg.link.iter_mut().enumerate() {
        if n != link {
            l.mode = finforce::contract::LinkMode::Position;
            l.position_hz = position_hz;
        }
    }
    chirp_beside(&cfg, presets::vcuuv(), link, exc, 3.0, 1).unwrap()
}

/// The experiment's default chirp from 0.5 Hz.
fn chirp() -> ExcitationConfig {
    ExcitationConfig {
        f0_hz: 0.5,
        ..ExcitationConfig::default()
    }
}

/// Every held link after `exc` on each link in turn; `check` judges each.
fn each_link_beside_holds(exc: ExcitationConfig, check: impl Fn(&str, &Settling)) {
    for link in 0..4 {
        let o = excite_beside_holds(link, 3.0, exc);
        let what = format!("{} on link {}", o.signal, link + 1);
        assert!(completed(o.status), "{what}: {}", o.status);
        assert_eq!(o.held.len(), 3);
        for h in &o.held {
            eprintln!("{what}: {h:?}");
            check(&what, h);
        }
    }
}

#[test]
fn links_holding_position_settle_within_2_s_after_a_chirp_on_each_link() {
    each_link_beside_holds(chirp(), |what, h| {
        assert!(h.settle_s <= 2.0, "{what}: {h:?}");
        assert!(h.peak_last_s <= h.band, "{what}: {h:?}");
    });
}

#[test]
fn links_holding_position_decay_after_valve_steps_on_each_link() {
    let steps = ExcitationConfig {
        signal: finforce::control::excitation::Signal::Steps,
        ..ExcitationConfig::default()
    };
    // link 4 beside steps on link 1 misses the 2 s goal by about 0.2 s (docs/control.md): the
    // test holds what is met, a decay to within twice the band with no limit cycle
    each_link_beside_holds(steps, |what, h| {
        assert!(h.settle_s <= 2.5, "{what}: {h:?}");
        assert!(h.peak_last_s <= 2.0 * h.band, "{what}: {h:?}");
        assert!(
            h.peak_last_s < 0.1 * h.peak_during.max(h.band * 10.0),
            "{what}: {h:?}"
        );
    });
}

#[test]
fn the_pid_position_loops_ring_after_a_chirp_on_link_1() {
    // the PID's crossover (12 rad/s) is past its links' hydraulic damping: linearly unstable
    // past the overlap (`daemon::margins`), held only by the overlap's lock until excited
    let o = excite_beside_holds(0, 0.0, chirp());
    let l4 = o.held.iter().find(|h| h.link == 4).unwrap();
    eprintln!("PID: {l4:?}");
    assert!(l4.peak_last_s > 1.0e-3, "link 4 stopped swinging: {l4:?}");
}

/// Link 3 with a larger hose volume, a softer oil column and the valve's flow gain scaled
/// by `kt`, its spool at `spool_hz`: plants within what the fit recovers, the valve up to
/// link 1's.
fn soft_column(kt: f64, spool_hz: f64) -> PlantParams {
    let mut p = presets::vcuuv();
    let l = &mut p.links[2];
    l.volume_m3 *= 1.3;
    l.bulk_modulus_pa *= 0.7;
    l.valve.kt *= kt;
    l.valve.dynamics = SpoolDynamics::SecondOrder {
        bandwidth_hz: spool_hz,
        damping: 0.7,
    };
    p
}

#[test]
fn the_default_experiment_completes_on_plants_it_was_not_chosen_on() {
    // started on the running spring, as `finctl ident` starts it: the rod is held where it
    // happens to be (the spring's rest point swings 4.14 mm) and the room is what is left
    let mut cfg = bench_config(2);
    cfg.link[2].mode = finforce::contract::LinkMode::Spring;
    let cfg = with_experiment(&cfg, 2, IdentConfig::default());
    let limit = 13.0e-3 - finforce::daemon::ident::LIMIT_MARGIN_M;
    let mut least_gain = 1.0f64;
    for (kt, spool) in [
        (0.75, 60.0),
        (1.0, 60.0),
        (1.5, 35.0),
        (2.25, 60.0),
        (2.25, 35.0),
    ] {
        for lead in [2.0, 2.1, 2.25, 2.4, 2.5] {
            let r = record_after(&cfg, soft_column(kt, spool), 1, lead, 0.5).unwrap();
            let what = format!("Kt x{kt}, spool {spool} Hz, started at {lead} s");
            let run = &r.states[..r.after];
            let hold = run.last().unwrap().links[2].ident.hold_m;
            let (mut far, mut out) = (0.0f64, 0.0f64);
            for s in run.iter().filter(|s| s.links[2].ident.status != 0) {
                far = far.max((s.inputs.position_m[2] - hold).abs());
                out = out.max(s.inputs.position_m[2].abs());
                least_gain = least_gain.min(s.links[2].ident.gain);
            }
            eprintln!(
                "{what}: {:?}, hold {:.2} mm, excursion {:.2} mm, |x| {:.2} mm",
                r.status,
                hold * 1e3,
                far * 1e3,
                out * 1e3
            );
            assert_eq!(r.status, finforce::contract::IdentStatus::Done, "{what}");
            assert!(far <= 10.0e-3 && out <= limit, "{what}: {far} {out}");
        }
    }
    // the largest valve drives the rod past the room at the full excitation: the gain acted
    assert!(least_gain < 0.9, "{least_gain}");
}

/// Each of `cfg`'s swimming position links (1, 2, 4) swims its full wave for 6 s and stops,
/// the others holding the tail still, recorded `tail_s` after; `check` judges each held link.
fn each_swim_beside_holds(cfg: &Config, tail_s: f64, check: impl Fn(&str, &Settling)) {
    for link in [0, 1, 3] {
        let o = swim_beside(cfg, presets::vcuuv(), link, (6.0, tail_s), 1).unwrap();
        assert_eq!(o.held.len(), 3);
        for h in &o.held {
            let what = format!("swim on link {}", link + 1);
            eprintln!("{what}: {h:?}");
            check(&what, h);
        }
    }
}

#[test]
fn links_holding_position_settle_after_a_neighbour_swims_its_wave() {
    // the example's soft spring on link 3 (its 1.06 Hz mode, damping 0.11) rings after a
    // neighbour's swim and moves links 2 and 4 through the chain: they decay, without a limit
    // cycle, but take up to about 4 s into the band (docs/control.md)
    let cfg = Config::from_toml(EXAMPLE, "t.toml").unwrap();
    each_swim_beside_holds(&cfg, 6.0, |what, h| {
        assert!(h.settle_s <= 5.0, "{what}: {h:?}");
        assert!(h.peak_last_s <= h.band, "{what}: {h:?}");
    });
    // with link 3 holding position instead, every held link is in its band within 2.5 s
    let mut held = cfg.clone();
    held.link[2].mode = finforce::contract::LinkMode::Position;
    held.link[2].position_hz = 3.0;
    held.link[2].force_limit_n = 2000.0;
    each_swim_beside_holds(&held, 4.0, |what, h| {
        assert!(h.settle_s <= 2.5, "{what}: {h:?}");
        assert!(h.peak_last_s <= h.band, "{what}: {h:?}");
    });
}
