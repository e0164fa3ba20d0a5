//! `arc` on the `vcuuv` plant, offline: the design's main goals with a margin.

use crate::model::presets;
use crate::model::sensors::Rng;
use crate::sim::closed_loop::ScenarioController;
use crate::sim::scenario;

#[test]
#[ignore]
fn debug_trace() {
    let mut scn = scenario::by_name("spring-1.5hz").unwrap();
    scn.controller = crate::control::force::ControllerKind::Arc;
    let plant = presets::load(&scn.plant).unwrap();
    let mut ctl = ScenarioController::new(&scn, &plant).unwrap();
    let fl = 2;
    let mut rng = Rng::new(1);
    let mut st = plant.initial_state();
    let dt = ctl.dt();
    for k in 0..8000 {
        let meas = plant.measure(&st, &mut rng);
        let out = ctl.step(k, &meas);
        let a = out.diag.arc;
        if k % 40 == 0 || (k > 6000 && k < 6200) {
            println!(
                "{k} t={:.3} fref={:8.2} f={:8.2} fh={:8.2} u={:7.4} ff={:7.4} fb={:7.4} rho={:.3},{:.3} fc={:.2} v={:.4} vtrue={:.4}",
                k as f64 * dt, out.f_ref, plant.rod_force(&st, fl), a.f_hat, out.u[fl], a.u_ff, a.u_fb, a.rho[0], a.rho[1], a.coulomb_n, a.v, st.v(fl)
            );
        }
        plant.step(&mut st, &out.u, dt);
    }
}
