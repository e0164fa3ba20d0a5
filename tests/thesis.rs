//! The thesis's own figures as an outside check of the model and controllers (chapter 4,
//! Appendix B; chapter 3's spring tests for stability), through the same `finsim run` code.

use finforce::control::force::ControllerKind;
use finforce::sim::{run, scenario};

fn scenario(name: &str) -> finforce::sim::Scenario {
    scenario::by_name(name).expect("named scenario")
}

/// What both Appendix B runs share: stable, pressure peak within 5 % of 1e6 Pa (fig 4-4, after
/// settle and over the whole run), error under 5000 Pa (figs 4-5, 4-8, axis +-8000 Pa).
fn appendix_b_metrics(name: &str) -> finforce::sim::Metrics {
    let m = run(&scenario(name)).unwrap().metrics;
    assert!(m.stable, "{name}");
    for peak in [m.peak_pressure_pa, m.full_peak_pressure_pa] {
        assert!((peak / 1.0e6 - 1.0).abs() < 0.05, "{name}: {peak}");
    }
    assert!(m.peak_pressure_signed_pa < 0.0, "{name}");
    assert!(
        m.max_abs_error_pa < 5000.0,
        "{name}: {}",
        m.max_abs_error_pa
    );
    m
}

#[test]
fn thesis_slide2_reproduces_figures_4_4_to_4_6() {
    let m = appendix_b_metrics("thesis-slide2");
    // Fig 4-6: u chatters and reaches about -0.8
    assert!((m.full_u_lo + 0.8).abs() < 0.1, "{}", m.full_u_lo);
    assert!(m.u_max_step > 0.05, "sgn(s) chatters: {}", m.u_max_step);
}

#[test]
fn thesis_slide3_removes_the_chatter() {
    let m = appendix_b_metrics("thesis-slide3");
    // Fig 4-7: smooth u
    assert!(m.u_max_step < 0.05, "{}", m.u_max_step);
}

#[test]
fn linear_is_stable_on_every_spring_scenario() {
    for s in scenario::all()
        .into_iter()
        .filter(|s| s.name.starts_with("spring-"))
    {
        for c in [ControllerKind::Linear, ControllerKind::LinearVcuuv] {
            let scn = finforce::sim::Scenario {
                controller: c,
                ..s.clone()
            };
            let m = run(&scn).unwrap().metrics;
            assert!(m.stable, "{} with {}", scn.name, c.name());
            assert!(
                m.rms_error_pct < 100.0,
                "{} {}: {}",
                scn.name,
                c.name(),
                m.rms_error_pct
            );
        }
    }
}

#[test]
fn same_seed_same_run() {
    let s = scenario("neighbor-link4-0.5hz");
    let scn = finforce::sim::Scenario {
        duration_s: 6.0,
        settle_s: 1.0,
        ..s
    };
    let (a, b) = (run(&scn).unwrap(), run(&scn).unwrap());
    assert_eq!(a.samples, b.samples);
    let other = run(&finforce::sim::Scenario { seed: 2, ..scn }).unwrap();
    assert_ne!(a.samples, other.samples);
}

#[test]
fn estimate_errors_degrade_slide3() {
    let base = scenario("thesis-slide3");
    let exact = run(&base).unwrap().metrics;
    let off = run(&finforce::sim::Scenario {
        param_error: scenario::ParamError {
            be: -0.3,
            ..Default::default()
        },
        ..base
    })
    .unwrap()
    .metrics;
    assert!(off.max_abs_error_pa > exact.max_abs_error_pa);
}

#[test]
fn integration_has_converged() {
    let scn = finforce::sim::Scenario {
        duration_s: 4.0,
        settle_s: 1.0,
        ..scenario("spring-1.0hz")
    };
    let mut fine = finforce::model::presets::vcuuv();
    fine.substeps = 20;
    let a = finforce::sim::run(&scn).unwrap().metrics;
    let b = finforce::sim::run_on(&scn, &fine).unwrap().metrics;
    assert!(
        (a.rms_error_pct - b.rms_error_pct).abs() < 0.05 * b.rms_error_pct,
        "{a:?} {b:?}"
    );
    assert!((a.peak_pressure_pa / b.peak_pressure_pa - 1.0).abs() < 0.01);
}
