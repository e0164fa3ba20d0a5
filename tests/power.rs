//! The power and energy figures against the plant. The plant's own balance
//! closes (what the supply gives is what the valve throttles, the rod delivers, the seals and
//! the leakage lose and the fluid stores), and the daemon's live figures, estimated from the
//! sensors, the commands and the estimates, match the plant's truth over each period of a
//! driven spring, within what the estimate neglects (the spool's lag, the seals, the leakage).

use std::time::{Duration, Instant};

use finforce::contract::CycleState;
use finforce::daemon::config::Config;
use finforce::daemon::cycle::{run_cycle, Daemon, LockstepClock, Params};
use finforce::daemon::fault::Requests;
use finforce::emu::{EmuConfig, Emulator, LocalBus};
use finforce::model::presets;

#[path = "support/example.rs"]
mod example;

/// Trapezoid integral of the samples `y` at spacing `dt`.
fn integral(y: &[f64], dt: f64) -> f64 {
    y.windows(2).map(|w| 0.5 * (w[0] + w[1]) * dt).sum()
}

#[test]
fn the_plants_energy_balance_closes() {
    let plant = presets::load("vcuuv").unwrap();
    let mut st = plant.initial_state();
    let dt = 1.0e-4;
    let n = 2;
    let mut rows = vec![];
    for k in 0..30_000 {
        let t = k as f64 * dt;
        let mut u = [0.0; 4];
        u[n] = 0.12 * (std::f64::consts::TAU * 1.0 * t).sin();
        plant.step(&mut st, &u, dt);
        rows.push(plant.power(&st, n));
    }
    let col = |f: fn(&finforce::model::plant::LinkPower) -> f64| {
        integral(&rows.iter().map(f).collect::<Vec<_>>(), dt)
    };
    let hydraulic = col(|p| p.hydraulic_w);
    let out = col(|p| p.throttle_w) + col(|p| p.rod_w) + col(|p| p.seal_w) + col(|p| p.leakage_w)
        - col(|p| p.stop_w)
        + (rows.last().unwrap().compression_j - rows[0].compression_j);
    assert!(hydraulic > 1.0, "{hydraulic} J drawn");
    let gap = (hydraulic - out).abs() / hydraulic;
    eprintln!(
        "hydraulic {hydraulic:.3} J, the terms {out:.3} J: {:.2e} apart",
        gap
    );
    assert!(
        gap < 0.005,
        "hydraulic {hydraulic} J vs the terms {out} J: {gap}"
    );
    // the rod did work on the load both ways
    assert!(rows.iter().any(|p| p.rod_w > 1.0) && rows.iter().any(|p| p.rod_w < -1.0));
}

#[test]
fn the_daemons_figures_match_the_plant_over_each_period() {
    // link 3 a spring whose rest position swings 4.14 mm at 1 Hz, the neighbours held still
    let cfg = Config::from_toml(&example::still(), "power.toml").unwrap();
    assert_eq!((cfg.link[2].x0_amp_mm, cfg.link[2].x0_freq_hz), (4.14, 1.0));
    let plant = presets::load("vcuuv").unwrap();
    let mut bus = LocalBus::new(Emulator::new(plant.clone(), EmuConfig::lockstep(3)));
    let mut clock = LockstepClock {
        timeout: Duration::from_millis(50),
    };
    let mut d = Daemon::new(Box::new(Params::build(&cfg).unwrap()), Instant::now());
    let dt = d.params().dt;
    let mut states: Vec<CycleState> = vec![];
    let mut truth = vec![];
    for _ in 0..(8.0 / dt) as usize {
        run_cycle(
            &mut d,
            &mut bus,
            &mut clock,
            &mut states,
            Requests::default(),
            Instant::now(),
            false,
        );
        truth.push(plant.power(bus.emulator().plant_state(), 2));
    }
    // each period the daemon reports, against the plant's truth over the same cycles
    let mut ends: Vec<usize> = (1..states.len())
        .filter(|&k| states[k].links[2].power.periods != states[k - 1].links[2].power.periods)
        .collect();
    ends.retain(|&k| states[k].cycle as f64 * dt > 3.0); // after the start's transient
    assert!(ends.len() >= 3, "{} periods", ends.len());
    for w in ends.windows(2) {
        let (a, b) = (w[0], w[1]);
        let p = &states[b].links[2].power;
        assert!((p.period_s - 1.0).abs() < 2.0 * dt, "{p:?}");
        let sum = |f: fn(&finforce::model::plant::LinkPower) -> f64| {
            truth[a..b].iter().map(f).sum::<f64>() * dt
        };
        let (hyd, rod) = (sum(|t| t.hydraulic_w), sum(|t| t.rod_w));
        let returned = truth[a..b].iter().map(|t| t.rod_w.max(0.0)).sum::<f64>() * dt;
        eprintln!(
            "period to cycle {}: hydraulic {:.2} J (truth {hyd:.2}), work {:.3} J (truth \
             {rod:.3}), returned {:.3} J (truth {returned:.3}), efficiency {:.3}",
            states[b].cycle, p.hydraulic_j, p.work_j, p.returned_j, p.efficiency
        );
        assert!(
            (p.hydraulic_j - hyd).abs() < 0.05 * hyd,
            "hydraulic {} J vs {hyd} J",
            p.hydraulic_j
        );
        assert!(
            (p.returned_j - returned).abs() < 0.05 * returned,
            "returned {} J vs {returned} J",
            p.returned_j
        );
        // net work is a small difference of two halves: within 5 % of what flowed
        assert!(
            (p.work_j - rod).abs() < 0.05 * returned,
            "work {} J vs {rod} J",
            p.work_j
        );
        // the daemon's own balance: drawn = throttled + delivered to the cylinder
        assert!(p.throttle_j > 0.0 && p.throttle_j < p.hydraulic_j);
        assert!(p.efficiency > 0.0 && p.efficiency < 1.0);
    }
}
