//! `arc` on the `vcuuv` plant, offline, in closed loop: the design's main goals with a margin
//! (the figures themselves are `tools/control-report`'s), and the adaptation's convergence.

use crate::control::force::ControllerKind;
use crate::model::presets;
use crate::model::sensors::Rng;
use crate::sim::closed_loop::ScenarioController;
use crate::sim::scenario::{self, EstimateSource, ParamError, Scenario};
use crate::sim::{run, Metrics};

fn arc(name: &str) -> Scenario {
    let mut s = scenario::by_name(name).unwrap();
    s.controller = ControllerKind::Arc;
    s
}

fn metrics(s: &Scenario) -> Metrics {
    let m = run(s).unwrap().metrics;
    assert!(m.stable, "{}: unstable", s.name);
    m
}

/// Adapted factors every period of a run.
fn rho_trace(s: &Scenario) -> Vec<[f64; 2]> {
    let plant = presets::load(&s.plant).unwrap();
    let mut ctl = ScenarioController::new(s, &plant).unwrap();
    let mut rng = Rng::new(s.seed);
    let mut st = plant.initial_state();
    let steps = (s.duration_s * s.rate_hz) as usize;
    (0..steps)
        .map(|_| {
            let meas = plant.measure(&st, &mut rng);
            let out = ctl.step(&meas);
            plant.step(&mut st, &out.u, ctl.dt());
            out.diag.arc.expect("arc ran").rho
        })
        .collect()
}

#[test]
fn holds_the_1_5_hz_spring() {
    let m = metrics(&arc("spring-1.5hz"));
    // measured 0.55 %, the goal 0.6 % (0.61 % with the design note's double-pole
    // disturbance observer, 0.85 % before the chain observer)
    assert!(m.rms_error_pct < 0.6, "{}", m.rms_error_pct);
    assert!(m.saturation_fraction < 0.01);
}

#[test]
fn a_moving_neighbour_with_the_coupling_fed_forward() {
    let s = arc("neighbor-link4-1.0hz");
    let on = metrics(&s).rms_error_pct;
    let off = metrics(&Scenario {
        coupling: false,
        ..s
    })
    .rms_error_pct;
    // measured 0.70 % with, 2.14 % without (1.28 % with the per-link coupling force)
    assert!(on < 1.0 && on < off, "{on} {off}");
    // link 2 swinging +-8 deg at 1 Hz: measured 0.39 % with (1.69 % with the per-link
    // coupling force, 0.68 % without any)
    let l2 = metrics(&arc("neighbor-link2-1.0hz")).rms_error_pct;
    assert!(l2 < 0.6, "{l2}");
}

/// Link `link`'s spring at its own scale (docs/control.md, "Every link").
fn own_scale(link: usize, ks: f64, x0_mm: f64, force_limit_n: f64) -> Scenario {
    Scenario {
        link,
        ks_n_per_m: ks,
        x0_amp_m: x0_mm * 1e-3,
        limits: crate::control::limits::OutputLimits {
            force_limit_n: Some(force_limit_n),
            ..arc("spring-1.5hz").limits
        },
        ..arc("spring-1.5hz")
    }
}

#[test]
fn every_link_holds_its_own_spring() {
    // measured 0.90 / 0.70 / 3.05 % on links 1 / 2 / 4 (goal 1 %; 0.74 / 0.61 / 3.91 % with the
    // design note's double-pole disturbance observer, 1.47 / 1.79 / 5.10 % with the per-link
    // observers): link 4's force is 20 N RMS, its error 0.6 N, the load cell's 1 N
    for (link, ks, x0, fl, bound) in [
        (1, 46966.0, 7.93, 2025.0, 1.0),
        (2, 25239.0, 7.38, 1012.0, 0.85),
        (4, 11421.0, 3.26, 202.0, 4.0),
    ] {
        let e = metrics(&own_scale(link, ks, x0, fl)).rms_error_pct;
        assert!(e < bound, "link {link}: {e} %");
    }
}

#[test]
fn estimates_far_off_cost_little() {
    let s = Scenario {
        param_error: ParamError {
            be: 0.5,
            kt: 0.3,
            a: 0.15,
            vt: -0.3,
            ps: 0.0,
        },
        ..arc("spring-1.5hz")
    };
    let m = metrics(&s);
    // measured 0.57 % (0.90 % while the factors' projection stopped at 0.3, which this corner's
    // factors need to pass)
    assert!(m.rms_error_pct < 0.8, "{}", m.rms_error_pct);
    // the thesis's failure: Appendix B's ballpark (Vt 127 times the vehicle's)
    let appendix_b = Scenario {
        estimates: EstimateSource::AppendixB,
        ..arc("spring-1.5hz")
    };
    let b = metrics(&appendix_b);
    // measured 0.55 % (the goal is 1 %; 1.17 % with the design note's absolute trace bound)
    assert!(b.rms_error_pct < 0.8, "{}", b.rms_error_pct);
    assert!(b.saturation_fraction < 0.01, "{}", b.saturation_fraction);
}

#[test]
fn factors_a_hundred_times_off_adapt_as_quickly_as_factors_twice_off() {
    // Appendix B's volume: both factors are about 105 / 109 at 80 s
    let s = Scenario {
        estimates: EstimateSource::AppendixB,
        duration_s: 6.0,
        ..arc("spring-1.5hz")
    };
    let tr = rho_trace(&s);
    let at5 = &tr[(5.0 * s.rate_hz) as usize];
    // measured 105.3 and 109.0 (97.6 / 102.5 before the seal viscous friction was modelled, 54
    // and 65 with an absolute trace bound of 4)
    for r in at5 {
        assert!((85.0..140.0).contains(r), "{at5:?}");
    }
}

#[test]
fn adaptation_converges_and_stays_bounded_when_still() {
    // Be estimated 50 % low: both hydraulic factors are truly 2
    let s = Scenario {
        param_error: ParamError {
            be: -0.5,
            ..ParamError::default()
        },
        duration_s: 10.0,
        ..arc("spring-1.5hz")
    };
    let tr = rho_trace(&s);
    let at5 = tr[(5.0 * s.rate_hz) as usize];
    eprintln!("rho at 5 s {at5:?}, at 10 s {:?}", tr.last().unwrap());
    // where the factors settle with exact estimates: a little below 1, as the spring's flow
    // and velocity regressors are nearly collinear and a residual of the flow model moves both
    // (docs/control.md, Adaptation). Measured 0.93 / 0.95 at 5 s (0.86 / 0.89 before the seal's
    // viscous friction was modelled).
    let exact = rho_trace(&Scenario {
        duration_s: 6.0,
        ..arc("spring-1.5hz")
    })[(5.0 * s.rate_hz) as usize];
    // measured 1.861 and 1.896 at 5 s: 7.0 % and 5.2 % from the truth 2 (the goal is
    // 10 %), and twice the exact run's within 0.3 %, so the Be error is taken out in 5 s
    for (r, e) in at5.iter().zip(exact) {
        assert!(
            (r / (2.0 * e) - 1.0).abs() < 0.03,
            "{at5:?} against {exact:?}"
        );
        assert!((r / 2.0 - 1.0).abs() < 0.09, "{at5:?}");
    }
    // the link still: nothing drifts
    let still = Scenario {
        x0_amp_m: 0.0,
        duration_s: 30.0,
        ..arc("spring-1.5hz")
    };
    let tr = rho_trace(&still);
    eprintln!("still: rho at 30 s {:?}", tr.last().unwrap());
    for r in tr.iter().flatten() {
        assert!((0.7..1.3).contains(r), "{r}");
    }
}

#[test]
fn a_stiff_link_adapts_to_its_truth_not_to_the_position_noise() {
    // link 1 at its own scale: th2 about 4 MN/m, so the DVRT's 5 um is tens of newtons in a raw
    // position difference; with exact estimates the factors settled at 0.41 and 0.45 with it
    let s = Scenario {
        duration_s: 10.0,
        ..own_scale(1, 46966.0, 7.93, 2025.0)
    };
    let tr = rho_trace(&s);
    let last = tr.last().unwrap();
    eprintln!("link 1: rho at 10 s {last:?}");
    // measured 0.92 and 0.93 (0.86 / 0.87 before the seal viscous friction was modelled, 1.11
    // and 1.11 with the per-link observers: the factors absorb a
    // residual of the flow model, docs/control.md, Adaptation)
    for r in last {
        assert!((0.8..1.3).contains(r), "{last:?}");
    }
}

#[test]
fn the_ablation_shows_what_each_piece_is_worth() {
    assert_eq!(super::ArcPieces::ALL_ON.without("nope"), None);
    let all = super::ArcPieces::ALL_ON;
    let no_both = all
        .without("adaptation")
        .and_then(|p| p.without("disturbance-observer"))
        .unwrap();
    let kt_low = Scenario {
        param_error: ParamError {
            kt: -0.3,
            ..ParamError::default()
        },
        ..arc("spring-1.5hz")
    };
    let whole = metrics(&kt_low).rms_error_pct;
    let without = metrics(&Scenario {
        arc_pieces: no_both,
        ..kt_low
    })
    .rms_error_pct;
    // measured 0.55 % and 15 %: adaptation and disturbance observer carry a Kt error
    assert!(whole < 0.8 && without > 5.0, "{whole} {without}");
}

#[test]
fn the_slow_spring_crosses_the_overlap_at_its_reversals() {
    // 0.25 Hz: the velocity passes zero slowly, so the valve crosses its 2 % overlap at every
    // reversal; a dead-zone ramp as wide as half the overlap held the spool in it for tens of
    // ms (8 N bursts, 2.08 N RMS). Measured 1.06 N against the goal's 1.5 N.
    let m = metrics(&arc("spring-0.25hz"));
    assert!(m.rms_error_n < 1.45, "{}", m.rms_error_n);
}

#[test]
fn the_dead_zone_ramp_follows_the_velocity_noise_within_half_the_overlap() {
    use super::{ArcParams, ArcTuning, DZ_RAMP_MAX};
    use crate::control::design::{link_model, nominal_estimates};
    let plant = presets::load("vcuuv").unwrap();
    let dt = 1.0 / 400.0;
    let ramp = |n: usize, scale_noise: f64| {
        let est = nominal_estimates(&plant, n);
        let mut model = link_model(&plant, n);
        model.position_noise_m *= scale_noise;
        model.position_lsb_m *= scale_noise;
        let p = ArcParams::new(&est, &model, ArcTuning::DESIGN, dt).unwrap();
        (p.eps_dz, model.dead_zone)
    };
    for n in 0..4 {
        let (eps, dz) = ramp(n, 1.0);
        assert!(
            eps > 0.0 && eps <= DZ_RAMP_MAX * dz + 1e-15,
            "link {}: {eps}",
            n + 1
        );
        // a quieter position sensor: a less noisy velocity, a sharper inverse
        let (quiet, _) = ramp(n, 0.1);
        assert!(
            quiet < eps || eps == DZ_RAMP_MAX * dz,
            "link {}: {quiet} {eps}",
            n + 1
        );
    }
    // link 1's stiff cylinder moves its valve least for a velocity error: its ramp is narrowest
    let (l1, _) = ramp(0, 1.0);
    let (l3, _) = ramp(2, 1.0);
    assert!(l1 < l3, "{l1} {l3}");
    // no overlap, no ramp
    let est = nominal_estimates(&plant, 2);
    let model = super::LinkModel {
        dead_zone: 0.0,
        ..link_model(&plant, 2)
    };
    let p = ArcParams::new(&est, &model, ArcTuning::DESIGN, dt).unwrap();
    assert_eq!(p.eps_dz, 0.0);
}

#[test]
fn a_planned_hold_drops_the_dead_zone_inverse_and_a_planned_motion_keeps_it() {
    use super::{ArcParams, ArcTuning};
    use crate::control::design::{link_model, nominal_estimates};
    let plant = presets::load("vcuuv").unwrap();
    for n in 0..4 {
        let est = nominal_estimates(&plant, n);
        let p =
            ArcParams::new(&est, &link_model(&plant, n), ArcTuning::DESIGN, 1.0 / 400.0).unwrap();
        // a spring, or any reference not planned ahead: the whole inverse
        assert_eq!(p.inverse_weight(None), 1.0);
        // a planned hold: none of it
        assert_eq!(p.inverse_weight(Some(0.0)), 0.0);
        // the swim's speeds (tens of mm/s) plan openings well past the noise band: all of it
        assert_eq!(p.inverse_weight(Some(0.02)), 1.0);
        assert_eq!(p.inverse_weight(Some(-0.02)), 1.0);
        // in between it grows with the planned speed
        let v_band = p.eps_dz / p.u_per_m_s;
        let (a, b) = (
            p.inverse_weight(Some(0.25 * v_band)),
            p.inverse_weight(Some(0.5 * v_band)),
        );
        assert!(0.0 < a && a < b && b < 1.0, "link {}: {a} {b}", n + 1);
    }
}

#[test]
fn the_covariance_is_bounded_relative_to_the_factors() {
    use super::{ArcParams, ArcState, ArcTuning};
    use crate::control::design::{link_model, nominal_estimates};
    let plant = presets::load("vcuuv").unwrap();
    let tune = ArcTuning::DESIGN;
    let p = ArcParams::new(
        &nominal_estimates(&plant, 2),
        &link_model(&plant, 2),
        tune,
        1.0 / 400.0,
    )
    .unwrap();
    let mut st = ArcState {
        rho: [1.0, 1.0],
        p: [[tune.rho_var0, 0.0], [0.0, tune.rho_var0]],
        ..ArcState::default()
    };
    // a model 100 times too weak in both factors, excited well above the noise threshold
    let big = 20.0 * p.excitation_n;
    let mut updated = false;
    for k in 0..4000 {
        let w = 0.05 * k as f64;
        let (r1, r2) = (big * w.sin(), -0.8 * big * (w + 0.3).sin());
        p.rls(&mut st, 100.0 * (r1 + r2), r1, r2);
        let trace = st.p[0][0] + st.p[1][1];
        // the starting variance sets the first update's step; every update then bounds it
        updated |= trace != 2.0 * tune.rho_var0;
        if !updated {
            continue;
        }
        let scale = st.rho[0].abs().max(st.rho[1].abs()).max(1.0);
        assert!(
            trace <= tune.rho_trace_rel * scale * scale * (1.0 + 1e-9),
            "sample {k}: trace {trace} for factors {:?}",
            st.rho
        );
    }
    for r in st.rho {
        assert!((r / 100.0 - 1.0).abs() < 0.02, "{:?}", st.rho);
    }
}

#[test]
fn the_friction_scale_is_the_seal_law_in_expectation_over_the_velocity_error() {
    use super::friction_scale;
    // E[tanh((v + e) / vs)] for e ~ N(0, sd^2), by quadrature on a grid of 2001 points
    let expected = |v: f64, vs: f64, sd: f64| {
        let (mut num, mut den) = (0.0, 0.0);
        for i in 0..=2000 {
            let z = -6.0 + 12.0 * f64::from(i) / 2000.0;
            let w = (-0.5 * z * z).exp();
            num += w * ((v + sd * z) / vs).tanh();
            den += w;
        }
        num / den
    };
    let vs = 1.0e-3;
    for sd in [0.0, 0.25e-3, 0.5e-3, 1.0e-3, 2.0e-3, 4.0e-3] {
        let eff = friction_scale(vs, sd);
        assert!(eff >= vs && eff <= vs + 1.26 * sd, "{sd}: {eff}");
        for i in -60..=60 {
            let v = 1.0e-4 * f64::from(i);
            let (e, a) = (expected(v, vs, sd), (v / eff).tanh());
            // the erf approximation of tanh: 0.031 at most on this grid
            assert!((e - a).abs() < 0.035, "sd {sd} v {v}: {e} vs {a}");
        }
    }
    // a quiet estimate leaves the seal's own law
    assert_eq!(friction_scale(vs, 0.0), vs);
}

#[test]
fn the_noisiest_velocity_gets_the_widest_friction_switch() {
    use super::{ArcParams, ArcTuning};
    use crate::control::design::{link_model, nominal_estimates};
    let plant = presets::load("vcuuv").unwrap();
    let vs: Vec<f64> = (0..4)
        .map(|n| {
            let est = nominal_estimates(&plant, n);
            let p = ArcParams::new(&est, &link_model(&plant, n), ArcTuning::DESIGN, 1.0 / 400.0)
                .unwrap();
            p.vs
        })
        .collect();
    // every link's scale is at least the seal law's 1 mm/s; link 4's velocity is the
    // noisiest (its observer's 1.1 mm/s), link 1's the quietest
    assert!(vs.iter().all(|&v| v >= 1.0e-3), "{vs:?}");
    assert!(vs[3] > 1.5e-3 && vs[0] < 1.05e-3, "{vs:?}");
}

#[test]
fn the_friction_switch_widens_only_on_a_spool_slower_than_its_design() {
    use super::{spool_widening, SWITCH_SPOOL_HZ};
    assert_eq!(spool_widening(SWITCH_SPOOL_HZ), 1.0);
    assert_eq!(spool_widening(200.0), 1.0);
    assert!((spool_widening(15.0) - 2.0).abs() < 1e-12);
    assert!(spool_widening(35.0) > spool_widening(45.0));
}
