//! The plant: four servovalve-cylinder actuators, their load and the HPU (thesis ch. 2 and 4).
//!
//! Per link `n`, state `(x, v, pu, s, s')`: piston extension, velocity, load pressure, spool
//! position and velocity. The equations are
//! - orifice flow `q = Kt open(s) sqrt(Ps -/+ pu)` (4.1 or 4.2, [`super::orifice`]);
//! - continuity with compressibility `q = A x' + (Vt / 4 Be) pu' + C_l pu` (2.10, plus leakage);
//! - rod force `F = A pu - b_seal v - F_coulomb tanh(v / v_eps) + F_stop` (2.8-2.9 with the
//!   friction that 2.9 neglects and the mechanical end stops), which the load cell measures;
//! - the load: either independent effective masses `meff x'' = F - b x'` (4.3) or the coupled
//!   chain of [`super::chain`] with `theta = Ka x` (2.12) and torque `F d` (2.11).
//!
//! [`PlantParams::step`] integrates one control period with the valve commands held (zero-order
//! hold), by classic RK4 in `substeps` fixed steps; the HPU, which is slow, by Euler at the same
//! substeps. Fixed-size state, no allocation, no clock, no I/O.

use nalgebra::{SVector, Vector4};
use serde::{Deserialize, Serialize};

use super::chain::TailChain;
use super::contact::{ContactGeometry, Contacts};
use super::hpu::{HpuParams, HpuState};
use super::orifice::{self, OrificeLaw};
use super::sensors::{Rng, SensorParams};
use super::valve::{SpoolDynamics, ValveParams};
use super::N_LINKS;
use crate::validate::{in_range, non_negative, positive, InvalidParam};

/// The seal's Coulomb friction law `Fc tanh(v / vs)`: its velocity scale `vs`, m/s. One law for
/// the plant, the identification's fit ([`crate::sim::fit`]) and `arc`'s friction model
/// ([`crate::control::model::LinkModel::coulomb_v_scale_m_s`]).
pub const COULOMB_V_SCALE_M_S: f64 = 1.0e-3;
const NX: usize = 5;
/// Length of the continuous state vector.
pub const STATE_LEN: usize = NX * N_LINKS;
type Y = SVector<f64, STATE_LEN>;

/// One servovalve-cylinder actuator and its crank.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorParams {
    /// Average piston area `A`, m^2.
    pub area_m2: f64,
    /// Total confined fluid volume `Vt`, m^3.
    pub volume_m3: f64,
    /// Effective bulk modulus `Be`, Pa.
    pub bulk_modulus_pa: f64,
    /// The servovalve.
    pub valve: ValveParams,
    /// `theta = Ka x`, rad per m of piston travel (Table 2.2, converted from deg/m).
    pub ka_rad_per_m: f64,
    /// Crank arm `d`, m (Table 2.2).
    pub crank_m: f64,
    /// Viscous seal friction inside the cylinder (seen by the load cell), N s/m.
    pub seal_viscous_n_s_per_m: f64,
    /// Coulomb seal friction, N.
    pub seal_coulomb_n: f64,
    /// Viscous drag on the load as a piston-equivalent (Appendix B's `b`), N s/m.
    pub load_viscous_n_s_per_m: f64,
    /// End stops at `+-stroke_m`; `None`: no stops (Appendix B).
    pub stroke_m: Option<f64>,
    /// Cross-port leakage, m^3/s per Pa.
    pub leakage_m3_s_per_pa: f64,
}

/// What the pistons push against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum LoadParams {
    /// Each piston drives its own effective mass (eq. 2.14-2.15, 4.3): no coupling.
    Independent {
        /// `meff` per link, kg.
        #[serde(deserialize_with = "crate::validate::exact_array")]
        meff_kg: [f64; N_LINKS],
    },
    /// The coupled chain of Table 2.3.
    Chain {
        /// Chain geometry and inertia.
        chain: TailChain,
    },
}

/// Everything that defines a plant. The plant's truth; controllers get estimates of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// Preset or file name, for reports.
    pub name: String,
    /// Orifice equation.
    pub orifice_law: OrificeLaw,
    /// Regularisation of the orifice square root, Pa.
    pub p_reg_pa: f64,
    /// RK4 steps per control period.
    pub substeps: u32,
    /// End-stop contact stiffness, N/m.
    pub end_stop_stiffness_n_per_m: f64,
    /// End-stop contact damping, N s/m.
    pub end_stop_damping_n_s_per_m: f64,
    /// Actuators, link 1 (hull) to link 4 (fin).
    #[serde(deserialize_with = "crate::validate::exact_array")]
    pub links: [ActuatorParams; N_LINKS],
    /// The load.
    pub load: LoadParams,
    /// Supply.
    pub hpu: HpuParams,
    /// Sensors.
    pub sensors: SensorParams,
    /// What the tail touches in this run (none on the presets).
    #[serde(default, skip_serializing_if = "Contacts::is_empty")]
    pub contacts: Contacts,
}

/// Plant state.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantState {
    y: Y,
    /// HPU state.
    pub hpu: HpuState,
    /// Simulated time, s.
    pub t: f64,
    /// Which contacts hold (bit `i` for contact `i`, [`Contacts::engage`]).
    pub engaged: u64,
}

/// What one call of [`PlantParams::step`] observed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// A piston touched its end stop during the period.
    pub end_stop: [bool; N_LINKS],
    /// The state stopped being finite.
    pub diverged: bool,
}

/// Where link `n`'s hydraulic power goes at one instant (truth, from the state): what
/// `control::power` estimates from the sensors, and the terms of the energy balance
/// `hydraulic = throttle + rod + seal + leakage + d(compression)/dt - stop`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkPower {
    /// Drawn from the supply, `Ps |q|`, W.
    pub hydraulic_w: f64,
    /// Throttled in the valve, `Ps |q| - pu q`, W.
    pub throttle_w: f64,
    /// Delivered by the rod to the load, `F v` (the load cell's force), W.
    pub rod_w: f64,
    /// Lost to seal friction inside the cylinder, W.
    pub seal_w: f64,
    /// Lost to cross-port leakage, `C_l pu^2`, W.
    pub leakage_w: f64,
    /// Done by the end stops on the rod, W.
    pub stop_w: f64,
    /// Stored in the compressed fluid, `Vt pu^2 / (8 Be)`, J.
    pub compression_j: f64,
}

/// One sample of every sensor.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Load cells, N.
    pub force_n: [f64; N_LINKS],
    /// DVRTs, m.
    pub position_m: [f64; N_LINKS],
    /// HPU supply pressure, Pa.
    pub supply_pa: f64,
}

impl PlantState {
    /// Piston extension of link `n`, m.
    pub fn x(&self, n: usize) -> f64 {
        self.y[NX * n]
    }
    /// Piston velocity, m/s.
    pub fn v(&self, n: usize) -> f64 {
        self.y[NX * n + 1]
    }
    /// Load pressure, Pa.
    pub fn pu(&self, n: usize) -> f64 {
        self.y[NX * n + 2]
    }
    /// Spool position, fraction of stroke.
    pub fn spool(&self, n: usize) -> f64 {
        self.y[NX * n + 3]
    }
    /// Set piston extension, velocity and load pressure of link `n` (initial conditions).
    pub fn set_link(&mut self, n: usize, x: f64, v: f64, pu: f64) {
        self.y[NX * n] = x;
        self.y[NX * n + 1] = v;
        self.y[NX * n + 2] = pu;
    }
}

impl ActuatorParams {
    fn validate(&self) -> Result<(), InvalidParam> {
        positive("area_m2", self.area_m2, 0.1)?;
        positive("volume_m3", self.volume_m3, 1.0)?;
        positive("bulk_modulus_pa", self.bulk_modulus_pa, 1.0e10)?;
        self.valve.validate().map_err(|e| e.within("valve"))?;
        positive("ka_rad_per_m", self.ka_rad_per_m, 1.0e3)?;
        positive("crank_m", self.crank_m, 1.0)?;
        non_negative("seal_viscous_n_s_per_m", self.seal_viscous_n_s_per_m, 1.0e6)?;
        non_negative("seal_coulomb_n", self.seal_coulomb_n, 1.0e4)?;
        non_negative("load_viscous_n_s_per_m", self.load_viscous_n_s_per_m, 1.0e6)?;
        if let Some(s) = self.stroke_m {
            positive("stroke_m", s, 1.0)?;
        }
        non_negative("leakage_m3_s_per_pa", self.leakage_m3_s_per_pa, 1.0e-9)
    }

    /// Hydraulic natural frequency `sqrt(4 Be A^2 / (Vt meff))` against a mass `meff`, rad/s.
    pub fn hydraulic_wn(&self, meff_kg: f64) -> f64 {
        (4.0 * self.bulk_modulus_pa * self.area_m2 * self.area_m2 / (self.volume_m3 * meff_kg))
            .sqrt()
    }
}

impl PlantParams {
    /// Check every field; the error names it (`links[2].valve.kt`).
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("p_reg_pa", self.p_reg_pa, 1.0e6)?;
        in_range("substeps", f64::from(self.substeps), 1.0, 1000.0)?;
        non_negative(
            "end_stop_stiffness_n_per_m",
            self.end_stop_stiffness_n_per_m,
            1e10,
        )?;
        non_negative(
            "end_stop_damping_n_s_per_m",
            self.end_stop_damping_n_s_per_m,
            1e8,
        )?;
        for (n, l) in self.links.iter().enumerate() {
            l.validate().map_err(|e| e.within(&format!("links[{n}]")))?;
        }
        match &self.load {
            LoadParams::Independent { meff_kg } => {
                for (n, m) in meff_kg.iter().enumerate() {
                    positive(&format!("load.meff_kg[{n}]"), *m, 1.0e5)?;
                }
            }
            LoadParams::Chain { chain } => chain.validate().map_err(|e| e.within("load.chain"))?,
        }
        self.hpu.validate().map_err(|e| e.within("hpu"))?;
        self.sensors.validate().map_err(|e| e.within("sensors"))?;
        self.contacts.validate()
    }

    /// What the contacts need to know of the tail's geometry.
    pub fn contact_geometry(&self) -> ContactGeometry {
        let (length_m, chain) = match &self.load {
            LoadParams::Chain { chain } => (chain.links.map(|l| l.length_m), true),
            // an independent load has no lengths: the crank is the lever's scale
            LoadParams::Independent { .. } => (self.links.map(|l| l.crank_m), false),
        };
        ContactGeometry {
            length_m,
            ka_rad_per_m: self.links.map(|l| l.ka_rad_per_m),
            crank_m: self.links.map(|l| l.crank_m),
            chain,
        }
    }

    /// The normal force of each of [`Self::contacts`] now, N (the plant's truth).
    pub fn contact_forces(&self, st: &PlantState) -> impl Iterator<Item = f64> + '_ {
        let (theta, omega) = self.joints(&st.y);
        self.contacts
            .truth(&self.contact_geometry(), st.t, (&theta, &omega), st.engaged)
    }

    #[inline]
    fn joints(&self, y: &Y) -> (Vector4<f64>, Vector4<f64>) {
        (
            Vector4::from_fn(|n, _| self.links[n].ka_rad_per_m * y[NX * n]),
            Vector4::from_fn(|n, _| self.links[n].ka_rad_per_m * y[NX * n + 1]),
        )
    }

    /// Effective mass seen by piston `n` with every other joint held, tail straight
    /// (eq. 2.14: `meff = 2 I_n Ka / d`, the 2 being the chain's added-mass factor), kg.
    pub fn meff(&self, n: usize) -> f64 {
        match &self.load {
            LoadParams::Independent { meff_kg } => meff_kg[n],
            LoadParams::Chain { chain } => {
                let l = &self.links[n];
                chain.aft_inertia(n) * chain.added_mass_factor * l.ka_rad_per_m / l.crank_m
            }
        }
    }

    /// The load's mass matrix in piston coordinates, tail straight, kg: `D^-1 M Ka` on the
    /// chain (`M` the joint-space mass matrix with the added water, `Ka` the joint angle per
    /// piston displacement, `D` the cranks), so that the net piston forces are `Mp x''`; its
    /// diagonal is [`Self::meff`]. Diagonal on independent loads.
    pub fn piston_mass(&self) -> nalgebra::Matrix4<f64> {
        match &self.load {
            LoadParams::Independent { meff_kg } => {
                nalgebra::Matrix4::from_diagonal(&Vector4::from(*meff_kg))
            }
            LoadParams::Chain { chain } => {
                let (m, _) = chain.dynamics(&Vector4::zeros(), &Vector4::zeros());
                nalgebra::Matrix4::from_fn(|i, j| {
                    m[(i, j)] * self.links[j].ka_rad_per_m / self.links[i].crank_m
                })
            }
        }
    }

    /// State at rest: pistons centred, no pressure, HPU at its set point.
    pub fn initial_state(&self) -> PlantState {
        PlantState {
            y: Y::zeros(),
            hpu: self.hpu.initial(),
            t: 0.0,
            engaged: 0,
        }
    }

    /// Force the load cell of link `n` reads (truth), N.
    pub fn rod_force(&self, st: &PlantState, n: usize) -> f64 {
        self.rod_force_y(&st.y, n)
    }

    /// Link `n`'s power balance now.
    pub fn power(&self, st: &PlantState, n: usize) -> LinkPower {
        let l = &self.links[n];
        let (x, v, pu) = (st.x(n), st.v(n), st.pu(n));
        let ps = self.hpu.supply(&st.hpu);
        let q = self.flow(&st.y, n, ps);
        let hydraulic = ps * q.abs();
        LinkPower {
            hydraulic_w: hydraulic,
            throttle_w: hydraulic - pu * q,
            rod_w: self.rod_force(st, n) * v,
            seal_w: (l.seal_viscous_n_s_per_m * v
                + l.seal_coulomb_n * (v / COULOMB_V_SCALE_M_S).tanh())
                * v,
            leakage_w: l.leakage_m3_s_per_pa * pu * pu,
            stop_w: self.end_stop_force(n, x, v) * v,
            compression_j: l.volume_m3 * pu * pu / (8.0 * l.bulk_modulus_pa),
        }
    }

    #[inline]
    fn end_stop_force(&self, n: usize, x: f64, v: f64) -> f64 {
        let Some(stroke) = self.links[n].stroke_m else {
            return 0.0;
        };
        let (k, c) = (
            self.end_stop_stiffness_n_per_m,
            self.end_stop_damping_n_s_per_m,
        );
        if x > stroke {
            (-k * (x - stroke) - c * v).min(0.0)
        } else if x < -stroke {
            (-k * (x + stroke) - c * v).max(0.0)
        } else {
            0.0
        }
    }

    #[inline]
    fn rod_force_y(&self, y: &Y, n: usize) -> f64 {
        let l = &self.links[n];
        let (x, v, pu) = (y[NX * n], y[NX * n + 1], y[NX * n + 2]);
        l.area_m2 * pu
            - l.seal_viscous_n_s_per_m * v
            - l.seal_coulomb_n * (v / COULOMB_V_SCALE_M_S).tanh()
            + self.end_stop_force(n, x, v)
    }

    #[inline]
    fn flow(&self, y: &Y, n: usize, ps: f64) -> f64 {
        let l = &self.links[n];
        let open = l.valve.opening(y[NX * n + 3]);
        orifice::flow(
            self.orifice_law,
            l.valve.kt,
            open,
            ps,
            y[NX * n + 2],
            self.p_reg_pa,
        )
    }

    /// Time derivative of the continuous state for commands `u` and supply `ps`.
    fn deriv(&self, y: &Y, u: &[f64; N_LINKS], ps: f64, (t, engaged): (f64, u64)) -> Y {
        let mut dy = Y::zeros();
        let mut force = Vector4::zeros();
        for n in 0..N_LINKS {
            let l = &self.links[n];
            let (v, pu) = (y[NX * n + 1], y[NX * n + 2]);
            let q = self.flow(y, n, ps);
            dy[NX * n] = v;
            dy[NX * n + 2] = 4.0 * l.bulk_modulus_pa / l.volume_m3
                * (q - l.area_m2 * v - l.leakage_m3_s_per_pa * pu);
            let (ds, dsv) = l.valve.spool_rates(u[n], y[NX * n + 3], y[NX * n + 4]);
            dy[NX * n + 3] = ds;
            dy[NX * n + 4] = dsv;
            force[n] = self.rod_force_y(y, n) - l.load_viscous_n_s_per_m * v;
        }
        if !self.contacts.is_empty() {
            let (theta, omega) = self.joints(y);
            force += self
                .contacts
                .forces(&self.contact_geometry(), t, (&theta, &omega), engaged);
        }
        match &self.load {
            LoadParams::Independent { meff_kg } => {
                for n in 0..N_LINKS {
                    dy[NX * n + 1] = force[n] / meff_kg[n];
                }
            }
            LoadParams::Chain { chain } => {
                let mut theta = Vector4::zeros();
                let mut omega = Vector4::zeros();
                let mut tau = Vector4::zeros();
                for n in 0..N_LINKS {
                    let l = &self.links[n];
                    theta[n] = l.ka_rad_per_m * y[NX * n];
                    omega[n] = l.ka_rad_per_m * y[NX * n + 1];
                    tau[n] = force[n] * l.crank_m;
                }
                let (m, c) = chain.dynamics(&theta, &omega);
                let rhs = tau - c;
                let acc = match m.cholesky() {
                    Some(ch) => ch.solve(&rhs),
                    None => m.lu().solve(&rhs).unwrap_or_else(Vector4::zeros),
                };
                for n in 0..N_LINKS {
                    dy[NX * n + 1] = acc[n] / self.links[n].ka_rad_per_m;
                }
            }
        }
        dy
    }

    /// Advance one control period `dt` with valve commands `u` held (zero-order hold).
    pub fn step(&self, st: &mut PlantState, u: &[f64; N_LINKS], dt: f64) -> StepReport {
        let h = dt / f64::from(self.substeps);
        let mut report = StepReport::default();
        for n in 0..N_LINKS {
            if let SpoolDynamics::Ideal = self.links[n].valve.dynamics {
                st.y[NX * n + 3] = u[n].clamp(-1.0, 1.0);
                st.y[NX * n + 4] = 0.0;
            }
        }
        for k in 0..self.substeps {
            let ps = self.hpu.supply(&st.hpu);
            let y = st.y;
            let t = st.t + h * f64::from(k);
            if !self.contacts.is_empty() {
                let (theta, _) = self.joints(&y);
                st.engaged = self
                    .contacts
                    .engage(&self.contact_geometry(), t, &theta, st.engaged);
            }
            let e = st.engaged;
            let k1 = self.deriv(&y, u, ps, (t, e));
            let k2 = self.deriv(&(y + k1 * (h / 2.0)), u, ps, (t + h / 2.0, e));
            let k3 = self.deriv(&(y + k2 * (h / 2.0)), u, ps, (t + h / 2.0, e));
            let k4 = self.deriv(&(y + k3 * h), u, ps, (t + h, e));
            st.y = y + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            let drawn: f64 = (0..N_LINKS).map(|n| self.flow(&st.y, n, ps).abs()).sum();
            self.hpu.step(&mut st.hpu, drawn, h);
            for (n, hit) in report.end_stop.iter_mut().enumerate() {
                if let Some(s) = self.links[n].stroke_m {
                    *hit |= st.y[NX * n].abs() > s;
                }
            }
        }
        st.t += dt;
        report.diverged = !st.y.iter().all(|v| v.is_finite());
        report
    }

    /// Sample every sensor (noise and quantisation from `rng`).
    pub fn measure(&self, st: &PlantState, rng: &mut Rng) -> Measurement {
        let mut m = Measurement {
            supply_pa: self.sensors.supply.sample(self.hpu.supply(&st.hpu), rng),
            ..Measurement::default()
        };
        for n in 0..N_LINKS {
            m.force_n[n] = self.sensors.force.sample(self.rod_force(st, n), rng);
            m.position_m[n] = self.sensors.position.sample(st.x(n), rng);
        }
        m
    }
}
