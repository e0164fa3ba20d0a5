//! Loop analysis for the linear force compensators: the linearised plant of eq. 2.16 around
//! `ib0 = 0, pu0 = 0`, with the load's damping, the spool dynamics and the zero-order hold's
//! half-period delay, times `C(jw)`; gain crossovers with their phase margins and the gain
//! margin at each -180 degree crossing. Used by `finsim loop` and the thesis report to
//! document crossover and margins. Not on any real-time path.
//!
//! `Fc/ib = A Kc (meff s + b) / ((meff s + b)(Vt/(4 Be) s + C_l) + A^2)`, which is eq. 2.16
//! with `Kd = -C_l` and the viscous load `b` kept.

use nalgebra::Complex;
use serde::Serialize;

use super::linear::LinearParams;
use super::model::Estimates;
use super::model::LinkModel;
use super::pid::PidParams;
use crate::model::valve::SpoolDynamics;
use crate::model::PlantParams;

/// A designer's estimates of link `n`: the plant's nominal (data-sheet) values.
pub fn nominal_estimates(plant: &PlantParams, n: usize) -> Estimates {
    let l = &plant.links[n];
    Estimates {
        area_m2: l.area_m2,
        kt: l.valve.kt,
        ps_pa: plant.hpu.nominal_pa(),
        volume_m3: l.volume_m3,
        bulk_modulus_pa: l.bulk_modulus_pa,
    }
}

/// A spool's dynamics as one second-order mode, Hz and damping ratio: an ideal spool as a
/// fast one, a first-order spool as a mode of its bandwidth at damping 0.5.
pub fn spool_mode(d: SpoolDynamics) -> (f64, f64) {
    match d {
        SpoolDynamics::Ideal => (400.0, 0.7),
        SpoolDynamics::FirstOrder { bandwidth_hz } => (bandwidth_hz, 0.5),
        SpoolDynamics::SecondOrder {
            bandwidth_hz,
            damping,
        } => (bandwidth_hz, damping),
    }
}

/// What `arc` knows of link `n` beyond the estimates, read off the plant description: the
/// load's effective mass and drag, seal friction, spool overlap and dynamics, sensor noise.
pub fn link_model(plant: &PlantParams, n: usize) -> LinkModel {
    let l = &plant.links[n];
    let (spool_hz, spool_damping) = spool_mode(l.valve.dynamics);
    LinkModel {
        meff_kg: plant.meff(n),
        viscous_n_s_per_m: l.load_viscous_n_s_per_m,
        coulomb_n: l.seal_coulomb_n,
        coulomb_v_scale_m_s: crate::model::plant::COULOMB_V_SCALE_M_S,
        seal_viscous_n_s_per_m: l.seal_viscous_n_s_per_m,
        dead_zone: l.valve.dead_zone,
        spool_hz,
        spool_damping: spool_damping.clamp(0.1, 2.0),
        force_noise_n: plant.sensors.force.noise_std,
        position_noise_m: plant.sensors.position.noise_std,
        position_lsb_m: plant.sensors.position.lsb,
    }
}

/// Crossover of position mode's PID (`position_hz = 0`), rad/s. It is past each link's
/// hydraulic damping (`K_v < 2 zeta_h w_h` fails on every link of `vcuuv`), so past the valve's overlap the
/// loop is unstable (`daemon::margins`) and only the overlap's lock holds it: an excitation
/// that drives it past the overlap starts a limit cycle, and an experiment is refused beside
/// it (`daemon::command`). Lower crossovers were not uniformly better (a link-2 spring beside
/// held links: 1.8 % at 12, 154 % at 10, 1.7 % at 8 rad/s); the loop over `arc`
/// (`control::position`) is the one without the limit cycle.
pub const POSITION_CROSSOVER_RAD_S: f64 = 12.0;

/// Position-loop gains for link `n` from the nominal no-load piston speed (crossover
/// [`POSITION_CROSSOVER_RAD_S`]).
pub fn position_gains(plant: &PlantParams, n: usize) -> PidParams {
    let l = &plant.links[n];
    let v_max = l.valve.kt * plant.hpu.nominal_pa().sqrt() / l.area_m2;
    PidParams::for_integrator(v_max, POSITION_CROSSOVER_RAD_S)
}

/// Crossover of the position hold under an identification experiment, rad/s: well below the
/// hydraulic-load mode (about 19 rad/s on `vcuuv`), so that the hold only keeps the rod from
/// drifting and the valve command is mostly the excitation.
pub const HOLD_CROSSOVER_RAD_S: f64 = 4.0;

/// Gains of the position hold under an identification experiment on link `n`.
pub fn hold_gains(plant: &PlantParams, n: usize) -> PidParams {
    let l = &plant.links[n];
    let v_max = l.valve.kt * plant.hpu.nominal_pa().sqrt() / l.area_m2;
    PidParams::for_integrator(v_max, HOLD_CROSSOVER_RAD_S)
}

/// Margins of one loop.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Margins {
    /// Gain crossovers (|L| falls through 1), rad/s, with the phase margin there, degrees.
    pub crossovers: Vec<(f64, f64)>,
    /// Phase crossings of -180 (mod 360), rad/s, with the gain margin there, dB.
    pub phase_crossings: Vec<(f64, f64)>,
    /// Smallest phase margin over the crossovers, degrees.
    pub phase_margin_deg: f64,
    /// Smallest gain margin, dB (infinite when the phase never crosses).
    pub gain_margin_db: f64,
}

/// Linearised `Fc/ib` of link `n` at `w` rad/s about the valve opening `ib0` (eq. 2.7:
/// `Kd = -Kt ib0 / (2 sqrt(Ps))` at `pu0 = 0`), with the hold's delay for period `dt`.
pub fn plant_response(p: &PlantParams, n: usize, w: f64, dt: f64, ib0: f64) -> Complex<f64> {
    let l = &p.links[n];
    let s = Complex::new(0.0, w);
    let kc = l.valve.kt * p.hpu.nominal_pa().sqrt() / (1.0 - l.valve.dead_zone);
    let b = l.load_viscous_n_s_per_m + l.seal_viscous_n_s_per_m;
    let mech = s * p.meff(n) + b;
    let kd = l.valve.kt * ib0.abs() / (2.0 * p.hpu.nominal_pa().sqrt());
    let hyd = s * (l.volume_m3 / (4.0 * l.bulk_modulus_pa)) + l.leakage_m3_s_per_pa + kd;
    let fc = mech * (l.area_m2 * kc) / (mech * hyd + l.area_m2 * l.area_m2);
    let spool = match l.valve.dynamics {
        SpoolDynamics::Ideal => Complex::from(1.0),
        SpoolDynamics::FirstOrder { bandwidth_hz } => {
            Complex::from(1.0) / (s / (std::f64::consts::TAU * bandwidth_hz) + 1.0)
        }
        SpoolDynamics::SecondOrder {
            bandwidth_hz,
            damping,
        } => {
            let wn = std::f64::consts::TAU * bandwidth_hz;
            Complex::from(wn * wn) / (s * s + s * (2.0 * damping * wn) + wn * wn)
        }
    };
    fc * spool * Complex::from_polar(1.0, -w * dt / 2.0)
}

/// Margins of `C(s) P(s)` for link `n` about opening `ib0`, scanned from 0.1 rad/s to the
/// Nyquist frequency.
pub fn margins(c: &LinearParams, p: &PlantParams, n: usize, dt: f64, ib0: f64) -> Margins {
    let nyq = std::f64::consts::PI / dt;
    let steps = 20_000;
    let (lo, hi) = (0.1f64.ln(), nyq.ln());
    let mut prev: Option<(f64, f64, f64)> = None; // (w, |L|, unwrapped phase deg)
    let mut m = Margins {
        crossovers: Vec::new(),
        phase_crossings: Vec::new(),
        phase_margin_deg: f64::INFINITY,
        gain_margin_db: f64::INFINITY,
    };
    for k in 0..=steps {
        let w = (lo + (hi - lo) * k as f64 / steps as f64).exp();
        let l = c.response(w) * plant_response(p, n, w, dt, ib0);
        let mut ph = l.arg().to_degrees();
        if let Some((_, _, pp)) = prev {
            while ph - pp > 180.0 {
                ph -= 360.0;
            }
            while ph - pp < -180.0 {
                ph += 360.0;
            }
        }
        let mag = l.norm();
        if let Some((pw, pm, pp)) = prev {
            if pm >= 1.0 && mag < 1.0 {
                let pmargin = (180.0 + ph).rem_euclid(360.0)
                    - if (180.0 + ph).rem_euclid(360.0) > 180.0 {
                        360.0
                    } else {
                        0.0
                    };
                m.crossovers.push((w, pmargin));
                m.phase_margin_deg = m.phase_margin_deg.min(pmargin);
            }
            let (a, b) = ((pp + 180.0) / 360.0, (ph + 180.0) / 360.0);
            if a.floor() != b.floor() {
                let gm = -20.0 * mag.log10();
                m.phase_crossings.push((0.5 * (w + pw), gm));
                m.gain_margin_db = m.gain_margin_db.min(gm);
            }
        }
        prev = Some((w, mag, ph));
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::presets::vcuuv;

    #[test]
    fn plant_peaks_at_the_hydraulic_mode() {
        let p = vcuuv();
        let wh = std::f64::consts::TAU * 4.0;
        let at = |w: f64| plant_response(&p, 2, w, 0.0, 0.0).norm();
        assert!(at(wh) > 3.0 * at(wh / 3.0) && at(wh) > 3.0 * at(wh * 3.0));
    }

    #[test]
    fn reshaped_design_has_margins_on_vcuuv() {
        let p = vcuuv();
        let m = margins(&LinearParams::VCUUV, &p, 2, 1.0 / 400.0, 0.0);
        assert!(!m.crossovers.is_empty());
        assert!(m.phase_margin_deg > 10.0, "{m:?}");
        assert!(m.gain_margin_db > 6.0, "{m:?}");
    }

    #[test]
    fn transcribed_design_lacks_gain_margin_at_the_valve_null_only() {
        // eq 3.1 on vcuuv: the lightly damped 4 Hz mode gives |L| > 1 at -180 deg with the
        // valve centred; an open valve's flow-pressure coefficient Kd damps it.
        let p = vcuuv();
        let at_null = margins(&LinearParams::THESIS, &p, 2, 1.0 / 400.0, 0.0);
        let open = margins(&LinearParams::THESIS, &p, 2, 1.0 / 400.0, 0.25);
        assert!(at_null.gain_margin_db < 0.0, "{at_null:?}");
        assert!(open.gain_margin_db > 0.0, "{open:?}");
    }
}
