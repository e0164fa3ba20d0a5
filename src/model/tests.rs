//! Whole-plant tests: steady states against closed-form solutions, and coupling.

use super::presets::{thesis_matlab, vcuuv};
use super::sensors::{Rng, SensorParams};
use super::{PlantParams, N_LINKS};

fn run(p: &PlantParams, u: [f64; N_LINKS], seconds: f64) -> super::PlantState {
    let mut st = p.initial_state();
    let dt = 1.0 / 400.0;
    for _ in 0..(seconds / dt) as usize {
        let r = p.step(&mut st, &u, dt);
        assert!(!r.diverged);
    }
    st
}

#[test]
fn closed_valve_holds_still() {
    let mut p = vcuuv();
    p.sensors = SensorParams::IDEAL;
    let st = run(&p, [0.0; 4], 1.0);
    for n in 0..N_LINKS {
        assert!(st.x(n).abs() < 1e-9 && st.pu(n).abs() < 1e-3, "link {n}");
    }
}

#[test]
fn constant_opening_reaches_the_analytic_steady_state() {
    // Appendix B plant, u held: steady when q = A v and A pu = b v, i.e.
    // Kt u sqrt(Ps - pu) = A^2 pu / b. Solve for pu by bisection.
    let p = thesis_matlab();
    let (l, u) = (&p.links[2], 0.3);
    let (kt, a, b, ps) = (l.valve.kt, l.area_m2, l.load_viscous_n_s_per_m, 8.27e6_f64);
    let (mut lo, mut hi) = (0.0, ps);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if kt * u * (ps - mid).sqrt() > a * a * mid / b {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    // mechanical time constant meff/b = 0.34 s, hydraulic ~3 s with Vt = 0.02: wait 60 s
    let st = run(&p, [0.0, 0.0, u, 0.0], 60.0);
    assert!((st.pu(2) / lo - 1.0).abs() < 1e-3, "{} vs {lo}", st.pu(2));
    assert!((st.v(2) - a * lo / b).abs() < 1e-4 * st.v(2));
    // force is A pu (eq 2.9)
    assert!((p.rod_force(&st, 2) - a * st.pu(2)).abs() < 1e-6);
}

#[test]
fn a_moving_link_loads_its_neighbours() {
    let mut p = vcuuv();
    p.sensors = SensorParams::IDEAL;
    let mut st = p.initial_state();
    let mut peak = 0.0f64;
    for k in 0..400 {
        let u = if (k / 100) % 2 == 0 { 0.3 } else { -0.3 };
        p.step(&mut st, &[0.0, u, 0.0, 0.0], 1.0 / 400.0);
        peak = peak.max(p.rod_force(&st, 2).abs());
    }
    assert!(st.x(1).abs() > 1e-4, "link 2 moved");
    assert!(peak > 5.0, "link 3 felt link 2: {peak} N");
}

#[test]
fn same_seed_same_measurements() {
    let p = vcuuv();
    let st = run(&p, [0.1, -0.1, 0.05, 0.0], 0.2);
    let a = p.measure(&st, &mut Rng::new(3));
    let b = p.measure(&st, &mut Rng::new(3));
    assert_eq!(a, b);
    assert!((a.force_n[2] - p.rod_force(&st, 2)).abs() < 10.0);
}
