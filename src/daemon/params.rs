//! The daemon's parameters: a validated [`Config`] built into everything a cycle needs
//! ([`Params`]): per-link controllers from that link's estimates, the fault thresholds, the
//! swim wave, the coupling and the inverse dynamics, discretised at the configured rate.
//! Checked against the plant description (end stops, supply). Built off the control thread
//! (it allocates); the loop only swaps a built one in.

use std::time::Duration;

use thiserror::Error;

use super::config::{Config, LinkConfig};
use super::fault::FaultParams;
use super::link::{LinkParams, LinkStudy};
use super::reflex::{self, ReflexLinks};
use crate::contract::LinkMode;
use crate::control::contact::ContactParams;
use crate::control::coupling::CouplingParams;
use crate::control::design::{hold_gains, link_model, nominal_estimates, position_gains};
use crate::control::inverse::InverseDynamics;
use crate::control::spring::RestPoint;
use crate::control::swim::SwimParams;
use crate::model::presets::{self, PlantError};
use crate::model::{PlantParams, N_LINKS};
use crate::validate::InvalidParam;

/// Everything a cycle needs, validated and discretised; swapped whole on a reload.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// The configuration it was built from.
    pub config: Config,
    /// Period, s.
    pub dt: f64,
    /// Receive deadline after SYNC.
    pub receive_deadline: Duration,
    /// Supply threshold, Pa.
    pub hpu_min_pa: f64,
    /// Fault thresholds.
    pub faults: FaultParams,
    /// Swim reference.
    pub swim: SwimParams,
    /// Per link.
    pub links: [LinkParams; N_LINKS],
    /// Estimated piston areas (for the published load pressure), m^2.
    pub area_m2: [f64; N_LINKS],
    /// The inertia coupling between the links, when fed forward.
    pub coupling: Option<CouplingParams>,
    /// The tail's inverse dynamics, for position mode's feedforward.
    pub inverse: InverseDynamics,
    /// Contact detection (`None` on a load without a chain).
    pub contact: Option<ContactParams>,
    /// Per link, its contact reflexes.
    pub reflex: [ReflexLinks; N_LINKS],
    /// Which configuration this is: 0 at start, then one more per applied reload or
    /// accepted command (published in every state, returned in command replies).
    pub generation: u64,
}

/// Why a configuration cannot be built into [`Params`].
#[derive(Debug, Error)]
pub enum BuildError {
    /// The plant preset of `plant =` is not available.
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    /// A controller does not validate with these settings.
    #[error("{0}")]
    Invalid(#[from] InvalidParam),
}

impl Params {
    /// Build from a validated configuration.
    pub fn build(cfg: &Config) -> Result<Self, BuildError> {
        cfg.validate()?;
        let plant = presets::load(&cfg.plant)?;
        check_plant(cfg, &plant)?;
        for (n, l) in cfg.link.iter().enumerate() {
            let ka = plant.links[n].ka_rad_per_m;
            match l.mode {
                LinkMode::Position => check_excursion(cfg, n, ka, ("position_mm", l.position_mm))?,
                // a spring on the swim wave, now or once an experiment hands over to it
                _ if l.x0 == RestPoint::Swim && l.spring_runs() => {
                    check_excursion(cfg, n, ka, ("x0_mm", l.x0_mm))?
                }
                _ => {}
            }
        }
        Self::assemble(cfg, &plant, &[LinkStudy::DAEMON; N_LINKS])
    }

    /// An offline study's parameters (`finsim run`'s scenarios): `cfg` on `plant`, each link
    /// built as its `study` says. The study has validated what it sets; the configuration's
    /// rate and safety limits are not checked against the bus and the vehicle (no bus, and a
    /// study's gate is its own).
    pub fn build_study(
        cfg: &Config,
        plant: &PlantParams,
        study: &[LinkStudy; N_LINKS],
    ) -> Result<Self, BuildError> {
        Self::assemble(cfg, plant, study)
    }

    fn assemble(
        cfg: &Config,
        plant: &PlantParams,
        study: &[LinkStudy; N_LINKS],
    ) -> Result<Self, BuildError> {
        let dt = cfg.period_s();
        let mut links = Vec::with_capacity(N_LINKS);
        let mut reflexes = Vec::with_capacity(N_LINKS);
        let mut area = [0.0; N_LINKS];
        for (n, l) in cfg.link.iter().enumerate() {
            let given = l.estimates;
            let est = study[n].estimates.unwrap_or_else(|| {
                given.map_or_else(|| nominal_estimates(plant, n), |e| e.hydraulics)
            });
            let model =
                given.map_or_else(|| link_model(plant, n), |e| e.model(link_model(plant, n)));
            area[n] = est.area_m2;
            let build = |c: &LinkConfig| {
                LinkParams::build(
                    c,
                    &cfg.safety,
                    &est,
                    &model,
                    [position_gains(plant, n), hold_gains(plant, n)],
                    plant.links[n].ka_rad_per_m,
                    dt,
                    &study[n],
                )
            };
            let p = build(l).map_err(|e| e.within_link(n))?;
            let [give, hold] = reflex::configs(&cfg.contact, &cfg.safety, l, n);
            reflexes.push(ReflexLinks {
                give: build(&give).map_err(|e| e.within("contact: give").within_link(n))?,
                hold: build(&hold).map_err(|e| e.within("contact: hold").within_link(n))?,
                neutral: reflex::neutral(&p),
            });
            links.push(p);
        }
        Ok(Self {
            config: cfg.clone(),
            dt,
            receive_deadline: Duration::from_secs_f64(cfg.receive_deadline_us * 1e-6),
            hpu_min_pa: cfg.faults.hpu_min_mpa * 1e6,
            faults: FaultParams {
                input_fail_cycles: cfg.faults.input_fail_cycles,
                tracking_cycles: cfg.safety.tracking_cycles,
            },
            swim: cfg.swim,
            links: links
                .try_into()
                .map_err(|_| InvalidParam::new("link", cfg.link.len(), "four links"))?,
            area_m2: area,
            coupling: cfg
                .coupling_feedforward
                .then(|| CouplingParams::for_plant(plant, dt)),
            inverse: InverseDynamics::new(plant),
            contact: ContactParams::new(plant, cfg.contact.threshold_n, cfg.contact.cycles, dt),
            reflex: reflexes
                .try_into()
                .map_err(|_| InvalidParam::new("link", cfg.link.len(), "four links"))?,
            generation: 0,
        })
    }
}

/// A position-mode link's piston swing, `|position_mm|` plus the swim amplitude through the
/// link's kinematics, stays inside the soft position limit.
/// What the vehicle (the plant description) can honour: a soft position limit inside the end
/// stops, a low-supply threshold below the supply.
fn check_plant(cfg: &Config, plant: &crate::model::PlantParams) -> Result<(), InvalidParam> {
    let soft = cfg.safety.soft_position_limit_mm;
    let stops = plant.links.iter().filter_map(|l| l.stroke_m);
    if let Some(stop_m) = stops.min_by(f64::total_cmp) {
        if soft * 1e-3 >= stop_m {
            return Err(InvalidParam::new(
                "safety.soft_position_limit_mm",
                soft,
                format!(
                    "below the end stops at {:.1} mm (plant {})",
                    stop_m * 1e3,
                    cfg.plant
                ),
            ));
        }
    }
    let supply_mpa = plant.hpu.nominal_pa() * 1e-6;
    let min = cfg.faults.hpu_min_mpa;
    if min >= supply_mpa {
        return Err(InvalidParam::new(
            "faults.hpu_min_mpa",
            min,
            format!(
                "below the supply of {supply_mpa:.2} MPa (plant {}): every link would fault",
                cfg.plant
            ),
        ));
    }
    Ok(())
}

/// Link `n`'s swim wave as rod travel, around its `offset` (the key and its value, mm), stays
/// inside the soft position limit.
fn check_excursion(
    cfg: &Config,
    n: usize,
    ka_rad_per_m: f64,
    (offset_key, offset_mm): (&str, f64),
) -> Result<(), InvalidParam> {
    let soft = cfg.safety.soft_position_limit_mm;
    let swing_mm = cfg.swim.amp_deg[n].to_radians() / ka_rad_per_m * 1e3;
    let room = soft - offset_mm.abs();
    if swing_mm <= room {
        Ok(())
    } else {
        Err(InvalidParam::new(
            format!("swim.amp_deg[{n}]"),
            cfg.swim.amp_deg[n],
            format!(
                "at most {:.2} deg on link {}: its swing {swing_mm:.2} mm plus |{offset_key}| \
                 must stay inside the soft position limit {soft} mm",
                (room.max(0.0) * 1e-3 * ka_rad_per_m).to_degrees(),
                n + 1
            ),
        ))
    }
}
