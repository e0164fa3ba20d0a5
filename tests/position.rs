//! Position mode, closed loop and offline: the daemon's own per-link code
//! and cycle feedforward (`finsim config`'s run) against the `vcuuv` plant, deterministic
//! (seeded noise). The loop over `arc` with the tail's inverse dynamics and the learned
//! periodic force follows the travelling wave of all four links within the goal (3 % of the
//! swing's RMS, rod force without spikes), where the PID straight to the valve does not.

use finforce::daemon::config::Config;
use finforce::sim::config_run::{run_config, ConfigRun};

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");

/// The example with all four links swimming `[4, 6, 8, 12]` deg at `freq` Hz, every link on
/// the position loop of `position_hz` (0: the PID).
fn all_swimming(freq: f64, position_hz: f64) -> Config {
    let text = EXAMPLE
        .replace("freq_hz = 1.0\n", &format!("freq_hz = {freq}\n"))
        .replace(
            "amp_deg = [4.0, 6.0, 0.0, 12.0]",
            "amp_deg = [4.0, 6.0, 8.0, 12.0]",
        )
        .replace("mode = \"spring\"", "mode = \"position\"")
        .replace("force_limit_n = 450.0", "force_limit_n = 2000.0");
    let mut cfg = Config::from_toml(&text, "all-swimming.toml").unwrap();
    assert_eq!(cfg.swim.freq_hz, freq);
    for l in &mut cfg.link {
        l.position_hz = position_hz;
    }
    cfg
}

fn errors(r: &ConfigRun) -> Vec<f64> {
    assert!(r.stable);
    r.links.iter().map(|l| l.rms_error_pct.unwrap()).collect()
}

#[test]
fn the_loop_over_arc_follows_the_whole_tails_wave_within_three_percent() {
    let cfg = all_swimming(1.0, 3.0);
    let r = run_config(&cfg, 20.0, 5.0, 1).unwrap();
    let e = errors(&r);
    println!("loop over arc, 1 Hz: {e:.2?} %");
    for (n, l) in r.links.iter().enumerate() {
        // measured 0.5-1.7 %, peak/RMS 1.6-1.7
        assert!(e[n] < 3.0, "link {}: {} %", n + 1, e[n]);
        assert!(
            l.force_peak_over_rms < 2.0,
            "link {}: {}",
            n + 1,
            l.force_peak_over_rms
        );
        assert!(l.saturation_fraction == 0.0, "link {}", n + 1);
    }
    // the PID straight to the valve, the same wave: 26-181 %
    let p = errors(&run_config(&all_swimming(1.0, 0.0), 20.0, 5.0, 1).unwrap());
    println!("PID, 1 Hz: {p:.2?} %");
    assert!(p.iter().all(|&v| v > 10.0), "{p:?}");
}

#[test]
fn the_learned_periodic_force_is_what_closes_the_last_percent() {
    // a link swimming alone: the loop without its learning (the first seconds) against the
    // same loop once it has learned
    let mut cfg = all_swimming(1.0, 3.0);
    cfg.swim.amp_deg = [0.0, 0.0, 8.0, 0.0];
    let link3 = |d: f64, settle: f64| {
        let r = run_config(&cfg, d, settle, 1).unwrap();
        assert!(r.stable);
        r.links[2].rms_error_pct.unwrap()
    };
    let (early, late) = (link3(2.0, 1.0), link3(20.0, 10.0));
    println!("link 3 alone: {early:.2} % in its first second, {late:.2} % from 10 s");
    assert!(late < 1.5 && late < 0.5 * early, "{early} {late}");
}

#[test]
fn links_held_beside_a_moving_one_stay_in_the_overlaps_lock() {
    // link 4 swims alone, links 1-3 hold in position mode. The held links' arc plans no flow
    // and drops its dead-zone inverse: their small corrections stay inside the spool overlap
    // instead of working the valve at its edges, whose rod-force spikes reach link 4 through
    // the chain (with the inverse on the held links, link 4 was 3-4 times further off)
    let mut cfg = all_swimming(1.0, 3.0);
    cfg.swim.amp_deg = [0.0, 0.0, 0.0, 12.0];
    let r = run_config(&cfg, 20.0, 10.0, 1).unwrap();
    assert!(r.stable);
    let e = r.links[3].rms_error_pct.unwrap();
    let pr = r.links[3].force_peak_over_rms;
    println!("link 4 alone: {e:.2} %, peak/RMS {pr:.2}");
    // measured 0.37 %, peak/RMS 1.94; with the inverse on the held links 1.66 %, 2.18 (the
    // peak bound is a sanity bound, the position error is what tells them apart)
    assert!(e < 0.8, "{e} %");
    assert!(pr < 2.5, "{pr}");
}

#[test]
fn the_position_loops_force_loop_keeps_the_model_filtered_force_beside_the_coupling() {
    // the example with link 3 at Ks 60 kN/m and the coupling feedforward on beside its position
    // links (an advisory names it: docs/control.md). The position loop's `arc` keeps the
    // design note's double-pole disturbance observer (`ArcTuning::POSITION`): with the spring
    // modes' measured form there, links 1 / 2 / 4 went from 4.9 / 5.0 / 24 % to 15 / 162 / 55 %.
    let text = EXAMPLE
        .replace("ks_n_per_m = 20000.0", "ks_n_per_m = 60000.0")
        .replace(
            "coupling_feedforward = false",
            "coupling_feedforward = true",
        );
    let cfg = Config::from_toml(&text, "coupled.toml").unwrap();
    assert!(cfg.coupling_feedforward);
    let e = errors(&run_config(&cfg, 40.0, 20.0, 1).unwrap());
    println!("coupling on beside the position loops: {e:.2?} %");
    // measured 4.93 / 5.01 / 4.07 / 24.2 %
    for (n, bound) in [10.0, 10.0, 10.0, 40.0].into_iter().enumerate() {
        assert!(e[n] < bound, "link {}: {} %", n + 1, e[n]);
    }
}
