//! The offline closed loop: plant, sensors and the daemon's per-link code (`daemon::link`) at
//! the control rate with zero-order hold, no CAN. The force-controlled link runs a virtual
//! spring; every other link is position controlled (held at zero, or swinging as the
//! scenario's neighbour).

use std::time::Instant;

use thiserror::Error;

use super::metrics::{Metrics, Sample};
use super::scenario::{EstimateSource, Scenario};
use crate::control::arc::{ArcModel, ArcTuning};
use crate::control::coupling::{CouplingOut, CouplingParams, CouplingState};
use crate::control::force::{ControllerKind, ForceController, ForceState};
use crate::control::limits::OutputLimits;
use crate::control::power::PowerParams;
use crate::control::spring::SpringParams;
use crate::control::swim::{SwimParams, SwimWave};
use crate::control::Estimates;
use crate::daemon::config::LinkMode;
use crate::daemon::gate::Gate;
use crate::daemon::link::{LinkInput, LinkOut, LinkParams, LinkState};
use crate::model::presets::{self, PlantError};
use crate::model::sensors::Rng;
use crate::model::{Measurement, PlantParams, N_LINKS};
use crate::validate::InvalidParam;

/// Why a run could not start.
#[derive(Debug, Error)]
pub enum SimError {
    /// The plant could not be had.
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// A scenario or controller setting is out of range.
    #[error("scenario: {0}")]
    Invalid(#[from] InvalidParam),
    /// An experiment could not be set up or did not run its course.
    #[error("{0}")]
    Setup(String),
}

/// A finished run: per-period samples and the metrics over them.
#[derive(Debug, Clone)]
pub struct Run {
    /// The settings used.
    pub scenario: Scenario,
    /// One sample per control period.
    pub samples: Vec<Sample>,
    /// Figures after `settle_s`.
    pub metrics: Metrics,
    /// When the plant's state stopped being finite, s (the run stopped there: no figure of it
    /// is valid).
    pub diverged_at_s: Option<f64>,
}

/// The controller's estimates of link `n` for a scenario.
pub fn estimates(scn: &Scenario, plant: &PlantParams, n: usize) -> Estimates {
    let base = match scn.estimates {
        EstimateSource::Nominal => crate::control::design::nominal_estimates(plant, n),
        EstimateSource::Given(e) => e.hydraulics(),
        EstimateSource::AppendixB => {
            // defcons: "KtE = Kt*0.9; A_E = A; PsE = Ps; BpE = Bp;" (slide3 only; slide2 uses Kt)
            let kt_factor = if scn.controller == ControllerKind::Slide3 {
                0.9
            } else {
                1.0
            };
            Estimates {
                area_m2: presets::A3_M2,
                kt: 9.6e-9 * kt_factor,
                ps_pa: 8.27e6,
                volume_m3: 0.02,
                bulk_modulus_pa: presets::BE_PA,
            }
        }
    };
    let pe = &scn.param_error;
    Estimates {
        area_m2: base.area_m2 * (1.0 + pe.a),
        kt: base.kt * (1.0 + pe.kt),
        ps_pa: base.ps_pa * (1.0 + pe.ps),
        volume_m3: base.volume_m3 * (1.0 + pe.vt),
        bulk_modulus_pa: base.bulk_modulus_pa * (1.0 + pe.be),
    }
}

/// The force controller a scenario asks for.
pub fn force_controller(
    scn: &Scenario,
    est: &Estimates,
    model: &ArcModel,
    dt: f64,
) -> Result<(ForceController, ForceState), InvalidParam> {
    let tune = ArcTuning {
        pieces: scn.arc_pieces,
        ..ArcTuning::DESIGN
    };
    ForceController::build_tuned(
        scn.controller,
        est,
        model,
        tune,
        dt,
        scn.ks_n_per_m,
        scn.initial_velocity_m_s,
    )
}

pub use crate::control::design::position_gains;

/// Run a scenario on its named plant.
pub fn run(scn: &Scenario) -> Result<Run, SimError> {
    let plant = presets::load(&scn.plant)?;
    run_on(scn, &plant)
}

/// The controller half of a scenario's loop: the daemon's own per-link code
/// ([`LinkState::step`]: velocity estimate, spring, force controller, position loop, output
/// gate) on all four links, the force-controlled one in spring mode and the others holding
/// their position (or swinging, as the scenario's neighbour), plus the coupling feedforward.
/// The offline loop ([`run_on`]) and the loop over CAN ([`super::over_can`]) both run exactly
/// this. No allocation per step.
#[derive(Debug, Clone)]
pub struct ScenarioController {
    dt: f64,
    fl: usize,
    params: [LinkParams; N_LINKS],
    links: [LinkState; N_LINKS],
    swim: SwimWave,
    coupling: Option<CouplingParams>,
    coupling_st: CouplingState,
}

/// One control period's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOut {
    /// Valve commands, all links.
    pub u: [f64; N_LINKS],
    /// Spring link: reference force, N.
    pub f_ref: f64,
    /// Spring link: estimated velocity, m/s.
    pub v_est: f64,
    /// Spring link: the limits saturated the command.
    pub saturated: bool,
    /// Spring link: sliding surface (or force error / A), Pa.
    pub s_pa: f64,
    /// Spring link: boundary layer, Pa.
    pub phi_pa: f64,
    /// Spring link: the force controller's diagnostics.
    pub diag: crate::control::ForceDiag,
    /// Spring link: power and energy.
    pub power: crate::control::power::PowerSample,
}

/// A gate that only saturates (the thesis's neighbours and runs without limits).
fn open_gate(limits: OutputLimits) -> Gate {
    Gate {
        limits,
        soft_limit_m: f64::INFINITY,
        tracking_limit_n: f64::INFINITY,
    }
}

impl ScenarioController {
    /// Validate the scenario and build its controllers for `plant`.
    pub fn new(scn: &Scenario, plant: &PlantParams) -> Result<Self, SimError> {
        scn.validate()?;
        let dt = 1.0 / scn.rate_hz;
        let fl = scn.link - 1;
        let est = estimates(scn, plant, fl);
        est.validate().map_err(|e| e.within("estimates"))?;
        let mut model = crate::control::design::arc_model(plant, fl);
        if let EstimateSource::Given(e) = scn.estimates {
            e.validate().map_err(|e| e.within("estimates"))?;
            model = e.model(model);
        }
        let (ctrl, cst) = force_controller(scn, &est, &model, dt)?;
        let spring = SpringParams {
            ks_n_per_m: scn.ks_n_per_m,
            x0_m: 0.0,
            amp_m: scn.x0_amp_m,
            freq_hz: scn.x0_freq_hz,
        };
        spring.validate().map_err(|e| e.within("spring"))?;
        scn.velocity.validate().map_err(|e| e.within("velocity"))?;
        let params: [LinkParams; N_LINKS] = std::array::from_fn(|n| LinkParams {
            mode: if n == fl && scn.force.is_some() {
                LinkMode::Force
            } else if n == fl {
                LinkMode::Spring
            } else {
                LinkMode::Position
            },
            kind: scn.controller,
            force: ctrl,
            force_init: cst,
            spring,
            force_wave: scn.force.unwrap_or_default(),
            position_offset_m: 0.0,
            pid: position_gains(plant, n),
            hold: crate::control::design::hold_gains(plant, n),
            position: None,
            velocity: scn.velocity,
            ka_rad_per_m: plant.links[n].ka_rad_per_m,
            gate: open_gate(if n == fl {
                scn.limits
            } else {
                OutputLimits::NONE
            }),
            fade_in_s: 0.0,
            ident: None,
            power: {
                let e = if n == fl {
                    est
                } else {
                    crate::control::design::nominal_estimates(plant, n)
                };
                PowerParams {
                    area_m2: e.area_m2,
                    kt: e.kt,
                    dead_zone: if n == fl {
                        model.dead_zone
                    } else {
                        plant.links[n].valve.dead_zone
                    },
                }
            },
        });
        let mut swim = SwimParams {
            freq_hz: 0.0,
            amp_deg: [0.0; N_LINKS],
            phase_deg: [0.0; N_LINKS],
        };
        if let Some(nb) = &scn.neighbor {
            swim.freq_hz = nb.freq_hz;
            swim.amp_deg[nb.link - 1] = nb.amp_deg;
        }
        Ok(Self {
            dt,
            fl,
            links: std::array::from_fn(|n| LinkState::new(&params[n])),
            params,
            swim: SwimWave::new(swim, 0.0),
            coupling: scn.coupling.then(|| CouplingParams::for_plant(plant, dt)),
            coupling_st: CouplingState::default(),
        })
    }

    /// Control period, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The force-controlled link, 0-based.
    pub fn force_link(&self) -> usize {
        self.fl
    }

    /// Period `k`: measurements in, valve commands out.
    pub fn step(&mut self, k: usize, meas: &Measurement) -> ControlOut {
        let t = k as f64 * self.dt;
        let f_couple = match &self.coupling {
            Some(c) => c.step(&mut self.coupling_st, &meas.force_n, &meas.position_m, 0),
            None => CouplingOut::default(),
        };
        let outs: [LinkOut; N_LINKS] = std::array::from_fn(|n| {
            let inp = LinkInput {
                t,
                meas: Some((meas.force_n[n], meas.position_m[n])),
                allowed: true,
                supply_pa: meas.supply_pa,
                f_couple: f_couple.force_n[n],
                load: f_couple.load.map(|l| l[n]),
                gap: 0,
                ff: Default::default(),
            };
            self.links[n].step(&self.params[n], &self.swim, n, inp, self.dt)
        });
        self.swim.advance(self.dt);
        let o = &outs[self.fl];
        ControlOut {
            u: outs.map(|o| o.u),
            f_ref: o.reference,
            v_est: o.v_est,
            saturated: o.flags.saturated,
            s_pa: o.diag.s,
            phi_pa: o.diag.phi,
            diag: o.diag,
            power: o.power,
        }
    }
}

/// Run a scenario on a given plant.
pub fn run_on(scn: &Scenario, plant: &PlantParams) -> Result<Run, SimError> {
    let mut ctl = ScenarioController::new(scn, plant)?;
    let (dt, fl) = (ctl.dt(), ctl.force_link());
    let mut rng = Rng::new(scn.seed);
    let mut st = plant.initial_state();
    st.set_link(fl, 0.0, scn.initial_velocity_m_s, 0.0);

    let steps = (scn.duration_s * scn.rate_hz).round() as usize;
    let mut samples = Vec::with_capacity(steps);
    let mut stable = true;
    let mut diverged_at_s = None;
    let started = Instant::now();
    for k in 0..steps {
        let meas = plant.measure(&st, &mut rng);
        let out = ctl.step(k, &meas);
        samples.push(Sample {
            t: k as f64 * dt,
            f_ref: out.f_ref,
            force_n: plant.rod_force(&st, fl),
            force_meas_n: meas.force_n[fl],
            pu_pa: st.pu(fl),
            x_m: st.x(fl),
            v_est_m_s: out.v_est,
            u: out.u[fl],
            saturated: out.saturated,
            s_pa: out.s_pa,
            phi_pa: out.phi_pa,
            supply_pa: plant.hpu.supply(&st.hpu),
            neighbor_x_m: scn.neighbor.map_or(0.0, |nb| st.x(nb.link - 1)),
            rho: out.diag.arc.rho,
            power: out.power,
        });
        let rep = plant.step(&mut st, &out.u, dt);
        let runaway = (0..N_LINKS).any(|n| st.pu(n).abs() > 1.5 * plant.hpu.nominal_pa());
        if rep.diverged || runaway || rep.end_stop.iter().any(|&h| h) {
            stable = false;
        }
        if rep.diverged {
            diverged_at_s = Some(k as f64 * dt);
            break;
        }
    }
    let mut run = finish(
        scn,
        samples,
        stable,
        started.elapsed().as_secs_f64(),
        plant.links[fl].area_m2,
    );
    run.diverged_at_s = diverged_at_s;
    Ok(run)
}

/// Metrics over a finished run's samples.
pub fn finish(scn: &Scenario, samples: Vec<Sample>, stable: bool, wall_s: f64, area: f64) -> Run {
    let mut metrics = Metrics::compute(&samples, scn.settle_s, area, scn.limits.u_max);
    metrics.stable = stable && metrics.finite();
    metrics.realtime_factor = if wall_s > 0.0 {
        scn.duration_s / wall_s
    } else {
        f64::INFINITY
    };
    Run {
        scenario: scn.clone(),
        samples,
        metrics,
        diverged_at_s: None,
    }
}
