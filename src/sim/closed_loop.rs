//! The offline closed loop: plant, sensors and the daemon's tail controller
//! ([`TailController`]) at the control rate with zero-order hold, no CAN. The force-controlled link runs a virtual
//! spring; every other link is position controlled (held at zero, or swinging as the
//! scenario's neighbour).

use std::time::Instant;

use thiserror::Error;

use super::metrics::{Metrics, Sample};
use super::scenario::Scenario;
use crate::daemon::cycle::{BuildError, CycleInput, Params, TailController};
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

pub use crate::control::design::position_gains;

/// Run a scenario on its named plant.
pub fn run(scn: &Scenario) -> Result<Run, SimError> {
    let plant = presets::load(&scn.plant)?;
    run_on(scn, &plant)
}

/// The controller half of a scenario's loop: the daemon's [`TailController`] over the
/// scenario's [`Config`] ([`Scenario::config`]: the example configuration with the force-
/// controlled link in spring (or force) mode and the others holding their position or
/// swinging as the neighbour), its links built as [`Scenario::studies`] says. The offline loop
/// ([`run_on`]) and the loop over CAN ([`super::over_can`]) both run exactly this. No
/// allocation per step.
#[derive(Debug)]
pub struct ScenarioController {
    fl: usize,
    tail: TailController,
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

impl ScenarioController {
    /// Validate the scenario and build its controllers for `plant`.
    pub fn new(scn: &Scenario, plant: &PlantParams) -> Result<Self, SimError> {
        scn.validate()?;
        let cfg = scn.config();
        let studies = scn.studies(plant)?;
        let params = Params::build_study(&cfg, plant, &studies).map_err(|e| match e {
            BuildError::Plant(p) => SimError::Plant(p),
            BuildError::Invalid(i) => SimError::Invalid(i),
        })?;
        Ok(Self {
            fl: scn.link - 1,
            tail: TailController::new(Box::new(params)),
        })
    }

    /// Control period, s.
    pub fn dt(&self) -> f64 {
        self.tail.params().dt
    }

    /// The force-controlled link, 0-based.
    pub fn force_link(&self) -> usize {
        self.fl
    }

    /// A link whose fault the daemon's fault logic latched (a non-finite computation: the
    /// study's gates have no soft or tracking limit), and the fault.
    pub fn fault(&self) -> Option<(usize, crate::contract::FaultCode)> {
        (0..N_LINKS).find_map(|n| self.tail.supervisor().code(n).map(|c| (n, c)))
    }

    /// The next period: measurements in, valve commands out.
    pub fn step(&mut self, meas: &Measurement) -> ControlOut {
        self.step_input(&CycleInput::measured(meas))
    }

    /// The next period on an input as the daemon's receiver hands it on (a logged cycle).
    pub fn step_input(&mut self, input: &CycleInput) -> ControlOut {
        let outs = self.tail.step(input).outs;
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
        let out = ctl.step(&meas);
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
            rho: out.diag.arc.map_or([0.0; 2], |a| a.rho),
            power: out.power,
        });
        let rep = plant.step(&mut st, &out.u, dt);
        let runaway = (0..N_LINKS).any(|n| st.pu(n).abs() > 1.5 * plant.hpu.nominal_pa());
        if rep.diverged || runaway || rep.end_stop.iter().any(|&h| h) || ctl.fault().is_some() {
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
