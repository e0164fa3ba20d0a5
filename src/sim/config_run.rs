//! A finforced configuration run offline: the daemon's own [`Params`] and its
//! [`TailController`] (fault logic, coupling, feedforward, every link, the swim wave) against
//! the plant with zero-order hold, every frame arriving and passing its checks, no CAN
//! (`finsim config`, `tools/control-report`'s position rows). Position links are judged by their piston position
//! against the swim reference, force and spring links by their rod force against theirs; both
//! by the true plant values after `settle_s`.

use serde::Serialize;

use super::SimError;
use crate::contract::LinkMode;
use crate::control::spring::RestPoint;
use crate::daemon::config::Config;
use crate::daemon::cycle::{BuildError, CycleInput, Params, TailController};
use crate::daemon::link::LinkOut;
use crate::model::presets;
use crate::model::sensors::Rng;
use crate::model::N_LINKS;

/// One link's figures over a run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LinkFigures {
    /// Mode name.
    pub mode: &'static str,
    /// RMS of reference minus true value (m for position, N for force modes).
    pub rms_error: f64,
    /// RMS of the reference (same unit).
    pub rms_reference: f64,
    /// `rms_error / rms_reference`, %; `None` when the reference is zero (an `off` link, a
    /// position link that does not swim).
    pub rms_error_pct: Option<f64>,
    /// Largest |true rod force|, N.
    pub peak_force_n: f64,
    /// RMS true rod force, N.
    pub rms_force_n: f64,
    /// Peak over RMS rod force (a sine: 1.41).
    pub force_peak_over_rms: f64,
    /// How far the rod strays from its swim wave (the link's angle through the linkage plus
    /// its offset: `position_mm`, or a spring's `x0_mm`), RMS % of the wave's RMS; `None` for a
    /// link not on the wave (no amplitude, a force link, a spring with its own rest point).
    pub wave_error_pct: Option<f64>,
    /// Share of cycles the gate saturated the valve.
    pub saturation_fraction: f64,
    /// Share of cycles the gate's soft position limit stopped the valve driving outwards.
    pub soft_limit_fraction: f64,
    /// Mean mechanical power into the load, `F v`, W (the daemon's own figure: the load cell
    /// and its velocity estimate).
    pub mean_mech_w: f64,
    /// Mean hydraulic power drawn, `Ps |q|`, W (the daemon's figure).
    pub mean_hydraulic_w: f64,
    /// RMS valve step per cycle.
    pub u_rms_step: f64,
    /// Largest valve step per cycle.
    pub u_max_step: f64,
    /// The fault the daemon's fault logic latched on this link, if any (the valve is neutral
    /// from then on, and the figures after it are of a neutral valve).
    pub fault: Option<&'static str>,
    /// When it latched, s.
    pub fault_at_s: Option<f64>,
}

/// A configuration's run.
#[derive(Debug, Clone, Serialize)]
pub struct ConfigRun {
    /// Per link, tail root first.
    pub links: [LinkFigures; N_LINKS],
    /// No divergence.
    pub stable: bool,
}

#[derive(Default, Clone, Copy)]
struct Acc {
    se: f64,
    sr: f64,
    sf: f64,
    peak_f: f64,
    sat: usize,
    soft: usize,
    /// Sums of (rod - wave)^2 and wave^2, m^2, when the link is on the wave.
    wave: Option<(f64, f64)>,
    mech: f64,
    hydraulic: f64,
    du2: f64,
    du_max: f64,
    n: usize,
}

impl Acc {
    /// Add one cycle of a link: its output, the value it tracks, its rod force, its last command.
    fn add(&mut self, o: &LinkOut, truth: f64, f: f64, last_u: f64) {
        self.se += (o.reference - truth).powi(2);
        self.sr += o.reference.powi(2);
        self.sf += f * f;
        self.peak_f = self.peak_f.max(f.abs());
        self.sat += usize::from(o.flags.saturated);
        self.soft += usize::from(o.flags.position_limited);
        self.mech += o.power.mech_w;
        self.hydraulic += o.power.hydraulic_w;
        let du = (o.u - last_u).abs();
        self.du2 += du * du;
        self.du_max = self.du_max.max(du);
        self.n += 1;
    }

    /// The link's figures from its sums, in `mode`, with the fault it latched and when.
    fn figures(&self, mode: &'static str, fault: Option<(&'static str, f64)>) -> LinkFigures {
        let m = self.n.max(1) as f64;
        let (rms_e, rms_r, rms_f) = (
            (self.se / m).sqrt(),
            (self.sr / m).sqrt(),
            (self.sf / m).sqrt(),
        );
        LinkFigures {
            mode,
            rms_error: rms_e,
            rms_reference: rms_r,
            rms_error_pct: (rms_r > 1e-9).then(|| 100.0 * rms_e / rms_r),
            peak_force_n: self.peak_f,
            rms_force_n: rms_f,
            force_peak_over_rms: self.peak_f / rms_f.max(1e-12),
            wave_error_pct: self
                .wave
                .and_then(|(e, r)| (r > 0.0).then(|| 100.0 * (e / r).sqrt())),
            saturation_fraction: self.sat as f64 / m,
            soft_limit_fraction: self.soft as f64 / m,
            mean_mech_w: self.mech / m,
            mean_hydraulic_w: self.hydraulic / m,
            u_rms_step: (self.du2 / m).sqrt(),
            u_max_step: self.du_max,
            fault: fault.map(|f| f.0),
            fault_at_s: fault.map(|f| f.1),
        }
    }
}

/// Run `cfg` for `duration_s` (figures after `settle_s`), sensor noise from `seed`.
pub fn run_config(
    cfg: &Config,
    duration_s: f64,
    settle_s: f64,
    seed: u64,
) -> Result<ConfigRun, SimError> {
    let params = Params::build(cfg).map_err(|e| match e {
        BuildError::Plant(p) => SimError::Plant(p),
        BuildError::Invalid(i) => SimError::Invalid(i),
    })?;
    let plant = presets::load(&cfg.plant)?;
    let dt = params.dt;
    let mut tail = TailController::new(Box::new(params));
    let mut rng = Rng::new(seed);
    let mut st = plant.initial_state();
    let mut acc = [Acc::default(); N_LINKS];
    let mut last_u = [0.0; N_LINKS];
    let steps = (duration_s / dt).round() as usize;
    let mut stable = true;
    let mut faults: [Option<(&'static str, f64)>; N_LINKS] = [None; N_LINKS];
    for k in 0..steps {
        let t = k as f64 * dt;
        let meas = plant.measure(&st, &mut rng);
        let wave = wave_positions(&tail);
        let outs = tail.step(&CycleInput::measured(&meas)).outs;
        for (n, f) in faults.iter_mut().enumerate() {
            if f.is_none() {
                *f = tail.supervisor().code(n).map(|c| (c.name(), t));
            }
        }
        if t >= settle_s {
            for n in 0..N_LINKS {
                let f = plant.rod_force(&st, n);
                let truth = if tail.link(n).mode() == LinkMode::Position {
                    st.x(n)
                } else {
                    f
                };
                acc[n].add(&outs[n], truth, f, last_u[n]);
                if let Some(w) = wave[n] {
                    let (e, r) = acc[n].wave.get_or_insert((0.0, 0.0));
                    *e += (st.x(n) - w).powi(2);
                    *r += (w - wave_offset(&tail, n)).powi(2);
                }
            }
        }
        last_u = outs.map(|o| o.u);
        let rep = plant.step(&mut st, &last_u, dt);
        if rep.diverged {
            stable = false;
            break;
        }
    }
    let figures: [LinkFigures; N_LINKS] =
        std::array::from_fn(|n| acc[n].figures(tail.link(n).mode().name(), faults[n]));
    let stable = stable && figures.iter().all(|f| f.rms_error.is_finite());
    Ok(ConfigRun {
        links: figures,
        stable,
    })
}

/// Each link's rod position on its swim wave this cycle, m (before the cycle's step advances
/// the wave): position links, and springs whose rest point follows the wave; `None` for the
/// others and for links the wave does not move.
fn wave_positions(tail: &TailController) -> [Option<f64>; N_LINKS] {
    std::array::from_fn(|n| {
        let l = &tail.params().links[n];
        let on_wave = match tail.link(n).mode() {
            LinkMode::Position => true,
            LinkMode::Spring => l.spring.rest == RestPoint::Swim,
            _ => false,
        };
        let swims = tail.params().swim.amp_deg[n] > 0.0;
        (on_wave && swims).then(|| wave_offset(tail, n) + tail.swim().angle(n).0 / l.ka_rad_per_m)
    })
}

/// The offset link `n`'s wave runs about, m: a spring's rest position, else position mode's.
fn wave_offset(tail: &TailController, n: usize) -> f64 {
    let l = &tail.params().links[n];
    match tail.link(n).mode() {
        LinkMode::Spring => l.spring.x0_m,
        _ => l.position_offset_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fault_the_daemon_latches_is_reported_with_its_time() {
        let mut cfg = Config::example();
        // a spring that cannot track within 0.01 N for one cycle faults at once
        cfg.safety.tracking_limit_n = 0.01;
        cfg.safety.tracking_cycles = 1;
        let r = run_config(&cfg, 1.0, 0.5, 1).unwrap();
        assert_eq!(r.links[2].fault, Some("tracking-limit"));
        assert!(
            r.links[2].fault_at_s.is_some_and(|t| t < 0.5),
            "{:?}",
            r.links[2]
        );
        let clean = run_config(&Config::example(), 1.0, 0.5, 1).unwrap();
        assert!(clean.links.iter().all(|l| l.fault.is_none()));
    }
}
