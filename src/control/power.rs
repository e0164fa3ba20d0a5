//! Power and energy of one link, what a swimming-efficiency experiment
//! reads: every cycle the mechanical power into the fin, the hydraulic power drawn from the
//! supply and the valve's throttling loss; per period of the link's reference (the spring's
//! rest-position sinusoid, the swim wave, force mode's wave), the work, the energy returned to
//! and absorbed from the fin, the mean powers and the efficiency.
//!
//! - Mechanical: `P = F v`, the load cell's force times the rod velocity the link estimates
//!   (`arc`'s Kalman observer where it runs, the filtered derivative otherwise). Positive when
//!   the actuator does work on the fin.
//! - Hydraulic: `q = Kt u' sqrt(Ps - sgn(u') pu)` (eq. 4.1) from the command `u` through the
//!   estimated spool overlap (`u'`), the estimated `Kt` and area (`pu = F / A`) and the measured
//!   supply `Ps`; drawn `Ps |q|`; delivered to the cylinder `pu q`; throttled in the valve
//!   `Ps |q| - pu q`.
//!
//!   Neglected: the spool's lag behind its command, leakage across the spool at null and across
//!   the piston, the return line's pressure, line and fitting losses, the HPU's own pump and motor
//!   efficiency, and seal friction inside the cylinder (the load cell sits outside it, so
//!   `pu q - F v` over a period is that friction plus leakage and the model's error).
//! - A period ends when the reference's phase wraps through zero; a link whose reference has no
//!   period (a constant rest position or force, off, an experiment) closes a window every
//!   [`WINDOW_S`]. The first, partial window after a start or a change of reference is not
//!   reported.
//!
//! Pure: validated parameters, separate state, `step` returns the cycle's figures; no
//! allocation.

use iceoryx2::prelude::ZeroCopySend;
use std::f64::consts::{PI, TAU};

use crate::model::orifice::{self, OrificeLaw};
use crate::validate::{in_range, positive, InvalidParam};

/// Window of a link whose reference has no period, s.
pub const WINDOW_S: f64 = 1.0;
/// Regularisation of the orifice root, Pa (as the plant's default).
const P_REG_PA: f64 = 1.0e4;

/// What the valve model needs: the link's estimates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerParams {
    /// Piston area, m^2.
    pub area_m2: f64,
    /// Valve flow gain, m^3/s/sqrt(Pa).
    pub kt: f64,
    /// Spool overlap: no flow while `|u| < dead_zone`.
    pub dead_zone: f64,
}

impl PowerParams {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("area_m2", self.area_m2, 1.0)?;
        positive("kt", self.kt, 1.0)?;
        in_range("dead_zone", self.dead_zone, 0.0, 0.49)
    }

    /// The valve opening a command gives through the overlap.
    fn opening(&self, u: f64) -> f64 {
        let m = u.abs().min(1.0);
        if m <= self.dead_zone {
            0.0
        } else {
            u.signum() * (m - self.dead_zone) / (1.0 - self.dead_zone)
        }
    }
}

/// One cycle's input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerInput {
    /// Measured force, N.
    pub force_n: f64,
    /// Estimated rod velocity, m/s.
    pub v_m_s: f64,
    /// Valve command sent.
    pub u: f64,
    /// Supply pressure, Pa (NaN or 0 before the first reading: no flow counted).
    pub supply_pa: f64,
    /// The reference's phase in [0, 2 pi), when it is periodic.
    pub phase: Option<f64>,
    /// Time since the last cycle, s.
    pub dt: f64,
}

/// A link's power and energy: this cycle's powers, and the figures of the last complete
/// period of its reference (zero until one completed). Published as it is in every state
/// (`contract::LinkSample::power`): plain data laid out for shared memory.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct PowerSample {
    /// Mechanical power into the fin, `F v` (measured force, estimated rod velocity), W.
    pub mech_w: f64,
    /// Hydraulic power drawn from the supply, `Ps |q|`, W.
    pub hydraulic_w: f64,
    /// The valve's throttling loss, `Ps |q| - pu q`, W.
    pub throttle_w: f64,
    /// Flow into the cylinder from the valve model, m^3/s.
    pub flow_m3_s: f64,
    /// The last complete period's length, s.
    pub period_s: f64,
    /// Its net mechanical work on the fin, `int F v dt`, J.
    pub work_j: f64,
    /// The energy given to the fin (`F v > 0`), J: what a spring returns while it unloads.
    pub returned_j: f64,
    /// The energy taken from the fin (`F v < 0`), J: what a spring stores while it loads (a
    /// hydraulic actuator throttles it away).
    pub absorbed_j: f64,
    /// The hydraulic energy drawn, J.
    pub hydraulic_j: f64,
    /// The throttling loss, J.
    pub throttle_j: f64,
    /// Mean mechanical power, `work_j / period_s`, W.
    pub mean_mech_w: f64,
    /// Mean hydraulic power, W.
    pub mean_hydraulic_w: f64,
    /// Mechanical out over hydraulic in, `max(work_j, 0) / hydraulic_j`: at most 1 (over a
    /// period the fluid's compression returns what it stored), 0 when nothing was drawn or the
    /// fin did net work on the actuator. A spring that returns energy without drawing it (the
    /// fluid's compressibility is a spring too) shows in `returned_j` against `hydraulic_j`.
    pub efficiency: f64,
    /// Periods completed since the daemon's start.
    pub periods: u64,
}

/// Energies summed over the window in progress, J, and its length, s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Sums {
    t: f64,
    work: f64,
    returned: f64,
    absorbed: f64,
    hydraulic: f64,
    throttle: f64,
}

/// The accumulator.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PowerState {
    sums: Sums,
    /// The window in progress began at a period's start (a wrap, or a whole fixed window).
    whole: bool,
    /// Last cycle's phase (`None`: the reference had no period).
    phase: Option<f64>,
    /// The figures published: the last complete window's and the count.
    last: PowerSample,
}

impl PowerState {
    /// One cycle: this cycle's powers, and the last complete window's figures.
    pub fn step(&mut self, p: &PowerParams, i: &PowerInput) -> PowerSample {
        let mech = i.force_n * i.v_m_s;
        let ps = if i.supply_pa.is_finite() {
            i.supply_pa.max(0.0)
        } else {
            0.0
        };
        let pu = i.force_n / p.area_m2;
        let open = p.opening(i.u);
        let q = if ps > 0.0 {
            orifice::flow(OrificeLaw::Full, p.kt, open, ps, pu, P_REG_PA)
        } else {
            0.0
        };
        let hydraulic = ps * q.abs();
        let throttle = hydraulic - pu * q;
        self.close_window(i.phase);
        let s = &mut self.sums;
        s.t += i.dt;
        s.work += mech * i.dt;
        s.returned += mech.max(0.0) * i.dt;
        s.absorbed += (-mech).max(0.0) * i.dt;
        s.hydraulic += hydraulic * i.dt;
        s.throttle += throttle * i.dt;
        self.phase = i.phase;
        PowerSample {
            mech_w: mech,
            hydraulic_w: hydraulic,
            throttle_w: throttle,
            flow_m3_s: q,
            ..self.last
        }
    }

    /// End the window in progress when this cycle starts a new one: the reference's phase
    /// wrapped, the fixed window is full, or the reference changed kind (then unreported).
    fn close_window(&mut self, phase: Option<f64>) {
        let ends = match (self.phase, phase) {
            // a drop by more than half a turn is a wrap through zero
            (Some(a), Some(b)) => b < a - PI,
            (None, None) => self.sums.t >= WINDOW_S - 1e-9,
            _ => {
                self.sums = Sums::default();
                self.whole = false;
                return;
            }
        };
        if !ends {
            return;
        }
        if self.whole || phase.is_none() {
            self.report();
        }
        self.sums = Sums::default();
        self.whole = true;
    }

    fn report(&mut self) {
        let s = self.sums;
        if s.t <= 0.0 {
            return;
        }
        self.last = PowerSample {
            period_s: s.t,
            work_j: s.work,
            returned_j: s.returned,
            absorbed_j: s.absorbed,
            hydraulic_j: s.hydraulic,
            throttle_j: s.throttle,
            mean_mech_w: s.work / s.t,
            mean_hydraulic_w: s.hydraulic / s.t,
            efficiency: if s.hydraulic > 0.0 {
                s.work.max(0.0) / s.hydraulic
            } else {
                0.0
            },
            periods: self.last.periods + 1,
            ..self.last
        };
    }
}

/// The mean of several completed periods' figures (each period's [`PowerSample`] added once,
/// when its count advances): what an offline run or a sweep point reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PeriodMean {
    /// Periods added.
    pub periods: u64,
    t: f64,
    work: f64,
    returned: f64,
    hydraulic: f64,
}

impl PeriodMean {
    /// Add the period `p` reports.
    pub fn add(&mut self, p: &PowerSample) {
        self.periods += 1;
        self.t += p.period_s;
        self.work += p.work_j;
        self.returned += p.returned_j;
        self.hydraulic += p.hydraulic_j;
    }

    /// Mean mechanical power, W (0 before any period).
    pub fn mech_w(&self) -> f64 {
        if self.t > 0.0 {
            self.work / self.t
        } else {
            0.0
        }
    }

    /// Mean hydraulic power, W.
    pub fn hydraulic_w(&self) -> f64 {
        if self.t > 0.0 {
            self.hydraulic / self.t
        } else {
            0.0
        }
    }

    /// Net work per period, J.
    pub fn work_per_cycle_j(&self) -> f64 {
        self.work / self.periods.max(1) as f64
    }

    /// Energy returned per period, J.
    pub fn returned_per_cycle_j(&self) -> f64 {
        self.returned / self.periods.max(1) as f64
    }

    /// Net mechanical work out over hydraulic energy in (0 when nothing was drawn or the fin
    /// did net work).
    pub fn efficiency(&self) -> f64 {
        if self.hydraulic > 0.0 {
            self.work.max(0.0) / self.hydraulic
        } else {
            0.0
        }
    }
}

/// A phase in [0, 2 pi).
pub fn wrap(phase: f64) -> f64 {
    phase.rem_euclid(TAU)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const P: PowerParams = PowerParams {
        area_m2: 1.0e-3,
        kt: 1.0e-7,
        dead_zone: 0.0,
    };

    /// `F = F0 sin(wt + phi)`, `v = V0 sin(wt)` for `periods` periods at `dt`; the last sample.
    fn run(f0: f64, v0: f64, phi: f64, freq: f64, periods: f64, dt: f64) -> PowerSample {
        let mut st = PowerState::default();
        let mut out = PowerSample::default();
        let n = (periods / freq / dt).round() as u64;
        for k in 0..=n {
            let t = k as f64 * dt;
            let ph = TAU * freq * t;
            out = st.step(
                &P,
                &PowerInput {
                    force_n: f0 * (ph + phi).sin(),
                    v_m_s: v0 * ph.sin(),
                    u: 0.0,
                    supply_pa: 20e6,
                    phase: Some(wrap(ph)),
                    dt,
                },
            );
        }
        out
    }

    proptest! {
        /// The work per period of a sinusoidal force and velocity is `F0 V0 T cos(phi) / 2`;
        /// the energy returned and absorbed are the positive and negative parts of that
        /// integral, in closed form `F0 V0 T (sin|phi| + (pi - |phi|) cos phi) / (2 pi)` and
        /// that minus the work.
        #[test]
        fn work_per_period_is_the_closed_form(
            f0 in 10.0..2000.0f64, v0 in 0.001..0.2f64, phi in -3.0..3.0f64, freq in 0.2..3.0f64,
        ) {
            let dt = 1.0 / 4000.0;
            let s = run(f0, v0, phi, freq, 3.3, dt);
            let t = 1.0 / freq;
            let work = f0 * v0 * t * phi.cos() / 2.0;
            let a = phi.abs();
            let returned = f0 * v0 * t * (a.sin() + (PI - a) * phi.cos()) / TAU;
            let tol = f0 * v0 * t * 2e-3;
            prop_assert_eq!(s.periods, 2, "two whole periods after the first, partial one");
            prop_assert!((s.period_s - t).abs() <= dt, "{} vs {}", s.period_s, t);
            prop_assert!((s.work_j - work).abs() < tol, "{} vs {work}", s.work_j);
            prop_assert!((s.returned_j - returned).abs() < tol, "{} vs {returned}", s.returned_j);
            prop_assert!((s.absorbed_j - (returned - work)).abs() < tol);
            prop_assert!((s.mean_mech_w - work / t).abs() < tol / t);
            // no valve opening: nothing drawn
            prop_assert_eq!(s.hydraulic_j, 0.0);
            prop_assert_eq!(s.efficiency, 0.0);
        }
    }

    #[test]
    fn the_valve_draws_supply_pressure_times_flow_and_throttles_the_rest() {
        let mut st = PowerState::default();
        let pu = 5e6;
        for (u, sign) in [(0.5, 1.0), (-0.5, -1.0)] {
            let s = st.step(
                &P,
                &PowerInput {
                    force_n: pu * P.area_m2,
                    v_m_s: 0.0,
                    u,
                    supply_pa: 20e6,
                    phase: None,
                    dt: 0.0025,
                },
            );
            let q = sign * 0.5 * P.kt * (20e6 - sign * pu).sqrt();
            assert!((s.flow_m3_s - q).abs() < 1e-6 * q.abs(), "{s:?}");
            assert!((s.hydraulic_w - 20e6 * q.abs()).abs() < 1e-6 * s.hydraulic_w);
            assert!((s.throttle_w - (20e6 * q.abs() - pu * q)).abs() < 1e-6 * s.hydraulic_w);
            assert!(s.throttle_w > 0.0);
        }
        // inside the overlap, and without a supply reading, no flow
        let dz = PowerParams {
            dead_zone: 0.1,
            ..P
        };
        for (p, u, ps) in [(dz, 0.05, 20e6), (P, 0.5, f64::NAN)] {
            let s = st.step(
                &p,
                &PowerInput {
                    force_n: 0.0,
                    v_m_s: 0.0,
                    u,
                    supply_pa: ps,
                    phase: None,
                    dt: 0.0025,
                },
            );
            assert_eq!((s.flow_m3_s, s.hydraulic_w), (0.0, 0.0));
        }
    }

    #[test]
    fn without_a_period_the_window_is_a_second_and_a_change_of_reference_restarts_it() {
        let mut st = PowerState::default();
        let inp = |phase| PowerInput {
            force_n: 100.0,
            v_m_s: 0.01,
            u: 0.0,
            supply_pa: 20e6,
            phase,
            dt: 0.0025,
        };
        let mut s = PowerSample::default();
        for _ in 0..801 {
            s = st.step(&P, &inp(None));
        }
        assert_eq!(s.periods, 2);
        assert!(
            (s.period_s - 1.0).abs() < 1e-9 && (s.work_j - 1.0).abs() < 1e-9,
            "{s:?}"
        );
        // a periodic reference from here: its first, partial period is not reported
        for k in 0..600 {
            s = st.step(&P, &inp(Some(wrap(k as f64 * 0.02))));
        }
        assert_eq!(s.periods, 2, "{s:?}");
    }
}
