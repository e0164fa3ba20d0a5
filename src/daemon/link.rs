//! One link's controller in the daemon: `off` (neutral), `position` (PID on the
//! travelling-wave swim reference, thesis 1.2), `force` (direct reference) or `spring`
//! (virtual spring `-Ks (x - x0(t))`), each force mode with the `linear` or a sliding
//! controller (thesis ch. 3, 4 and Appendix B), the velocity estimate, and the output gate.
//!
//! Bumpless: a change of `Ks`/`x0` blends the spring reference ([`VirtualSpring::retarget`]);
//! a change of mode, or a link coming back from a fault, restarts the new controller from
//! fresh state and fades its command in from the last one over [`BLEND_S`]. Pure: validated
//! parameters ([`LinkParams`]), separate state ([`LinkState`]), no allocation in `step`.

use super::config::{LinkConfig, SafetyConfig};
use super::gate::{Gate, GateFlags, GateInput};
use super::ident::{IdentConfig, IdentParams, IdentRun};
use crate::contract::IdentStatus;
use crate::contract::LinkMode;
use crate::control::arc::{ArcInput, ArcPieces, ArcTuning, RefPreview};
use crate::control::force::{ControllerKind, ForceController, ForceState};
pub use crate::control::inverse::Feedforward;
use crate::control::limits::{LimitState, OutputLimits};
use crate::control::model::Estimates;
use crate::control::model::LinkModel;
use crate::control::observer::LoadEstimate;
use crate::control::pid::{PidParams, PidState};
use crate::control::position::{PositionInput, PositionParams, PositionState};
use crate::control::power::{PowerInput, PowerParams, PowerSample, PowerState};
use crate::control::spring::{RestDrive, RestPoint, SpringParams, VirtualSpring};
use crate::control::swim::SwimWave;
use crate::control::velocity::{VelocityParams, VelocityState};
use crate::control::waveform::ForceWave;
use crate::control::{ForceDiag, ForceInput};
use crate::validate::InvalidParam;

/// Fade-in time of a new mode's command, s.
pub const BLEND_S: f64 = 0.25;

/// A link's validated, discretised controllers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkParams {
    /// Mode.
    pub mode: LinkMode,
    /// Force controller kind.
    pub kind: ControllerKind,
    /// The force controller for this period.
    pub force: ForceController,
    /// Its initial state.
    pub force_init: ForceState,
    /// Spring target.
    pub spring: SpringParams,
    /// Force mode's reference.
    pub force_wave: ForceWave,
    /// Position offset in position mode, m.
    pub position_offset_m: f64,
    /// Position loop.
    pub pid: PidParams,
    /// Position hold under an identification experiment.
    pub hold: PidParams,
    /// Position mode's loop over the force loop (`position_hz` > 0); `None`: the PID.
    pub position: Option<PositionLoop>,
    /// Velocity estimate.
    pub velocity: VelocityParams,
    /// Joint angle per piston displacement, rad/m.
    pub ka_rad_per_m: f64,
    /// Output gate.
    pub gate: Gate,
    /// Fade-in of a new mode's command, s ([`BLEND_S`] in the daemon; 0: none, as the
    /// thesis's runs start).
    pub fade_in_s: f64,
    /// The identification experiment of `ident` mode.
    pub ident: Option<IdentParams>,
    /// The valve model of the power figures (the link's estimates).
    pub power: PowerParams,
}

/// What an offline study changes in a link's build beyond its configuration: the thesis's
/// runs start their spring from a moving piston, ablate `arc`'s pieces, pass the command
/// through only the saturation (no soft position or tracking limit), start without a fade and
/// may differentiate the position raw. The daemon builds every link with [`Self::DAEMON`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkStudy {
    /// `arc`'s pieces.
    pub arc_pieces: ArcPieces,
    /// The piston's velocity at the start, m/s (slide3's boundary layer starts there).
    pub initial_velocity_m_s: f64,
    /// `Some(limits)`: a gate of only these limits in place of the configured one.
    pub open_gate: Option<OutputLimits>,
    /// Fade-in of a new mode's command, s.
    pub fade_in_s: f64,
    /// `Some`: this velocity estimate in place of the configured cutoff.
    pub velocity: Option<VelocityParams>,
    /// `Some`: these hydraulic estimates in place of the configured (or nominal) ones.
    pub estimates: Option<Estimates>,
}

impl LinkStudy {
    /// The daemon's build: the configuration as it stands.
    pub const DAEMON: Self = Self {
        arc_pieces: ArcPieces::ALL_ON,
        initial_velocity_m_s: 0.0,
        open_gate: None,
        fade_in_s: BLEND_S,
        velocity: None,
        estimates: None,
    };
}

impl LinkParams {
    /// Build from the configuration, the controller's estimates, the position gains and the
    /// link's kinematics, at period `dt`; `study` changes what an offline study changes
    /// ([`LinkStudy::DAEMON`]: nothing).
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        c: &LinkConfig,
        safety: &SafetyConfig,
        est: &Estimates,
        link_model: &LinkModel,
        [pid, hold]: [PidParams; 2],
        ka_rad_per_m: f64,
        dt: f64,
        study: &LinkStudy,
    ) -> Result<Self, InvalidParam> {
        let tune = ArcTuning {
            pieces: study.arc_pieces,
            ..ArcTuning::DESIGN
        };
        let (force, force_init) = ForceController::build_tuned(
            c.controller,
            est,
            link_model,
            tune,
            dt,
            c.ks_n_per_m,
            study.initial_velocity_m_s,
        )?;
        pid.validate().map_err(|e| e.within("position_gains"))?;
        hold.validate().map_err(|e| e.within("hold_gains"))?;
        let spring = spring_params(c)?;
        let position = position_loop(c, est, link_model, dt)?;
        let velocity = study.velocity.unwrap_or(VelocityParams {
            cutoff_hz: Some(c.velocity_cutoff_hz),
        });
        velocity.validate()?;
        let gate = gate_for(c, safety, study.open_gate);
        let ident = ident_params(c, safety)?;
        let power = power_params(est, link_model)?;
        Ok(Self {
            mode: c.mode,
            kind: c.controller,
            force,
            force_init,
            spring,
            force_wave: c.force_wave(),
            position_offset_m: c.position_mm * 1e-3,
            pid,
            hold,
            position,
            velocity,
            ka_rad_per_m,
            gate,
            fade_in_s: study.fade_in_s,
            ident,
            power,
        })
    }

    /// The force controller's initial state for `mode`: the position loop's `arc` in
    /// position mode over the force loop, the configured controller's otherwise.
    fn force_init_for(&self, mode: LinkMode) -> ForceState {
        match (&self.position, mode) {
            (Some(pl), LinkMode::Position) => pl.force_init,
            _ => self.force_init,
        }
    }
}

/// What a spring on the swim wave rides on: link `n`'s swim reference as rod motion (the
/// angle through the linkage, as position mode's reference without its offset); zero for a
/// spring with its own rest point.
fn rest_drive(p: &LinkParams, swim: &SwimWave, n: usize, dt: f64) -> RestDrive {
    if p.spring.rest != RestPoint::Swim {
        return RestDrive::default();
    }
    let ka = p.ka_rad_per_m;
    let (th0, thd0, thdd0) = swim.angle_ahead(n, 0.0);
    let (th1, _, _) = swim.angle_ahead(n, dt);
    RestDrive {
        x: th0 / ka,
        v: thd0 / ka,
        a: thdd0 / ka,
        x_next: th1 / ka,
    }
}

/// The virtual spring's target from the link's configuration (mm to m), validated.
fn spring_params(c: &LinkConfig) -> Result<SpringParams, InvalidParam> {
    let spring = SpringParams {
        ks_n_per_m: c.ks_n_per_m,
        x0_m: c.x0_mm * 1e-3,
        amp_m: c.x0_amp_mm * 1e-3,
        freq_hz: c.x0_freq_hz,
        rest: c.x0,
    };
    spring.validate()?;
    Ok(spring)
}

/// Position mode's loop over an `arc` force loop when the configuration asks for one
/// (`position_hz` > 0); `None`: position mode runs the PID.
fn position_loop(
    c: &LinkConfig,
    est: &Estimates,
    link_model: &LinkModel,
    dt: f64,
) -> Result<Option<PositionLoop>, InvalidParam> {
    if c.position_hz > 0.0 {
        let ctl = PositionParams::new(link_model.meff_kg, c.position_hz, c.force_limit_n)?;
        let (force, force_init) = ForceController::build_tuned(
            ControllerKind::Arc,
            est,
            link_model,
            ArcTuning::POSITION,
            dt,
            0.0,
            0.0,
        )?;
        Ok(Some(PositionLoop {
            ctl,
            force,
            force_init,
        }))
    } else {
        Ok(None)
    }
}

/// The output gate: the configured limits, or a study's saturation-only `open` limits with
/// neither the soft position limit nor the tracking limit.
fn gate_for(c: &LinkConfig, safety: &SafetyConfig, open: Option<OutputLimits>) -> Gate {
    match open {
        Some(limits) => Gate {
            limits,
            soft_limit_m: f64::INFINITY,
            tracking_limit_n: f64::INFINITY,
        },
        None => Gate {
            limits: OutputLimits {
                u_max: safety.u_max,
                slew_per_s: Some(safety.slew_per_s),
                force_limit_n: Some(c.force_limit_n),
            },
            soft_limit_m: safety.soft_position_limit_mm * 1e-3,
            tracking_limit_n: safety.tracking_limit_n,
        },
    }
}

/// The configured identification experiment within the safety limits, if there is one.
fn ident_params(
    c: &LinkConfig,
    safety: &SafetyConfig,
) -> Result<Option<IdentParams>, InvalidParam> {
    c.ident
        .map(|i| IdentParams::new(i, safety.u_max, safety.soft_position_limit_mm))
        .transpose()
        .map_err(|e| e.within("ident"))
}

/// The valve model of the power figures from the link's estimates, validated.
fn power_params(est: &Estimates, link_model: &LinkModel) -> Result<PowerParams, InvalidParam> {
    let power = PowerParams {
        area_m2: est.area_m2,
        kt: est.kt,
        dead_zone: link_model.dead_zone,
    };
    power.validate().map_err(|e| e.within("estimates"))?;
    Ok(power)
}

/// Position mode as a loop over `arc` ([`crate::control::position`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionLoop {
    /// The position loop.
    pub ctl: PositionParams,
    /// The force loop under it (always `arc`).
    pub force: ForceController,
    /// Its initial state.
    pub force_init: ForceState,
}

/// A link's controller state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkState {
    /// The mode it runs (after an experiment: its `then`).
    mode: LinkMode,
    /// The mode and experiment the parameters say (what a retune compares against).
    configured: (LinkMode, Option<IdentConfig>),
    ident: IdentRun,
    kind: ControllerKind,
    /// Position mode runs over the force loop.
    over_force: bool,
    force: ForceState,
    spring: VirtualSpring,
    pid: PidState,
    /// Position loop over the force loop.
    position: PositionState,
    vel: VelocityState,
    gate: LimitState,
    /// Driving last cycle (allowed and not off).
    active: bool,
    blend: f64,
    u_from: f64,
    last_meas: (f64, f64),
    power: PowerState,
}

/// One cycle's input to a link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkInput {
    /// Time since start, s.
    pub t: f64,
    /// This cycle's (force N, position m), or `None` when its frame failed (the last good
    /// one is held; the fault logic decides for how long).
    pub meas: Option<(f64, f64)>,
    /// The fault logic lets it drive.
    pub allowed: bool,
    /// Supply pressure, Pa (last good reading; 0 when none yet).
    pub supply_pa: f64,
    /// The force the neighbours' accelerations put on this link's load, N (0 without the
    /// coupling feedforward).
    pub f_couple: f64,
    /// The whole-chain observer's estimate of this link's load (with the coupling
    /// feedforward; [`crate::control::coupling`]): `arc` takes it in the spring and force modes.
    pub load: Option<LoadEstimate>,
    /// Periods skipped before this cycle (an overrun; 0 on time). The estimators and the
    /// position loop's derivative and integral run on the real elapsed time; the references,
    /// the fade-in and the gate advance by one period (continuous, the slew limit per cycle).
    pub gap: u32,
    /// Position mode's inverse-dynamics force (with [`LinkParams::position`]).
    pub ff: Feedforward,
}

/// One cycle's result for a link.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkOut {
    /// Gated valve command.
    pub u: f64,
    /// Reference force (force and spring modes), N; position reference (position mode), m.
    pub reference: f64,
    /// Estimated velocity, m/s.
    pub v_est: f64,
    /// Force controller diagnostics.
    pub diag: ForceDiag,
    /// What the gate did.
    pub flags: GateFlags,
    /// Measured force and position used, N and m.
    pub meas: (f64, f64),
    /// The coupling force fed forward, N.
    pub f_couple: f64,
    /// A non-finite number came up (reading, estimate, reference or command): the command is
    /// neutral and the link restarts from fresh state when it drives again.
    pub non_finite: bool,
    /// Power and energy.
    pub power: PowerSample,
}

impl LinkOut {
    fn finite(&self) -> bool {
        let a = self.diag.arc.unwrap_or_default();
        [
            self.u,
            self.reference,
            self.v_est,
            self.meas.0,
            self.meas.1,
            self.f_couple,
            self.diag.s,
            self.diag.u_hat,
            a.v,
            a.acc,
            a.dist_n_s,
            a.rho[0],
            a.rho[1],
            a.u_ff,
            a.u_fb,
            a.f_hat,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

impl LinkState {
    /// State for `p`, at rest.
    pub fn new(p: &LinkParams) -> Self {
        Self {
            mode: p.mode,
            configured: (p.mode, p.ident.map(|i| i.cfg)),
            ident: if p.mode == LinkMode::Ident {
                IdentRun::armed(0)
            } else {
                IdentRun::default()
            },
            kind: p.kind,
            over_force: p.position.is_some(),
            force: p.force_init_for(p.mode),
            spring: VirtualSpring::new(p.spring, BLEND_S),
            pid: PidState::default(),
            position: PositionState::default(),
            vel: VelocityState::default(),
            gate: LimitState::default(),
            active: false,
            blend: 1.0,
            u_from: 0.0,
            last_meas: (0.0, 0.0),
            power: PowerState::default(),
        }
    }

    /// The last (force N, position m) it used.
    pub fn last_meas(&self) -> (f64, f64) {
        self.last_meas
    }

    /// The mode it runs.
    pub fn mode(&self) -> LinkMode {
        self.mode
    }

    /// The identification experiment (the last one, when none runs).
    pub fn ident(&self) -> &IdentRun {
        &self.ident
    }

    /// Take new parameters (a reloaded config or a supervisor command) at a cycle boundary,
    /// bumplessly. `generation` is theirs; returns whether they start an experiment.
    ///
    /// An experiment starts when the parameters newly ask for one (`ident` mode, or another
    /// experiment than the one they asked for before); parameters that still ask for the same
    /// experiment leave it running, or, once it is over, leave the link in its `then` mode.
    pub fn retune(&mut self, p: &LinkParams, generation: u64) -> bool {
        self.spring.retarget(p.spring);
        let asked = (p.mode, p.ident.map(|i| i.cfg));
        let new_ask = asked.0 != self.configured.0
            || (asked.0 == LinkMode::Ident && asked.1 != self.configured.1);
        self.configured = asked;
        if new_ask && p.mode == LinkMode::Ident {
            self.ident.abort(IdentStatus::AbortedOperator);
            self.ident = IdentRun::armed(generation);
            self.mode = LinkMode::Ident;
            self.kind = p.kind;
            self.over_force = p.position.is_some();
            self.restart(p);
            return true;
        }
        if new_ask && self.mode == LinkMode::Ident {
            self.ident.abort(IdentStatus::AbortedOperator);
        }
        let target = if p.mode == LinkMode::Ident {
            self.mode
        } else {
            p.mode
        };
        let over_force = p.position.is_some();
        if target != self.mode || p.kind != self.kind || over_force != self.over_force {
            self.mode = target;
            self.kind = p.kind;
            self.over_force = over_force;
            self.restart(p);
        }
        false
    }

    /// The experiment ended: run its `then` mode, fading in from the last command.
    fn end_experiment(&mut self, p: &LinkParams, why: IdentStatus) {
        self.ident.abort(why);
        self.mode = p.ident.map_or(LinkMode::Off, |i| i.cfg.then);
        self.restart(p);
    }

    fn restart(&mut self, p: &LinkParams) {
        self.force = p.force_init_for(self.mode);
        self.pid = PidState::default();
        self.position = PositionState::default();
        self.u_from = self.gate.last_u;
        self.blend = 0.0;
    }

    /// Position mode over the force loop: the position loop's force reference, tracked by
    /// `arc`.
    #[allow(clippy::too_many_arguments)]
    fn position_over_force(
        &mut self,
        pl: &PositionLoop,
        p: &LinkParams,
        swim: &SwimWave,
        n: usize,
        mut arc: ArcInput,
        v: f64,
        ff: Feedforward,
        (dt, elapsed): (f64, f64),
    ) -> (f64, ForceDiag) {
        let (ka, x_off) = (p.ka_rad_per_m, p.position_offset_m);
        let (th0, thd0, thdd0) = swim.angle_ahead(n, 0.0);
        let (th1, thd1, _) = swim.angle_ahead(n, dt);
        let inp = PositionInput {
            now: (x_off + th0 / ka, thd0 / ka, thdd0 / ka),
            next: (x_off + th1 / ka, thd1 / ka),
            x: arc.x_meas,
            v,
            phase: swim.argument(n),
            wave_size: swim.size(),
            wave_steady: swim.steady(),
            ff,
            elapsed,
            dt,
        };
        arc.reference = pl.ctl.step(&mut self.position, &inp);
        arc.planned_speed_m_s = Some(swim.rate_amplitude(n) / ka.abs());
        let r = &arc.reference;
        let force = ForceInput {
            f_ref: -r.k * arc.x_meas + r.c,
            f_ref_dot: (r.c_next - r.c) / dt - r.k * v,
            f_meas: arc.f_meas,
            v,
            arc,
        };
        pl.force.step(&mut self.force, &force, dt)
    }

    /// One cycle of link `n` (0-based): the velocity estimate, the mode's command, the fade
    /// from the last command, the output gate.
    pub fn step(
        &mut self,
        p: &LinkParams,
        swim: &SwimWave,
        n: usize,
        inp: LinkInput,
        dt: f64,
    ) -> LinkOut {
        // the real time since the last cycle, s
        let elapsed = dt * f64::from(inp.gap.min(crate::control::observer::MAX_COAST) + 1);
        let (f, x) = inp.meas.unwrap_or(self.last_meas);
        self.last_meas = (f, x);
        let drive = self.admit(p, inp.allowed);
        let v = p.velocity.step(&mut self.vel, x, elapsed);
        let mut out = LinkOut {
            v_est: v,
            meas: (f, x),
            f_couple: inp.f_couple,
            ..LinkOut::default()
        };
        let (u_raw, f_ref) = self.command(p, swim, n, &inp, v, (dt, elapsed), &mut out);
        let g = GateInput {
            u: self.fade(p, u_raw, drive, dt),
            f_meas: f,
            x,
            f_ref,
            allowed: drive,
        };
        let (u, flags) = p.gate.apply(&mut self.gate, g, dt);
        out.u = u;
        out.flags = flags;
        if !out.finite() {
            out.non_finite = true;
            out.u = 0.0;
            // every estimator and controller from fresh state, the command from neutral
            self.gate = LimitState::default();
            self.vel = VelocityState::default();
            self.restart(p);
            self.u_from = 0.0;
            self.active = false;
        }
        out.power = self.power(p, swim, n, &out, (inp.t, inp.supply_pa, elapsed));
        out
    }

    /// Whether the link drives this cycle: a started experiment ends when the link may not
    /// drive (one not yet started, a configuration's before the inputs are healthy, waits); a
    /// link that starts driving starts its estimators and controller afresh.
    fn admit(&mut self, p: &LinkParams, allowed: bool) -> bool {
        let started = self.ident.hold_m.is_some();
        if !allowed
            && self.mode == LinkMode::Ident
            && self.ident.status == IdentStatus::Running
            && started
        {
            self.end_experiment(p, IdentStatus::AbortedFault);
        }
        let drive = allowed && self.mode != LinkMode::Off;
        if drive && !self.active {
            self.vel = VelocityState::default();
            self.restart(p);
            self.u_from = 0.0;
        }
        self.active = drive;
        drive
    }

    /// The mode's command before the gate, and the force reference the gate checks tracking
    /// against (force modes); the reference and the force controller's diagnostics go to
    /// `out`.
    #[allow(clippy::too_many_arguments)]
    fn command(
        &mut self,
        p: &LinkParams,
        swim: &SwimWave,
        n: usize,
        inp: &LinkInput,
        v: f64,
        (dt, elapsed): (f64, f64),
        out: &mut LinkOut,
    ) -> (f64, Option<f64>) {
        let (f, x) = out.meas;
        // what arc reads this cycle, its reference set by the mode
        let arc_in = ArcInput {
            reference: RefPreview::default(),
            f_meas: f,
            x_meas: x,
            ps_pa: inp.supply_pa,
            u_applied: self.gate.last_u,
            f_couple_n: inp.f_couple,
            load: None,
            gap: inp.gap,
            planned_speed_m_s: None,
        };
        match self.mode {
            LinkMode::Off => (0.0, None),
            LinkMode::Position => {
                let u = self.position_command(p, swim, n, inp, arc_in, v, (dt, elapsed), out);
                (u, None)
            }
            LinkMode::Ident => (self.ident_command(p, (x, v), (dt, elapsed), out), None),
            LinkMode::Force | LinkMode::Spring => {
                let drive = rest_drive(p, swim, n, dt);
                let (u, r) = self.force_command(p, inp, arc_in, (v, drive), dt, out);
                (u, Some(r))
            }
        }
    }

    /// Position mode's command on the swim wave's position reference: the PID, or the
    /// position loop over `arc`; the reference and `arc`'s diagnostics go to `out`.
    #[allow(clippy::too_many_arguments)]
    fn position_command(
        &mut self,
        p: &LinkParams,
        swim: &SwimWave,
        n: usize,
        inp: &LinkInput,
        arc_in: ArcInput,
        v: f64,
        (dt, elapsed): (f64, f64),
        out: &mut LinkOut,
    ) -> f64 {
        let x = out.meas.1;
        let (th, thd) = swim.angle(n);
        let x_ref = p.position_offset_m + th / p.ka_rad_per_m;
        out.reference = x_ref;
        match &p.position {
            None => p
                .pid
                .step(&mut self.pid, x_ref, thd / p.ka_rad_per_m, x, elapsed),
            Some(pl) => {
                let (u, diag) =
                    self.position_over_force(pl, p, swim, n, arc_in, v, inp.ff, (dt, elapsed));
                out.diag = diag;
                u
            }
        }
    }

    /// Ident mode's command: the experiment's excitation on the position hold, ending the
    /// experiment when it says so; the hold position goes to `out`.
    fn ident_command(
        &mut self,
        p: &LinkParams,
        (x, v): (f64, f64),
        (dt, elapsed): (f64, f64),
        out: &mut LinkOut,
    ) -> f64 {
        match &p.ident {
            Some(ip) => {
                let st = self.ident.step(ip, x, v, dt);
                out.reference = st.hold_m;
                let u = p.hold.step(&mut self.pid, st.hold_m, 0.0, x, elapsed) + st.excitation;
                if let Some(why) = st.ended {
                    self.end_experiment(p, why);
                }
                u
            }
            // validated: ident mode has its experiment
            None => 0.0,
        }
    }

    /// The force and spring modes' command and force reference: the spring's or the force
    /// wave's reference, tracked by the force controller; its diagnostics go to `out`.
    fn force_command(
        &mut self,
        p: &LinkParams,
        inp: &LinkInput,
        arc_in: ArcInput,
        (v, drive): (f64, RestDrive),
        dt: f64,
        out: &mut LinkOut,
    ) -> (f64, f64) {
        let (f, x) = out.meas;
        let (preview, (r, rd)) = if self.mode == LinkMode::Spring {
            (
                self.spring.preview(dt, &drive),
                self.spring.step(x, v, dt, &drive),
            )
        } else {
            (p.force_wave.preview(inp.t, dt), p.force_wave.value(inp.t))
        };
        let force = ForceInput {
            f_ref: r,
            f_ref_dot: rd,
            f_meas: f,
            v,
            arc: ArcInput {
                reference: preview,
                load: inp.load,
                ..arc_in
            },
        };
        let (u, diag) = p.force.step(&mut self.force, &force, dt);
        out.reference = r;
        out.diag = diag;
        (u, r)
    }

    /// The command faded in from the last one over the fade-in time after a change of mode
    /// (or a start), while the link drives.
    fn fade(&mut self, p: &LinkParams, u_raw: f64, drive: bool, dt: f64) -> f64 {
        if self.blend < 1.0 && drive {
            self.blend = if p.fade_in_s > 0.0 {
                (self.blend + dt / p.fade_in_s).min(1.0)
            } else {
                1.0
            };
            let a = self.blend;
            (1.0 - a) * self.u_from + a * u_raw
        } else {
            u_raw
        }
    }

    /// This cycle's power figures: the force measured, the velocity of `arc`'s observer where
    /// it runs (the filtered derivative elsewhere), the command sent, the reference's phase.
    fn power(
        &mut self,
        p: &LinkParams,
        swim: &SwimWave,
        n: usize,
        out: &LinkOut,
        (t, supply_pa, elapsed): (f64, f64, f64),
    ) -> PowerSample {
        let (arc_runs, phase) = match self.mode {
            LinkMode::Spring => (
                p.kind == ControllerKind::Arc,
                match p.spring.rest {
                    RestPoint::Swim => swim.phase(n),
                    RestPoint::Own => self.spring.phase(),
                },
            ),
            LinkMode::Force => (p.kind == ControllerKind::Arc, p.force_wave.phase(t)),
            LinkMode::Position => (self.over_force, swim.phase(n)),
            LinkMode::Off | LinkMode::Ident => (false, None),
        };
        let v = if arc_runs && !out.non_finite {
            out.diag.arc.map_or(out.v_est, |a| a.v)
        } else {
            out.v_est
        };
        let inp = PowerInput {
            force_n: out.meas.0,
            v_m_s: v,
            u: out.u,
            supply_pa,
            phase,
            dt: elapsed,
        };
        self.power.step(&p.power, &inp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::config::Config;
    use crate::daemon::cycle::Params;

    fn input(meas: Option<(f64, f64)>) -> LinkInput {
        LinkInput {
            t: 0.0,
            meas,
            allowed: true,
            supply_pa: 8.0e6,
            f_couple: 0.0,
            load: None,
            gap: 0,
            ff: Feedforward::default(),
        }
    }

    #[test]
    fn a_non_finite_number_neutralises_the_command_and_the_link_restarts_clean() {
        let text = include_str!("../../systemd/finforced.toml");
        let p = Params::build(&Config::from_toml(text, "t.toml").unwrap()).unwrap();
        let swim = SwimWave::new(p.swim, BLEND_S);
        // link 3 (spring, arc) and link 1 (position, PID)
        for n in [2, 0] {
            let lp = &p.links[n];
            let mut st = LinkState::new(lp);
            for _ in 0..200 {
                let o = st.step(lp, &swim, n, input(Some((10.0, 1e-3))), p.dt);
                assert!(!o.non_finite);
            }
            for bad in [f64::NAN, f64::INFINITY] {
                let o = st.step(lp, &swim, n, input(Some((bad, 1e-3))), p.dt);
                assert!(o.non_finite && o.u == 0.0, "link {}: {bad}", n + 1);
                let o = st.step(lp, &swim, n, input(Some((1e-3, bad))), p.dt);
                assert!(o.non_finite && o.u == 0.0, "link {}: {bad}", n + 1);
            }
            // good readings again: finite from the first cycle, fading in from neutral
            let o = st.step(lp, &swim, n, input(Some((10.0, 1e-3))), p.dt);
            assert!(!o.non_finite && o.u.abs() < 0.05, "link {}: {}", n + 1, o.u);
            for _ in 0..100 {
                assert!(
                    !st.step(lp, &swim, n, input(Some((10.0, 1e-3))), p.dt)
                        .non_finite
                );
            }
        }
    }
}
