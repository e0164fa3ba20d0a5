//! A finforced configuration against a plant with contacts (`finsim contact`,
//! `tools/contact-report`): the daemon's [`TailController`] with its contact detection, the
//! plant's contacts as truth, and an operator's script (e-stop, reset, a new configuration)
//! at given times. It reports, per contact, when and where the daemon found it against when
//! it began, and per link the estimate's largest excursion and every contact found while
//! nothing touched the tail (a false alarm).

use serde::Serialize;

use super::SimError;
use crate::daemon::config::Config;
use crate::daemon::cycle::{BuildError, CycleInput, Params, TailController};
use crate::daemon::fault::Requests;
use crate::model::contact::Contact;
use crate::model::sensors::Rng;
use crate::model::{PlantParams, N_LINKS};

/// After the last touch of any contact, how long the estimates may still stand beyond the
/// threshold without counting as a false alarm, s.
pub const AFTERMATH_S: f64 = 0.5;

/// What the operator does at a time.
#[derive(Debug, Clone)]
pub enum Action {
    /// Latch the e-stop.
    Estop,
    /// Reset every link (and the e-stop).
    Reset,
    /// Apply a new configuration, bumplessly, as `finctl set` does.
    Apply(Box<Config>),
}

/// One contact's finding.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Finding {
    /// The contact's link, 1-4.
    pub link: usize,
    /// When it began, s.
    pub start_s: f64,
    /// Cycles from its first touch (a pulse: its start) to the daemon's finding, `None` if
    /// not found while it lasted.
    pub delay_cycles: Option<u64>,
    /// The link it was found on, 1-4.
    pub found_link: Option<usize>,
    /// Its largest normal force, N (truth).
    pub peak_force_n: f64,
    /// When it first touched (an obstacle meets the tail only when the tail reaches it), s.
    pub touched_s: Option<f64>,
    /// Its largest normal force from [`LATE_S`] after the first touch on, N: what the tail
    /// pushes with once it has had time to react, beside the impact's.
    pub peak_late_n: f64,
    /// Its impulse, the integral of its normal force over the run, N s.
    pub impulse_n_s: f64,
}

/// How long after the first touch [`Finding::peak_late_n`] starts, s: the impact is over and
/// the hydraulics have had time to act on a finding.
pub const LATE_S: f64 = 0.1;

/// One link's estimate over the run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LinkNoise {
    /// Largest |estimate| while nothing touched the tail (after the detector armed), N.
    pub peak_n: f64,
    /// RMS estimate over the same cycles, N.
    pub rms_n: f64,
    /// Contacts found on this link while nothing touched the tail (each finding once, however
    /// many cycles it stands).
    pub false_alarms: u64,
}

/// A run's figures.
#[derive(Debug, Clone, Serialize)]
pub struct ContactRun {
    /// Per contact of the plant, in order.
    pub findings: Vec<Finding>,
    /// Per link.
    pub links: [LinkNoise; N_LINKS],
    /// The configuration's thresholds, N.
    pub thresholds_n: [f64; N_LINKS],
    /// Cycles run.
    pub cycles: u64,
    /// Cycles in which no contact could be declared (the detector arming, a rod at its end
    /// stop).
    pub unarmed_cycles: u64,
    /// No divergence.
    pub stable: bool,
    /// Every cycle, when asked for.
    #[serde(skip)]
    pub trace: Vec<TraceRow>,
}

/// One cycle of a traced run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    /// Time, s.
    pub t: f64,
    /// The contacts' normal forces summed (truth), N.
    pub contact_n: f64,
    /// Per link: the estimate at the rod, N.
    pub estimate_n: [f64; N_LINKS],
    /// Per link: the true rod position, m.
    pub x_m: [f64; N_LINKS],
    /// Per link: the valve command.
    pub u: [f64; N_LINKS],
    /// Per link: in contact (latched).
    pub latched: [bool; N_LINKS],
}

fn build(cfg: &Config) -> Result<Params, SimError> {
    Params::build(cfg).map_err(|e| match e {
        BuildError::Plant(p) => SimError::Plant(p),
        BuildError::Invalid(i) => SimError::Invalid(i),
    })
}

/// Run `cfg` against `plant` (its contacts the truth) for `duration_s`, sensor noise from
/// `seed`, the operator's `script` at its times.
pub fn run_contacts(
    cfg: &Config,
    plant: &PlantParams,
    duration_s: f64,
    seed: u64,
    script: &[(f64, Action)],
    trace: bool,
) -> Result<ContactRun, SimError> {
    plant.validate()?;
    let params = build(cfg)?;
    let dt = params.dt;
    let mut tail = TailController::new(Box::new(params));
    let mut pending: Vec<(u64, Action)> = Vec::new();
    for (at, a) in script {
        if let Action::Apply(c) = a {
            // a configuration that does not build is the caller's error, before the run
            build(c)?;
        }
        pending.push(((at / dt).round() as u64, a.clone()));
    }
    let mut rng = Rng::new(seed);
    let mut st = plant.initial_state();
    let mut findings: Vec<Finding> = plant.contacts.0.iter().map(finding_of).collect();
    let mut touched = vec![0u64; findings.len()];
    let mut last_touch: Option<u64> = None;
    let mut unarmed = 0;
    let mut rows = Vec::new();
    let mut prev_found: Option<usize> = None;
    let (mut sum2, mut quiet) = ([0.0; N_LINKS], 0u64);
    let mut links = [LinkNoise::default(); N_LINKS];
    let steps = (duration_s / dt).round() as u64;
    let mut stable = true;
    for k in 0..steps {
        let t = k as f64 * dt;
        let meas = plant.measure(&st, &mut rng);
        let mut input = CycleInput::measured(&meas);
        input.req = requests(&mut tail, &pending, k)?;
        let cmds = tail.step(&input);
        let truth: Vec<f64> = plant.contact_forces(&st).collect();
        if truth.iter().any(|f| *f != 0.0) {
            last_touch = Some(k);
        }
        let aftermath = (AFTERMATH_S / dt).round() as u64;
        let touching = last_touch.is_some_and(|l| k - l <= aftermath);
        for (i, f) in findings.iter_mut().enumerate() {
            let c = &plant.contacts.0[i];
            if truth[i] != 0.0 {
                f.peak_force_n = f.peak_force_n.max(truth[i].abs());
                f.impulse_n_s += truth[i].abs() * dt;
                if f.touched_s.is_some_and(|t0| t - t0 >= LATE_S) {
                    f.peak_late_n = f.peak_late_n.max(truth[i].abs());
                }
                if f.touched_s.is_none() {
                    f.touched_s = Some(t);
                    touched[i] = k;
                }
            }
            if c.present(t) && f.touched_s.is_some() && f.delay_cycles.is_none() {
                if let Some(n) = cmds.contact.found {
                    f.delay_cycles = Some(k - touched[i]);
                    f.found_link = Some(n + 1);
                }
            }
        }
        unarmed += u64::from(!cmds.contact.armed);
        if !touching && cmds.contact.armed {
            quiet += 1;
            for n in 0..N_LINKS {
                let e = cmds.contact.force_n[n];
                links[n].peak_n = links[n].peak_n.max(e.abs());
                sum2[n] += e * e;
            }
            if let (Some(n), None) = (cmds.contact.found, prev_found) {
                links[n].false_alarms += 1;
            }
        }
        prev_found = cmds.contact.found;
        let u = std::array::from_fn(|n| cmds.outs[n].u);
        if trace {
            rows.push(TraceRow {
                t,
                contact_n: truth.iter().map(|f| f.abs()).sum(),
                estimate_n: cmds.contact.force_n,
                x_m: std::array::from_fn(|n| st.x(n)),
                u,
                latched: cmds.contact_latched,
            });
        }
        if plant.step(&mut st, &u, dt).diverged {
            stable = false;
            break;
        }
    }
    for n in 0..N_LINKS {
        links[n].rms_n = (sum2[n] / quiet.max(1) as f64).sqrt();
    }
    Ok(ContactRun {
        findings,
        links,
        thresholds_n: cfg.contact.threshold_n,
        cycles: steps,
        unarmed_cycles: unarmed,
        stable,
        trace: rows,
    })
}

fn finding_of(c: &Contact) -> Finding {
    let start_s = match *c {
        Contact::Obstacle { start_s, .. } | Contact::Pulse { start_s, .. } => start_s,
    };
    Finding {
        link: c.link() + 1,
        start_s,
        delay_cycles: None,
        found_link: None,
        peak_force_n: 0.0,
        touched_s: None,
        peak_late_n: 0.0,
        impulse_n_s: 0.0,
    }
}

/// The operator's requests for cycle `k`, a configuration applied first.
fn requests(
    tail: &mut TailController,
    script: &[(u64, Action)],
    k: u64,
) -> Result<Requests, SimError> {
    let mut req = Requests::default();
    for (_, a) in script.iter().filter(|(at, _)| *at == k) {
        match a {
            Action::Estop => req.estop = true,
            Action::Reset => req.reset = 0x0F,
            Action::Apply(c) => {
                let mut p = build(c)?;
                p.generation = tail.params().generation + 1;
                let _old = tail.apply(Box::new(p));
            }
        }
    }
    Ok(req)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::contact::Contacts;
    use crate::model::presets;

    #[test]
    fn a_rod_step_on_the_fin_is_found_and_the_swim_alone_is_no_contact() {
        let cfg = Config::example();
        let mut plant = presets::vcuuv();
        plant.contacts = Contacts(vec![Contact::Pulse {
            link: 4,
            force_n: 150.0,
            start_s: 3.0,
            duration_s: 0.5,
        }]);
        let r = run_contacts(&cfg, &plant, 5.0, 1, &[], false).unwrap();
        assert!(r.stable);
        let f = r.findings[0];
        assert_eq!(f.found_link, Some(4), "{f:?}");
        assert!(f.delay_cycles.is_some_and(|d| d <= 4), "{f:?}");
        assert!(r.links.iter().all(|l| l.false_alarms == 0), "{:?}", r.links);
        assert!(r.links.iter().all(|l| l.peak_n > 0.0), "{:?}", r.links);
    }

    #[test]
    fn a_configuration_that_does_not_build_is_refused_before_the_run() {
        let cfg = Config::example();
        let mut bad = cfg.clone();
        bad.contact.cycles = 0;
        let script = [(1.0, Action::Apply(Box::new(bad)))];
        let e = run_contacts(&cfg, &presets::vcuuv(), 2.0, 1, &script, false).unwrap_err();
        assert!(e.to_string().contains("contact.cycles"), "{e}");
    }
}
