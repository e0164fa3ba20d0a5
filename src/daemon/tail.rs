//! The tail's controller, the one composition every loop runs: the fault logic
//! ([`super::fault`]), the inertia coupling and the whole-chain observer
//! ([`crate::control::coupling`]), position mode's inverse-dynamics feedforward, every link's
//! controller and output gate ([`super::link`]) and the swim wave, in that order, once per
//! period. Inputs in SI (the checked sensor readings, the operator's requests), commands and
//! diagnostics out.
//!
//! The daemon's cycle ([`super::cycle`]) wraps it in its I/O (receiver, bus health,
//! heartbeat, publisher); the offline simulator (`finsim run`, `finsim config`, the sweeps),
//! the identification runs, log replay and every report step this same type, so a figure
//! measured offline is a figure of the code on the vehicle.
//!
//! Pure: validated parameters ([`Params`]) and separate state, no I/O, no clock, no
//! allocation in [`TailController::step`]: a logged input gives the same commands bit for bit.

use super::fault::Supervisor;
use super::inputs::CycleInput;
use super::link::{Feedforward, LinkInput, LinkOut, LinkParams, LinkState, BLEND_S};
use super::params::Params;
use crate::contract::LinkMode;
use crate::control::contact::{ContactOut, ContactState};
use crate::control::coupling::{CouplingOut, CouplingState};
use crate::control::inverse::LinkMotion;
use crate::control::swim::SwimWave;
use crate::model::{Measurement, N_LINKS};

/// The tail controller's state over its parameters.
#[derive(Debug)]
pub struct TailController {
    params: Box<Params>,
    links: [LinkState; N_LINKS],
    sup: Supervisor,
    /// Links whose force loop flagged a tracking error last cycle (a fault input).
    tracking: [bool; N_LINKS],
    cycle: u64,
    t: f64,
    /// The last supply pressure that passed its checks, Pa (NaN before the first).
    supply_pa: f64,
    coupling: CouplingState,
    ever_healthy: bool,
    /// The valve enables of last cycle (what the driver's `active` bits must confirm).
    enabled: [bool; N_LINKS],
    /// Links whose computation went non-finite last cycle.
    non_finite: [bool; N_LINKS],
    /// The running swim wave (bumpless across changes).
    swim: SwimWave,
    contact: ContactState,
    /// Per link: a contact was found and no reset has cleared it since.
    contact_latched: [bool; N_LINKS],
    /// Per link: the reflex's parameters in place of the configured ones, while a contact is
    /// latched.
    acting: [Option<LinkParams>; N_LINKS],
    /// Consecutive cycles with every estimate within its threshold, while latched.
    clear_cycles: u64,
    /// Per link: what it does about a latched contact.
    role: [Role; N_LINKS],
}

/// What a link does about a latched contact.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    /// Its configured parameters (no contact, or others swim on).
    Configured,
    /// What the links not in contact do.
    Beside,
    /// Its own reflex.
    Reflex,
}

/// What one period's control decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Commands {
    /// The cycle it ran (the counter before it advanced).
    pub cycle: u64,
    /// Per link: the command and its diagnostics.
    pub outs: [LinkOut; N_LINKS],
    /// Per link: the valve enabled.
    pub enable: [bool; N_LINKS],
    /// Every link's inputs were healthy.
    pub healthy: bool,
    /// Contact detection's estimate and finding this cycle.
    pub contact: ContactOut,
    /// Per link: in contact (latched until a reset of the link).
    pub contact_latched: [bool; N_LINKS],
}

impl TailController {
    /// At rest with `params`, cycle 0.
    pub fn new(params: Box<Params>) -> Self {
        Self {
            links: std::array::from_fn(|n| LinkState::new(&params.links[n])),
            sup: Supervisor::new(params.faults),
            swim: SwimWave::new(params.swim, BLEND_S),
            params,
            tracking: [false; N_LINKS],
            cycle: 0,
            t: 0.0,
            supply_pa: f64::NAN,
            coupling: CouplingState::default(),
            ever_healthy: false,
            enabled: [false; N_LINKS],
            non_finite: [false; N_LINKS],
            contact: ContactState::default(),
            contact_latched: [false; N_LINKS],
            acting: [None; N_LINKS],
            clear_cycles: 0,
            role: [Role::Configured; N_LINKS],
        }
    }

    /// The parameters in force.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Cycles run.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// The fault logic.
    pub fn supervisor(&self) -> &Supervisor {
        &self.sup
    }

    /// Link `n`'s controller state.
    pub fn link(&self, n: usize) -> &LinkState {
        &self.links[n]
    }

    /// Link `n`'s reflex parameters while it acts on a latched contact (`None`: its
    /// configured ones).
    pub fn acting(&self, n: usize) -> Option<&LinkParams> {
        self.acting[n].as_ref()
    }

    /// Per link: in contact, latched until a reset of the link.
    pub fn contact_latched(&self) -> [bool; N_LINKS] {
        self.contact_latched
    }

    /// The swim wave as it runs (bumpless across changes).
    pub fn swim(&self) -> &SwimWave {
        &self.swim
    }

    /// The last supply pressure that passed its checks, Pa (NaN before the first).
    pub fn supply_pa(&self) -> f64 {
        self.supply_pa
    }

    /// Every link's inputs were healthy in some cycle.
    pub fn ever_healthy(&self) -> bool {
        self.ever_healthy
    }

    /// Start at cycle `cycle` instead of 0, the time and the swim wave advanced through the
    /// cycles before it as [`Self::step`] advances them (replay of a log that starts mid-run;
    /// the estimators and the fault logic still start fresh).
    pub fn skip_to(&mut self, cycle: u64) {
        let dt = self.params.dt;
        for _ in self.cycle..cycle {
            self.t += dt;
            self.swim.advance(dt);
        }
        self.cycle = self.cycle.max(cycle);
    }

    /// Swap in new parameters between two cycles, bumplessly; returns the old ones.
    pub fn apply(&mut self, new: Box<Params>) -> Box<Params> {
        for n in 0..N_LINKS {
            // a link acting on a contact stays on its reflex until the contact is cleared,
            // unless the new configuration turns it off: that is obeyed at once
            if self.acting[n].is_some() && new.links[n].mode == LinkMode::Off {
                self.acting[n] = None;
            }
            if self.acting[n].is_none() {
                self.links[n].retune(&new.links[n], new.generation);
            }
        }
        self.swim.retarget(new.swim);
        self.sup.set_params(new.faults);
        std::mem::replace(&mut self.params, new)
    }

    /// One period on `input`: the fault logic, the coupling, every link's controller and
    /// gate, the swim wave; then the cycle counter and the time advance.
    pub fn step(&mut self, input: &CycleInput) -> Commands {
        let mut health = input.checks;
        health.tracking = self.tracking;
        health.non_finite = std::mem::take(&mut self.non_finite);
        if let Some(active) = input.valve_active {
            health.spool_inactive = std::array::from_fn(|n| self.enabled[n] && !active[n]);
        }
        let _transitions = self.sup.step(&health, input.req);
        let healthy = health.link.iter().all(Option::is_none) && health.hpu.is_none();
        self.ever_healthy |= healthy;
        if let Some(pa) = input.supply_pa {
            self.supply_pa = pa;
        }
        let contact = self.detect_contact(input);
        let f_couple = self.coupling_forces(input);
        let p = &*self.params;
        let ff = position_feedforward(p, &self.links, &self.swim, self.coupling.acc());
        let mut outs = [LinkOut::default(); N_LINKS];
        let mut enable = [false; N_LINKS];
        for n in 0..N_LINKS {
            let allowed = self.sup.allowed(n) && !input.neutral;
            let li = LinkInput {
                t: self.t,
                meas: input.sensor[n],
                allowed,
                supply_pa: self.supply_pa,
                f_couple: f_couple.force_n[n],
                load: f_couple.load.map(|l| l[n]),
                gap: input.gap,
                ff: ff[n],
            };
            let lp = self.acting[n].as_ref().unwrap_or(&p.links[n]);
            outs[n] = self.links[n].step(lp, &self.swim, n, li, p.dt);
            let mode = self.links[n].mode();
            let force_mode = matches!(mode, LinkMode::Force | LinkMode::Spring);
            self.tracking[n] = outs[n].flags.tracking && force_mode && allowed;
            enable[n] = allowed && mode != LinkMode::Off && !outs[n].non_finite;
            self.non_finite[n] = outs[n].non_finite;
        }
        self.enabled = enable;
        self.swim.advance(p.dt);
        let cycle = self.cycle;
        self.cycle += 1;
        self.t += p.dt;
        Commands {
            cycle,
            outs,
            enable,
            healthy,
            contact,
            contact_latched: self.contact_latched,
        }
    }

    /// Each link's external force and whether it is in contact; a reset of a link clears its
    /// latch (a contact still there is found again).
    fn detect_contact(&mut self, input: &CycleInput) -> ContactOut {
        for n in 0..N_LINKS {
            if input.req.reset & (1 << n) != 0 {
                self.contact_latched[n] = false;
            }
        }
        let Some(c) = &self.params.contact else {
            // no detection (a load without a chain): nothing stays latched or acting
            self.contact_latched = [false; N_LINKS];
            self.resume();
            return ContactOut::default();
        };
        let out = c.step(&mut self.contact, &input.sensor, input.gap);
        let clear = out.armed && !out.beyond.iter().any(|b| *b);
        self.clear_cycles = if clear { self.clear_cycles + 1 } else { 0 };
        let after = self.params.config.contact.clear_after_s;
        if after > 0.0 && self.clear_cycles as f64 * self.params.dt >= after {
            self.contact_latched = [false; N_LINKS];
        }
        if let Some(n) = out.found {
            self.contact_latched[n] = true;
        }
        if self.contact_latched.iter().any(|l| *l) {
            self.react(&out, input);
        } else {
            self.resume();
        }
        out
    }

    /// While a contact is latched: the link found in contact, and every link whose estimate
    /// passes its threshold, takes its reflex; every other link not yet acting takes what the
    /// others do; each around where its rod is now. A force on one link shows on its
    /// neighbours' estimates too before the observer has placed it, so each link that feels
    /// one gives way, not only the one it was placed on.
    fn react(&mut self, out: &ContactOut, input: &CycleInput) {
        let c = &self.params.config.contact;
        for m in 0..N_LINKS {
            let x = input.sensor[m].map_or(self.links[m].last_meas().1, |r| r.1);
            let r = &self.params.reflex[m];
            let feels = out.beyond[m] || out.found == Some(m);
            let next = match self.role[m] {
                // a link that is off stays off: a reflex never energises a valve
                _ if self.acting[m].is_none() && self.links[m].mode() == LinkMode::Off => {
                    (Role::Reflex, None)
                }
                Role::Reflex => continue,
                _ if feels => (Role::Reflex, r.acting(c.reflex[m], x)),
                Role::Configured => (Role::Beside, r.beside(c.others, x)),
                Role::Beside => continue,
            };
            self.role[m] = next.0;
            if let Some(p) = next.1 {
                self.links[m].retune(&p, self.params.generation);
                self.acting[m] = Some(p);
            }
        }
    }

    /// No contact is latched: every link acting on one returns to its configured parameters.
    /// An experiment the contact interrupted is not started again: the link resumes in the
    /// mode its experiment hands over to.
    fn resume(&mut self) {
        self.role = [Role::Configured; N_LINKS];
        for n in 0..N_LINKS {
            if self.acting[n].take().is_some() {
                let mut p = self.params.links[n];
                if p.mode == LinkMode::Ident {
                    p.mode = p.ident.map_or(LinkMode::Off, |i| i.cfg.then);
                }
                self.links[n].retune(&p, self.params.generation);
            }
        }
    }

    /// The force the neighbours' accelerations put on each link (zero without the coupling
    /// feedforward), and the whole-chain observer's estimates; a link whose frame failed counts
    /// with its last reading. While any link's frame is missing (a lost frame, a failed check,
    /// a faulted sensor) the chain's estimates are not handed on: its model of that link is
    /// stale, and each `arc` runs on its own observer, which kept running.
    fn coupling_forces(&mut self, input: &CycleInput) -> CouplingOut {
        let Some(c) = &self.params.coupling else {
            return CouplingOut::default();
        };
        let meas = std::array::from_fn(|n| input.sensor[n].unwrap_or(self.links[n].last_meas()));
        let force = meas.map(|m| m.0);
        let pos = meas.map(|m| m.1);
        let mut out = c.step(&mut self.coupling, &force, &pos, input.gap);
        if input.sensor.iter().any(Option::is_none) {
            out.load = None;
        }
        out
    }
}

impl CycleInput {
    /// A period whose every frame came and passed its checks, carrying `meas` (the offline
    /// loops: a plant's sensors read directly, no bus).
    pub fn measured(meas: &Measurement) -> Self {
        Self {
            sensor: std::array::from_fn(|n| Some((meas.force_n[n], meas.position_m[n]))),
            supply_pa: Some(meas.supply_pa),
            ..Self::default()
        }
    }
}

/// Position mode's inverse-dynamics feedforward for every link (zero unless a link runs
/// position mode over the force loop): links in position mode move on their swim references,
/// the others are held where they were last measured, accelerating as the coupling's load
/// observers estimate (0 without the coupling feedforward).
fn position_feedforward(
    p: &Params,
    links: &[LinkState; N_LINKS],
    swim: &SwimWave,
    acc: [f64; N_LINKS],
) -> [Feedforward; N_LINKS] {
    let over_force =
        |n: usize| links[n].mode() == LinkMode::Position && p.links[n].position.is_some();
    if !(0..N_LINKS).any(over_force) {
        return [Feedforward::default(); N_LINKS];
    }
    let dt = p.dt;
    let motion = std::array::from_fn(|n| {
        if links[n].mode() == LinkMode::Position {
            LinkMotion::Reference {
                at: [0.0, dt, 2.0 * dt].map(|a| swim.angle_ahead(n, a)),
                offset_m: p.links[n].position_offset_m,
            }
        } else {
            LinkMotion::Measured {
                x_m: links[n].last_meas().1,
                acc: acc[n],
            }
        }
    });
    p.inverse.feedforward(&motion, dt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::config::Config;
    use crate::model::contact::{Contact, Contacts};
    use crate::model::presets;
    use crate::model::sensors::Rng;

    /// The example's wave with every link in position mode over `arc`.
    fn all_position() -> Config {
        let mut cfg = Config::example();
        for l in &mut cfg.link {
            l.mode = LinkMode::Position;
            l.position_hz = 3.0;
        }
        cfg
    }

    /// 200 N on link 4's rod from 3 s for 0.3 s.
    fn push() -> Contact {
        Contact::Pulse {
            link: 4,
            force_n: 200.0,
            start_s: 3.0,
            duration_s: 0.3,
        }
    }

    /// Run `tail` on the vcuuv plant with `contacts` from `from` to `to` cycles, a reset of
    /// every link at cycle `reset`; the largest valve step of any link.
    fn run(tail: &mut TailController, contacts: &[Contact], cycles: u64, reset: u64) -> f64 {
        let mut plant = presets::vcuuv();
        plant.contacts = Contacts(contacts.to_vec());
        let mut st = plant.initial_state();
        let mut rng = Rng::new(5);
        let (dt, mut last, mut step) = (tail.params().dt, [0.0; N_LINKS], 0.0f64);
        for k in 0..cycles {
            let mut input = CycleInput::measured(&plant.measure(&st, &mut rng));
            if k == reset {
                input.req.reset = 0x0F;
            }
            let u = tail.step(&input).outs.map(|o| o.u);
            if k > 0 {
                step = (0..N_LINKS).fold(step, |a, n| a.max((u[n] - last[n]).abs()));
            }
            last = u;
            plant.step(&mut st, &u, dt);
        }
        step
    }

    #[test]
    fn a_contact_makes_its_link_give_and_the_others_hold_until_a_reset() {
        let cfg = all_position();
        let mut tail = TailController::new(Box::new(Params::build(&cfg).unwrap()));
        let push = push();
        let slew = cfg.safety.slew_per_s * tail.params().dt;
        let step = run(&mut tail, &[push], 1600, u64::MAX);
        assert_eq!(tail.contact_latched(), [false, false, false, true]);
        let give = tail.acting(3).expect("link 4 gives");
        assert_eq!(give.mode, LinkMode::Spring);
        assert_eq!(give.spring.ks_n_per_m, cfg.contact.give_ks_n_per_m[3]);
        for n in 0..3 {
            // each holds, or gives where the force showed on it too
            let ks = tail.acting(n).expect("the others act").spring.ks_n_per_m;
            let allowed = [cfg.safety.ks_max_n_per_m, cfg.contact.give_ks_n_per_m[n]];
            assert!(allowed.contains(&ks), "link {}: {ks}", n + 1);
            assert_eq!(tail.link(n).mode(), LinkMode::Spring);
        }
        // no step in any valve command beyond the gate's slew
        assert!(step <= slew + 1e-12, "{step} > {slew}");
        // a reset resumes the wave
        let mut tail2 = TailController::new(Box::new(Params::build(&cfg).unwrap()));
        run(&mut tail2, &[push], 1400, u64::MAX);
        assert!(tail2.contact_latched()[3]);
        run(&mut tail2, &[], 600, 200);
        assert_eq!(tail2.contact_latched(), [false; N_LINKS]);
        assert!((0..N_LINKS)
            .all(|n| tail2.acting(n).is_none() && tail2.link(n).mode() == LinkMode::Position));
    }

    #[test]
    fn a_link_configured_off_stays_off_through_a_contact() {
        let mut cfg = all_position();
        cfg.link[0].mode = LinkMode::Off;
        let mut tail = TailController::new(Box::new(Params::build(&cfg).unwrap()));
        let push = push();
        run(&mut tail, &[push], 1400, u64::MAX);
        assert!(tail.contact_latched()[3]);
        assert!(tail.acting(0).is_none());
        assert_eq!(tail.link(0).mode(), LinkMode::Off);
        assert!(tail.acting(1).is_some() && tail.acting(3).is_some());
    }

    #[test]
    fn a_report_reflex_changes_nothing_and_a_clear_contact_resumes_by_itself() {
        let mut cfg = all_position();
        cfg.contact.reflex = [crate::daemon::config::Reflex::Report; N_LINKS];
        cfg.contact.others = crate::daemon::config::Others::Swim;
        let mut tail = TailController::new(Box::new(Params::build(&cfg).unwrap()));
        let push = push();
        run(&mut tail, &[push], 1400, u64::MAX);
        assert!(tail.contact_latched()[3]);
        assert!((0..N_LINKS).all(|n| tail.acting(n).is_none()));
        let mut cfg = all_position();
        cfg.contact.clear_after_s = 0.5;
        let mut tail = TailController::new(Box::new(Params::build(&cfg).unwrap()));
        run(&mut tail, &[push], 1400, u64::MAX);
        assert!(tail.contact_latched()[3], "latched while the push lasts");
        run(&mut tail, &[], 600, u64::MAX);
        assert_eq!(tail.contact_latched(), [false; N_LINKS]);
        assert!((0..N_LINKS).all(|n| tail.acting(n).is_none()));
    }

    #[test]
    fn a_reload_that_turns_an_acting_link_off_is_obeyed() {
        let cfg = all_position();
        let mut tail = TailController::new(Box::new(Params::build(&cfg).unwrap()));
        run(&mut tail, &[push()], 1400, u64::MAX);
        assert!(tail.acting(3).is_some());
        let mut off = cfg.clone();
        off.link[3].mode = LinkMode::Off;
        let _old = tail.apply(Box::new(Params::build(&off).unwrap()));
        assert!(tail.acting(3).is_none());
        run(&mut tail, &[], 10, u64::MAX);
        assert_eq!(tail.link(3).mode(), LinkMode::Off);
        assert!(tail.acting(0).is_some(), "the others still hold");
    }

    #[test]
    fn a_measured_input_is_a_healthy_cycle_of_the_readings() {
        let meas = Measurement {
            force_n: [1.0, 2.0, 3.0, 4.0],
            position_m: [0.1, 0.2, 0.3, 0.4],
            supply_pa: 8.0e6,
        };
        let i = CycleInput::measured(&meas);
        assert_eq!(i.sensor[2], Some((3.0, 0.3)));
        assert_eq!(i.supply_pa, Some(8.0e6));
        assert_eq!(i.checks, Default::default());
        assert_eq!(i.req, Default::default());
        assert!(!i.neutral && i.gap == 0 && i.valve_active.is_none());
    }
}
