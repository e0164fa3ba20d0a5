//! `arc`: adaptive robust force control of one link (docs/design/control.md, in
//! the sense of Yao's adaptive robust control): a steady-state Kalman velocity observer, recursive
//! least squares on the hydraulic gains with projection, a force disturbance observer, a
//! one-sample reference preview with a smooth dead-zone inverse and friction feedforward, and
//! pole placement through a second-order spool model.
//!
//! Force model (the design note's): `dF/dt = th1 ue sqrt(Ps - sgn(ue) F/A) - th2 v + dF`,
//! `th1 = rho1 A Kt / Bp`, `th2 = rho2 A^2 / Bp`, `Bp = Vt / (4 Be)`; `rho1`, `rho2` adapted.
//! `F` is the load cell's: the pressure's force less the seals' friction, Coulomb (adapted)
//! and viscous (`b v`, from the model), whose rate `arc` adds back where it uses the model.
//!
//! Every gain (observer Riccati solution, spool discretisation, Ackermann placement) is computed
//! in [`ArcParams::new`]; [`ArcParams::step`] is a few hundred flops on fixed-size state: no
//! allocation, no I/O, no clock. Forces in N, positions in m, the spool in units of full stroke.

use nalgebra::{Matrix2, Matrix3, SMatrix, Vector2, Vector3};

use super::linalg::expm;
use super::observer::{LoadEstimate, ObserverParams, ObserverState, MAX_COAST};
use serde::{Deserialize, Serialize};

use super::model::{Estimates, LinkModel};
use crate::validate::{positive, InvalidParam};

/// Points inside one sample at which the modelled spool is evaluated for the mean opening.
const NSUB: usize = 4;

/// The dead-zone inverse's ramp half-width, in standard deviations of the observer velocity's
/// error expressed as valve opening ([`ArcParams::new`]).
const DZ_RAMP_SIGMAS: f64 = 3.0;
/// The widest ramp, as a share of the overlap (the design note's "about half of dz").
const DZ_RAMP_MAX: f64 = 0.5;

/// The force disturbance observer's form (step 3 of the design note).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DobTuning {
    /// The design note's: a double pole at `hz` on the force and its disturbance rate, the
    /// force state the model's prediction corrected by part of the load cell's residual.
    DoublePole {
        /// Bandwidth, Hz.
        hz: f64,
    },
    /// The force state is the load cell's reading; the disturbance rate follows the
    /// one-sample residual of the model with a pole at `rate_hz`.
    Measured {
        /// The disturbance rate's bandwidth, Hz.
        rate_hz: f64,
    },
}

impl DobTuning {
    /// The gains `(l1, l2)` on the residual at period `dt`: the force's and its rate's, 1/s.
    fn gains(self, dt: f64) -> (f64, f64) {
        match self {
            Self::DoublePole { hz } => {
                let p = (-std::f64::consts::TAU * hz * dt).exp();
                (1.0 - p * p, (1.0 - p) * (1.0 - p) / dt)
            }
            Self::Measured { rate_hz } => (
                1.0,
                (1.0 - (-std::f64::consts::TAU * rate_hz * dt).exp()) / dt,
            ),
        }
    }
}

/// The design's tuning, in Hz and physical units (never per-sample numbers: the gains follow
/// the period).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcTuning {
    /// Closed-loop poles of the force error and the spool, Hz.
    pub poles_hz: [f64; 3],
    /// How the force disturbance observer weighs the load cell against the model.
    pub observer: DobTuning,
    /// Random-walk intensity of the Kalman observer's load force, N^2/s.
    pub kalman_qd: f64,
    /// Random-walk intensity of each link's load force in the whole-chain observer
    /// ([`super::chain_observer`], with the coupling feedforward), N^2/s: a tenth of the
    /// per-link observer's, whose load force also had to absorb the coupling the chain models.
    pub chain_qd: f64,
    /// RLS forgetting factor per sample at 400 Hz (scaled to the period).
    pub forgetting_400hz: f64,
    /// Low-pass of the adaptation's signals, Hz.
    pub adapt_lp_hz: f64,
    /// Projection bounds of both adapted factors.
    pub rho_range: (f64, f64),
    /// The least squares' starting covariance of each factor (its variance; the factors start
    /// at 1). It sets the first update's step: 100 lets that step move them by about ten, then
    /// every update bounds the covariance by `rho_trace_rel`.
    pub rho_var0: f64,
    /// The covariance's largest trace, per square of the larger factor: the bound is relative,
    /// so the update is as quick for estimates 100 times off as for estimates 2 times off.
    pub rho_trace_rel: f64,
    /// Normalised-LMS step of the friction adaptation.
    pub friction_mu: f64,
    /// Largest command change per sample.
    pub rate_limit: f64,
    /// Which pieces run (all in the design; the ablation switches them off one at a time).
    pub pieces: ArcPieces,
}

/// The design's pieces, each switchable for the ablation (`finsim run --arc-without`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArcPieces {
    /// The one-sample reference preview (off: the backward difference of the reference).
    pub preview: bool,
    /// Least-squares adaptation of rho1, rho2 (off: both held at 1).
    pub adaptation: bool,
    /// The force disturbance observer (off: the load-cell reading, no disturbance rate).
    pub disturbance_observer: bool,
    /// The Kalman load observer's velocity (off: the differentiated position).
    pub kalman_velocity: bool,
    /// The smooth dead-zone inverse (off: the effective opening commanded as it is).
    pub dead_zone_inverse: bool,
    /// Friction feedforward, the seals' Coulomb (adapted) and viscous drag (off: none).
    pub friction: bool,
}

impl ArcPieces {
    /// Every piece on.
    pub const ALL_ON: Self = Self {
        preview: true,
        adaptation: true,
        disturbance_observer: true,
        kalman_velocity: true,
        dead_zone_inverse: true,
        friction: true,
    };

    /// The names, as `--arc-without` takes them.
    pub const NAMES: [&'static str; 6] = [
        "preview",
        "adaptation",
        "disturbance-observer",
        "kalman-velocity",
        "dead-zone-inverse",
        "friction",
    ];

    /// These pieces with the one named `name` switched off; `None` for an unknown name.
    pub fn without(mut self, name: &str) -> Option<Self> {
        let flag = match name {
            "preview" => &mut self.preview,
            "adaptation" => &mut self.adaptation,
            "disturbance-observer" => &mut self.disturbance_observer,
            "kalman-velocity" => &mut self.kalman_velocity,
            "dead-zone-inverse" => &mut self.dead_zone_inverse,
            "friction" => &mut self.friction,
            _ => return None,
        };
        *flag = false;
        Some(self)
    }
}

impl Default for ArcPieces {
    fn default() -> Self {
        Self::ALL_ON
    }
}

impl ArcTuning {
    /// The design note's values for the hard case (second-order spool with friction), but for
    /// the adaptation's range and covariance and the disturbance observer. The note's `0.3..4`,
    /// `P0 = I` and `trace(P) <= 4` cannot follow Appendix B's estimates (a volume 127 times
    /// the vehicle's: both factors near 120), so the range reaches 200, the start trusts the
    /// estimates to an order of magnitude (variance 100) and the trace bound scales with the
    /// factors; the range starts at 0.1, as estimates three times too stiff need factors near
    /// 0.3 (the corner Be +50 %, Kt +30 %, A +15 %, Vt -30 % sat on 0.3). The force state is the
    /// load cell's reading, the disturbance rate a 3 Hz pole (the note's double pole at 30 Hz
    /// filters the reading through the model, and cost the springs a tenth of a percent:
    /// docs/control.md, the disturbance observer).
    pub const DESIGN: Self = Self {
        poles_hz: [30.0, 80.0, 150.0],
        observer: DobTuning::Measured { rate_hz: 3.0 },
        kalman_qd: 10000.0,
        chain_qd: 1000.0,
        forgetting_400hz: 0.9995,
        adapt_lp_hz: 10.0,
        rho_range: (0.1, 200.0),
        rho_var0: 100.0,
        rho_trace_rel: 4.0,
        friction_mu: 0.05,
        rate_limit: 0.25,
        pieces: ArcPieces::ALL_ON,
    };

    /// The force loop under position mode's outer loop: [`Self::DESIGN`] with the design note's
    /// double pole at 30 Hz in the disturbance observer, whose model-filtered force keeps the
    /// position loop's stiffness from working the valve on the load cell's noise (with the
    /// coupling feedforward on beside position links the measured form went unstable:
    /// docs/control.md, the disturbance observer).
    pub const POSITION: Self = Self {
        observer: DobTuning::DoublePole { hz: 30.0 },
        ..Self::DESIGN
    };
}

/// The spool model over one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SpoolZoh {
    phi: Matrix2<f64>,
    gam: Vector2<f64>,
    /// The sample mean of `s`: `mcs s + mcd s' + mcu u`.
    mean: [f64; 3],
    /// `s` at the interior points, as rows `[s, s', u]`.
    sub: [[f64; 3]; NSUB],
}

/// `arc`, validated and discretised for one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcParams {
    t: f64,
    area: f64,
    ps: f64,
    th1n: f64,
    th2n: f64,
    dz: f64,
    /// Half-width of the dead-zone inverse's ramp, fraction of full stroke.
    eps_dz: f64,
    /// Valve opening per m/s of piston speed, `A / (Kt sqrt(Ps))` at the estimates.
    u_per_m_s: f64,
    fc0: f64,
    /// The friction feedforward's velocity scale, m/s: the seal law's widened by the
    /// observer's velocity error ([`friction_scale`]).
    vs: f64,
    /// The seal's viscous friction, N s/m (0 without the friction piece).
    bs: f64,
    tune: ArcTuning,
    obs: ObserverParams,
    spool: SpoolZoh,
    /// Placement gains `[K1n, K2, K3]` on `[e / (g T), s~, s~']`.
    k: [f64; 3],
    /// Ramp feedforward per unit of `sdot`: spool velocity and input lead.
    rv: f64,
    rdl: f64,
    /// Disturbance observer gains.
    l1: f64,
    l2: f64,
    /// RLS forgetting and the adaptation low-pass coefficient.
    lam: f64,
    lp: f64,
    /// Below this regressor size (N, low-passed) the sample is noise: no update.
    excitation_n: f64,
}

/// `arc`'s state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArcState {
    started: bool,
    obs: ObserverState,
    fm_prev: f64,
    xm_prev: f64,
    v_prev: f64,
    /// Modelled spool `[s, s']`.
    q: [f64; 2],
    fh: f64,
    dfh: f64,
    fc: f64,
    rho: [f64; 2],
    p: [[f64; 2]; 2],
    /// Low-passed `y`, `r1`, `r2`.
    f: [f64; 3],
    /// Last sample's reference, N (for the ablation without preview).
    fr_prev: f64,
}

/// The reference as an affine function of the piston position, now and one sample ahead:
/// `F_ref = -k x + c` (a spring: `k = Ks`, `c = Ks x0(t)`; force mode: `k = 0`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefPreview {
    /// Stiffness now, N/m.
    pub k: f64,
    /// Offset now, N.
    pub c: f64,
    /// Stiffness one sample ahead, N/m.
    pub k_next: f64,
    /// Offset one sample ahead, N.
    pub c_next: f64,
    /// Second time derivative of the offset, N/s^2.
    pub c_ddot: f64,
}

impl RefPreview {
    /// A constant force.
    pub fn constant(f: f64) -> Self {
        Self {
            c: f,
            c_next: f,
            ..Self::default()
        }
    }
}

/// One sample's input to `arc`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArcInput {
    /// The reference and its preview.
    pub reference: RefPreview,
    /// Load-cell reading, N.
    pub f_meas: f64,
    /// Position reading, m.
    pub x_meas: f64,
    /// Supply pressure reading, Pa (0: use the estimate).
    pub ps_pa: f64,
    /// The command actually applied over the last sample (after every limit).
    pub u_applied: f64,
    /// The force the neighbours' accelerations put on this link's load over the last sample,
    /// N ([`super::coupling`]; 0 without the coupling feedforward).
    pub f_couple_n: f64,
    /// The whole-chain observer's estimate of this link's load ([`super::chain_observer`],
    /// with the coupling feedforward, in the spring and force modes): when given it replaces
    /// the link's own observer's (which still runs, so that it is warm when this goes).
    pub load: Option<LoadEstimate>,
    /// Periods skipped since the last sample (an overrun; 0 on time): the spool, the load
    /// observer and the force model run through the real elapsed time, with the command held
    /// (the valve held it); the adaptation, the disturbance rate and the friction level hold.
    pub gap: u32,
    /// The amplitude of the piston speed the reference plans, m/s, when its motion is planned
    /// ahead (position mode's swim wave); `None` when the reference follows the rod (a spring)
    /// or is not known ahead. Below the inverse's noise band the dead-zone inverse fades out, to
    /// none at a planned hold (`Some(0.0)`): see `ArcParams::inverse_weight`.
    pub planned_speed_m_s: Option<f64>,
}

/// `arc`'s diagnostics for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ArcDiag {
    /// Observer velocity, m/s.
    pub v: f64,
    /// Observer acceleration, m/s^2.
    pub acc: f64,
    /// Disturbance-observer force rate `dFh`, N/s.
    pub dist_n_s: f64,
    /// Adapted factors on `th1` and `th2`.
    pub rho: [f64; 2],
    /// Adapted Coulomb friction, N.
    pub coulomb_n: f64,
    /// Feedforward part of the command.
    pub u_ff: f64,
    /// Feedback part of the command.
    pub u_fb: f64,
    /// Reference force now, N.
    pub f_ref: f64,
    /// Force estimate, N.
    pub f_hat: f64,
}

fn dz_open(s: f64, dz: f64) -> f64 {
    if s.abs() <= dz {
        0.0
    } else {
        (s - s.signum() * dz) / (1.0 - dz)
    }
}

impl ArcParams {
    /// Design for a link at period `dt`: every gain is computed here.
    pub fn new(
        est: &Estimates,
        model: &LinkModel,
        tune: ArcTuning,
        dt: f64,
    ) -> Result<Self, InvalidParam> {
        est.validate()?;
        model.validate()?;
        positive("dt", dt, 0.1)?;
        let bp = est.beta_prime();
        let wn = std::f64::consts::TAU * model.spool_hz;
        let spool = spool_zoh(wn, model.spool_damping, dt);
        let obs = ObserverParams::new(model, tune.kalman_qd, dt);
        let k = place(&spool, tune.poles_hz, dt);
        let r = ramp_feedforward(&spool, model.spool_hz, dt)?;
        let (l1, l2) = tune.observer.gains(dt);
        let lp = (-std::f64::consts::TAU * tune.adapt_lp_hz * dt).exp();
        let th2n = est.area_m2 * est.area_m2 / bp;
        // the adaptation's excitation threshold, N: the rms position noise a raw position
        // difference would put in the low-passed regressor r2 (the observer's velocity that r2
        // uses carries less, so a still link stays below it and the factors hold)
        let noise = excitation_noise(model, lp, th2n);
        let (u_per_m_s, eps_dz) = dead_zone_ramp(est, model, &obs);
        let out = Self {
            t: dt,
            area: est.area_m2,
            ps: est.ps_pa,
            th1n: est.area_m2 * est.kt / bp,
            th2n,
            dz: model.dead_zone,
            eps_dz,
            u_per_m_s,
            fc0: model.coulomb_n,
            vs: friction_scale(model.coulomb_v_scale_m_s, obs.velocity_sd())
                * spool_widening(model.spool_hz),
            bs: if tune.pieces.friction {
                model.seal_viscous_n_s_per_m
            } else {
                0.0
            },
            tune,
            obs,
            spool,
            k,
            rv: r[0],
            rdl: r[1],
            l1,
            l2,
            lam: tune.forgetting_400hz.powf(400.0 * dt),
            lp,
            excitation_n: 4.0 * noise,
        };
        out.placed()
    }

    /// These gains, when every one the design placed is finite; an error on `dt` otherwise.
    fn placed(self) -> Result<Self, InvalidParam> {
        let finite = self.k.iter().all(|v| v.is_finite())
            && self.obs.is_finite()
            && self.rv.is_finite()
            && self.rdl.is_finite();
        if !finite {
            return Err(InvalidParam::new(
                "dt",
                self.t,
                "a period the design can place",
            ));
        }
        Ok(self)
    }

    /// Fresh state (the first [`ArcParams::step`] initialises it from the readings).
    pub fn init(&self) -> ArcState {
        ArcState::default()
    }

    fn sq(&self, ps: f64, f: f64, dir: f64) -> f64 {
        (ps - dir.signum() * f / self.area).max(0.1 * ps).sqrt()
    }

    /// The modelled mean of `DZ(s) sqrt(Ps - sgn F/A)` over the last sample, and the spool
    /// propagated to now, from the command applied over it.
    fn propagate_spool(&self, st: &mut ArcState, u: f64, ps: f64) -> f64 {
        let [s, sd] = st.q;
        let mut acc = 0.0;
        for row in &self.spool.sub {
            let sj = row[0] * s + row[1] * sd + row[2] * u;
            let o = dz_open(sj, self.dz);
            acc += o * self.sq(ps, st.fh, o);
        }
        let qn = self.spool.phi * Vector2::new(s, sd) + self.spool.gam * u;
        st.q = [qn[0], qn[1]];
        acc / NSUB as f64
    }

    fn rls(&self, st: &mut ArcState, y: f64, r1: f64, r2: f64) {
        let a = self.lp;
        st.f[0] = a * st.f[0] + (1.0 - a) * y;
        st.f[1] = a * st.f[1] + (1.0 - a) * r1;
        st.f[2] = a * st.f[2] + (1.0 - a) * r2;
        let r = Vector2::new(st.f[1], st.f[2]);
        if r.amax() < self.excitation_n {
            // a still link excites nothing: hold the estimate and its covariance
            return;
        }
        let p = Matrix2::new(st.p[0][0], st.p[0][1], st.p[1][0], st.p[1][1]);
        let pr = p * r;
        let den = self.lam + r.dot(&pr);
        let gain = pr / den;
        let err = st.f[0] - (st.rho[0] * r[0] + st.rho[1] * r[1]);
        let (lo, hi) = self.tune.rho_range;
        st.rho[0] = (st.rho[0] + gain[0] * err).clamp(lo, hi);
        st.rho[1] = (st.rho[1] + gain[1] * err).clamp(lo, hi);
        let mut pn = (p - gain * pr.transpose()) / self.lam;
        // bounded relative to the factors: an absolute bound of 4 treats factors near 120 (from
        // Appendix B's estimates) as known to about a percent, and they were still converging
        // at 20 s
        let scale = st.rho[0].abs().max(st.rho[1].abs()).max(1.0);
        let bound = self.tune.rho_trace_rel * scale * scale;
        let tr = pn.trace();
        if tr > bound {
            pn *= bound / tr;
        }
        let sym = 0.5 * (pn[(0, 1)] + pn[(1, 0)]);
        st.p = [[pn[(0, 0)], sym], [sym, pn[(1, 1)]]];
    }

    fn start(&self, st: &mut ArcState, inp: &ArcInput) {
        *st = ArcState {
            started: true,
            obs: ObserverState::default(),
            fm_prev: inp.f_meas,
            xm_prev: inp.x_meas,
            v_prev: 0.0,
            q: [inp.u_applied, 0.0],
            fh: inp.f_meas,
            dfh: 0.0,
            fc: if self.tune.pieces.friction {
                self.fc0
            } else {
                0.0
            },
            rho: [1.0, 1.0],
            p: [[self.tune.rho_var0, 0.0], [0.0, self.tune.rho_var0]],
            f: [0.0; 3],
            fr_prev: f64::NAN,
        };
    }

    /// One sample: the command (saturated at +-1 and rate limited) and its diagnostics.
    pub fn step(&self, st: &mut ArcState, inp: &ArcInput) -> (f64, ArcDiag) {
        let ps = if inp.ps_pa > 0.0 { inp.ps_pa } else { self.ps };
        let (fm, xm) = (inp.f_meas, inp.x_meas);
        let est = if !st.started {
            self.start(st, inp);
            let own = self.obs.step(&mut st.obs, fm, xm, inp.f_couple_n, 0);
            inp.load.unwrap_or(own)
        } else {
            self.update(st, inp, ps)
        };
        let (u, diag) = self.command(st, inp, ps, est);
        st.fr_prev = diag.f_ref;
        (u, diag)
    }

    /// Steps 6, 1, 2 and 3 of a sample after the first: the spool model, the load observer,
    /// the adaptation, the force disturbance observer and the friction level, over the time
    /// since the last sample; returns the load estimate the command uses.
    #[inline]
    fn update(&self, st: &mut ArcState, inp: &ArcInput, ps: f64) -> LoadEstimate {
        let t = self.t;
        let on = self.tune.pieces;
        let (fm, xm) = (inp.f_meas, inp.x_meas);
        let gap = inp.gap.min(MAX_COAST);
        let on_time = gap == 0;
        // the real elapsed time, s
        let te = t * f64::from(gap + 1);
        // 6 (for the time just past): the spool model under the command applied
        let phibar = (0..=gap)
            .map(|_| self.propagate_spool(st, inp.u_applied, ps))
            .sum::<f64>()
            / f64::from(gap + 1);
        let est = self.load_estimate(st, inp, gap, te);
        let v = est.v;
        let vs = self.vs;
        let dtq = (v / vs).tanh() - (st.v_prev / vs).tanh();
        // the seals' friction change over the sample, Coulomb and viscous: the load cell
        // sees the pressure's force less both
        let dff = st.fc * dtq + self.bs * (v - st.v_prev);
        // the observer's mean velocity over the sample: the piston's flow in the adaptation
        // and the disturbance observer alike
        let vbar = 0.5 * (st.v_prev + v);
        // 2: adaptation on the model integrated over the sample. The piston term is the
        // observer's, not the raw position difference: on a stiff link (th2 = 4 MN/m on
        // link 1) the DVRT's 5 um makes that difference tens of newtons of noise, which the
        // loop feeds back into the flow regressor, and the factors settled at 0.4 of the truth
        if on.adaptation && on_time {
            let y = fm - st.fm_prev + dff;
            let r1 = t * phibar * self.th1n;
            let r2 = -t * vbar * self.th2n;
            self.rls(st, y, r1, r2);
        }
        // 3: force disturbance observer, and the friction level
        let (th1, th2) = (st.rho[0] * self.th1n, st.rho[1] * self.th2n);
        let fpred = st.fh + te * (th1 * phibar - th2 * vbar + st.dfh) - dff;
        self.correct(st, fm, fpred, dtq, on_time);
        st.fm_prev = fm;
        st.xm_prev = xm;
        st.v_prev = v;
        est
    }

    /// Step 1: the load observer, input the mean measured force over the sample; the
    /// whole-chain observer's estimate in its place when given, the differentiated position
    /// over the elapsed time `te` without the Kalman velocity.
    #[inline]
    fn load_estimate(&self, st: &mut ArcState, inp: &ArcInput, gap: u32, te: f64) -> LoadEstimate {
        let (fm, xm) = (inp.f_meas, inp.x_meas);
        let mut est = self.obs.step(&mut st.obs, fm, xm, inp.f_couple_n, gap);
        if let Some(load) = inp.load {
            est = load;
        }
        if !self.tune.pieces.kalman_velocity {
            let v = (xm - st.xm_prev) / te;
            est = LoadEstimate {
                x: xm,
                v,
                d: 0.0,
                acc: (v - st.v_prev) / te,
            };
        }
        est
    }

    /// Step 3's correction on the load cell's residual against the predicted force `fpred`:
    /// the disturbance observer's force and rate (the rate on time only), then the Coulomb
    /// friction level along the friction change `dtq` (on time only).
    #[inline]
    fn correct(&self, st: &mut ArcState, fm: f64, fpred: f64, dtq: f64, on_time: bool) {
        let on = self.tune.pieces;
        let eps = fm - fpred;
        if on.disturbance_observer {
            st.fh = fpred + self.l1 * eps;
            if on_time {
                st.dfh += self.l2 * eps;
            }
        } else {
            st.fh = fm;
        }
        if on.friction && on_time {
            let mu = self.tune.friction_mu;
            st.fc = (st.fc - mu * eps * dtq / (0.05 + dtq * dtq)).clamp(0.0, 3.0 * self.fc0);
        }
    }

    /// How much of the dead-zone inverse a reference that plans `planned` piston speed
    /// (amplitude, m/s) gets, 0..=1. Without a plan (a spring follows the rod's own motion), or
    /// once the planned opening `A v / (Kt sqrt(Ps))` reaches the inverse's noise band, all of
    /// it: the flow really sweeps through zero and must cross the overlap at once. Below that
    /// it fades out linearly to none at a planned hold, where the overlap's hydraulic lock holds
    /// the rod: with the inverse, a held link's small corrections worked the valve at the
    /// overlap's edges and the force spikes reached the neighbours through the chain
    /// (docs/control.md, the position section).
    fn inverse_weight(&self, planned: Option<f64>) -> f64 {
        match planned {
            Some(speed) if self.eps_dz > 0.0 => {
                (self.u_per_m_s * speed.abs() / self.eps_dz).min(1.0)
            }
            _ => 1.0,
        }
    }

    /// The reference force now and one sample ahead at the estimated motion: the preview's,
    /// or without the preview the last sample's rate continued.
    #[inline]
    fn reference_now_next(&self, st: &ArcState, r: &RefPreview, est: LoadEstimate) -> (f64, f64) {
        let t = self.t;
        let LoadEstimate { x, v, acc, .. } = est;
        let fr = -r.k * x + r.c;
        let frn = if self.tune.pieces.preview || !st.fr_prev.is_finite() {
            -r.k_next * (x + v * t + 0.5 * acc * t * t) + r.c_next
        } else {
            // without the preview: the reference keeps its last sample's rate
            2.0 * fr - st.fr_prev
        };
        (fr, frn)
    }

    /// The smooth dead-zone inverse of the effective opening `ueff`: the overlap it inverts
    /// (0 without the piece), the spool position it asks and its slope, the ramp weighed by
    /// the planned speed ([`Self::inverse_weight`]).
    #[inline]
    fn dead_zone_inverse(&self, ueff: f64, planned: Option<f64>) -> (f64, f64, f64) {
        let (dz, e_dz) = if self.tune.pieces.dead_zone_inverse {
            (self.dz, self.eps_dz)
        } else {
            (0.0, 0.0)
        };
        let w = self.inverse_weight(planned);
        let inner = e_dz > 0.0 && (ueff / e_dz).abs() < 1.0;
        let spff = (1.0 - dz) * ueff
            + if e_dz > 0.0 {
                w * dz * (ueff / e_dz).clamp(-1.0, 1.0)
            } else {
                0.0
            };
        let slope = (1.0 - dz) + if inner { w * dz / e_dz } else { 0.0 };
        (dz, spff, slope)
    }

    /// Steps 4 and 5: preview feedforward, dead-zone inverse, placement through the spool.
    fn command(&self, st: &ArcState, inp: &ArcInput, ps: f64, est: LoadEstimate) -> (f64, ArcDiag) {
        let t = self.t;
        let LoadEstimate { v, acc, .. } = est;
        let (th1, th2) = (st.rho[0] * self.th1n, st.rho[1] * self.th2n);
        let r = &inp.reference;
        let (fr, frn) = self.reference_now_next(st, r, est);
        let vs = self.vs;
        let vc = v + acc * t;
        let vn = vc + acc * t;
        let wff = (frn - fr) / t + th2 * (v + 0.5 * acc * t) - st.dfh
            + st.fc * ((vn / vs).tanh() - (vc / vs).tanh()) / t
            + self.bs * acc;
        let sq = self.sq(ps, st.fh, wff);
        let ueff = wff / (th1 * sq);
        let (dz, spff, slope) = self.dead_zone_inverse(ueff, inp.planned_speed_m_s);
        let fr_ddot = -r.k * acc + r.c_ddot;
        let sdot = slope * (fr_ddot + th2 * acc) / (th1 * sq);
        let vs_star = self.rv * sdot;
        let dl = self.rdl * sdot;
        let [_, mcd, mcu] = self.spool.mean;
        let s_star = spff - (mcd * vs_star + mcu * dl);
        let g = th1 * sq / (1.0 - dz);
        let e = st.fh - fr;
        let [k1n, k2, k3] = self.k;
        let u_ff = s_star + dl;
        let u_fb = -k1n / (g * t) * e - k2 * (st.q[0] - s_star) - k3 * (st.q[1] - vs_star);
        let rl = self.tune.rate_limit;
        let u = (u_ff + u_fb)
            .clamp(inp.u_applied - rl, inp.u_applied + rl)
            .clamp(-1.0, 1.0);
        let diag = ArcDiag {
            v,
            acc,
            dist_n_s: st.dfh,
            rho: st.rho,
            coulomb_n: st.fc,
            u_ff,
            u_fb,
            f_ref: fr,
            f_hat: st.fh,
        };
        (u, diag)
    }
}

/// The ramp feedforward's gains `[rv, rdl]` per unit of `sdot` (spool velocity and input
/// lead) through the spool's one-sample model; an error on `spool_hz` when that model has
/// no inverse.
fn ramp_feedforward(
    spool: &SpoolZoh,
    spool_hz: f64,
    dt: f64,
) -> Result<Vector2<f64>, InvalidParam> {
    let m2 = Matrix2::new(
        spool.phi[(0, 1)],
        spool.gam[0],
        spool.phi[(1, 1)] - 1.0,
        spool.gam[1],
    );
    m2.try_inverse()
        .map(|i| i * Vector2::new(dt, 0.0))
        .ok_or_else(|| InvalidParam::new("spool_hz", spool_hz, "a spool model"))
}

/// The rms position noise, N, a raw position difference would put in the adaptation's
/// low-passed regressor `r2` (low-pass coefficient `lp`, piston gain `th2n`).
fn excitation_noise(model: &LinkModel, lp: f64, th2n: f64) -> f64 {
    let sx = (model.position_noise_m.powi(2) + model.position_lsb_m.powi(2) / 12.0).sqrt();
    (2.0 * (1.0 - lp) / (1.0 + lp)).sqrt() * th2n * sx
}

/// The valve opening per m/s of piston speed, and the dead-zone inverse's ramp half-width:
/// the observer's velocity error as valve opening, widened to a few deviations, at most a
/// share of the overlap.
fn dead_zone_ramp(est: &Estimates, model: &LinkModel, obs: &ObserverParams) -> (f64, f64) {
    // the ramp: where the feedforward's sign is uncertain, the piston flow `A v` of the
    // observer's velocity error through the valve's gain `Kt sqrt(Ps)` (0.7-4.3e-3 of the
    // stroke on the vehicle's links). The design note's fixed half of the overlap held the
    // spool inside it through every slow velocity reversal (the 0.25 Hz spring's error came in
    // 8 N bursts there); narrower than the noise, the inverse's slope would pass that noise to
    // the spool as chatter. A link whose reference plans a hold drops the inverse instead
    // ([`ArcParams::inverse_weight`]).
    let u_per_m_s = est.area_m2 / (est.kt * est.ps_pa.sqrt());
    let u_noise = u_per_m_s * obs.velocity_sd();
    let eps_dz = (DZ_RAMP_SIGMAS * u_noise).min(DZ_RAMP_MAX * model.dead_zone);
    (u_per_m_s, eps_dz)
}

/// The velocity scale of the seal's friction `Fc tanh(v / vs)` as the feedforward sees it,
/// through a velocity estimate with a Gaussian error of standard deviation `sd`: the expected
/// friction. With `tanh(x) ~ erf(sqrt(pi) x / 2)`, `E[erf(a (v + e))] = erf(a v / sqrt(1 + 2 a^2
/// sd^2))`, so `E[tanh((v + e) / vs)] ~ tanh(v / sqrt(vs^2 + pi sd^2 / 2))`. The seal's own
/// `vs` switches the force faster than the estimate knows the velocity's sign: on link 4 (the
/// noisiest velocity, 1.1 mm/s against the seal's 1 mm/s) the widened scale is 1.7 mm/s, on
/// link 1 1.02 mm/s (docs/control.md, smoothness).
pub(crate) fn friction_scale(vs: f64, sd: f64) -> f64 {
    (vs * vs + std::f64::consts::FRAC_PI_2 * sd * sd).sqrt()
}

/// The spool bandwidth the friction switch's width was designed at (the `vcuuv` valve's), Hz.
pub const SWITCH_SPOOL_HZ: f64 = 60.0;

/// How much wider the friction switch runs on a spool slower than [`SWITCH_SPOOL_HZ`]:
/// `sqrt(SWITCH_SPOOL_HZ / spool_hz)`, 1 at or above it. The feedforward's friction step
/// reaches the load through the spool, which rounds off a step faster than it can follow and
/// delivers it late; a sharper switch than the spool passes only adds the lag's error at each
/// reversal. Scheduled by the spool bandwidth the link's model holds (the identified one where
/// `finsim fit`'s estimates give it).
pub(crate) fn spool_widening(spool_hz: f64) -> f64 {
    (SWITCH_SPOOL_HZ / spool_hz).max(1.0).sqrt()
}

/// Exact zero-order hold of `s'' = wn^2 (u - s) - 2 zeta wn s'` over `t`, its sample mean and
/// the interior points.
fn spool_zoh(wn: f64, zeta: f64, t: f64) -> SpoolZoh {
    // augmented [s, s', u] with u' = 0
    let a = SMatrix::<f64, 3, 3>::new(
        0.0,
        1.0,
        0.0,
        -wn * wn,
        -2.0 * zeta * wn,
        wn * wn,
        0.0,
        0.0,
        0.0,
    );
    let at = |tau: f64| expm(a * tau);
    let e = at(t);
    // sample mean by Simpson's rule on the exact solution (build time only)
    let n = 64;
    let mut mean = [0.0; 3];
    for j in 0..=n {
        let w = if j == 0 || j == n {
            1.0
        } else if j % 2 == 1 {
            4.0
        } else {
            2.0
        };
        let ej = at(t * j as f64 / n as f64);
        for (c, m) in mean.iter_mut().enumerate() {
            *m += w * ej[(0, c)] / (3.0 * n as f64);
        }
    }
    let sub = std::array::from_fn(|j| {
        let ej = at(t * (j as f64 + 0.5) / NSUB as f64);
        [ej[(0, 0)], ej[(0, 1)], ej[(0, 2)]]
    });
    SpoolZoh {
        phi: Matrix2::new(e[(0, 0)], e[(0, 1)], e[(1, 0)], e[(1, 1)]),
        gam: Vector2::new(e[(0, 2)], e[(1, 2)]),
        mean,
        sub,
    }
}

/// Ackermann's placement for the scaled one-sample error system of the force and the spool.
fn place(sp: &SpoolZoh, poles_hz: [f64; 3], t: f64) -> [f64; 3] {
    let [mcs, mcd, mcu] = sp.mean;
    let a = Matrix3::new(
        1.0,
        mcs,
        mcd,
        0.0,
        sp.phi[(0, 0)],
        sp.phi[(0, 1)],
        0.0,
        sp.phi[(1, 0)],
        sp.phi[(1, 1)],
    );
    let b = Vector3::new(mcu, sp.gam[0], sp.gam[1]);
    let c = Matrix3::from_columns(&[b, a * b, a * a * b]);
    let i = Matrix3::identity();
    let mut phi = i;
    for f in poles_hz {
        phi *= a - i * (-std::f64::consts::TAU * f * t).exp();
    }
    match c.try_inverse() {
        Some(ci) => {
            let k = Vector3::new(0.0, 0.0, 1.0).transpose() * ci * phi;
            [k[0], k[1], k[2]]
        }
        None => [f64::NAN; 3],
    }
}

#[cfg(test)]
mod tests;
