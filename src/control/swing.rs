//! Predicted swings of a spring link's rod: the steady-state response of its load to the
//! spring's rest-position wave and to the swimming links' pushes through the chain, as phasors
//! at the drive's frequency. What finforced's advisories and its soft-limit refusal of a spring
//! rest on ([`crate::daemon::advisory`]). Pure and allocation-free; off the control path.

use nalgebra::{Complex, Vector4};

use crate::control::swim::SwimParams;
use crate::model::{LoadParams, PlantParams, N_LINKS};

type Complex64 = Complex<f64>;

/// A spring link's stiffness and rest-position wave `x0 = x0_mm + x0_amp_mm sin(2 pi f t -
/// lag)`, in the configuration's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestWave {
    /// Stiffness, N/m.
    pub ks_n_per_m: f64,
    /// Rest position's offset, mm.
    pub x0_mm: f64,
    /// Rest position's wave amplitude, mm.
    pub x0_amp_mm: f64,
    /// Rest position's wave frequency, Hz.
    pub x0_freq_hz: f64,
    /// Rest position's wave lag against `sin(2 pi f t)`, rad (a spring on the swim wave: its
    /// link's swim phase).
    pub lag_rad: f64,
}

/// How far a spring link's rod swings, mm, in steady state with the other links still: the
/// load `m x'' = -Ks (x - x0(t)) - b x'` (the spring held exactly, `b` the load's drag) driven
/// by `x0 = x0_mm + x0_amp_mm sin(2 pi f t)`, so `|x0_mm| + x0_amp_mm Ks / |Ks - m w^2 + j b w|`;
/// and the natural frequency `sqrt(Ks / m) / 2 pi`, Hz. Within about 15 % of the offline
/// simulator on `vcuuv`'s links (the chain's other joints are not rigid).
pub fn spring_swing(
    plant: &PlantParams,
    n: usize,
    ks: f64,
    x0_mm: f64,
    amp_mm: f64,
    f_hz: f64,
) -> (f64, f64) {
    let m = plant.meff(n);
    let wave = Complex64::new(ks * amp_mm * 1e-3, 0.0);
    (
        x0_mm.abs() + 1e3 * driven(wave, load_response(plant, n, ks, f_hz)).norm(),
        (ks / m).sqrt() / std::f64::consts::TAU,
    )
}

/// The displacement force `f` drives through response `r`: none without a force (an
/// unbounded response to nothing is no motion).
fn driven(f: Complex64, r: Complex64) -> Complex64 {
    if f.norm() == 0.0 {
        Complex64::new(0.0, 0.0)
    } else {
        f * r
    }
}

/// The load's displacement per newton at `f_hz` on a spring `ks`, `1 / (Ks - m w^2 + j b w)`,
/// m/N: without a spring, the free load's (its mass and drag); unbounded (infinite) where
/// nothing holds it at all (no spring, no motion).
pub fn load_response(plant: &PlantParams, n: usize, ks: f64, f_hz: f64) -> Complex64 {
    let (m, b) = (plant.meff(n), plant.links[n].load_viscous_n_s_per_m);
    let w = std::f64::consts::TAU * f_hz;
    let d = Complex64::new(ks.max(0.0) - m * w * w, b * w);
    if d.norm() == 0.0 {
        return Complex64::new(f64::INFINITY, 0.0);
    }
    d.inv()
}

/// The force the swimming position links' planned accelerations put on link `n`'s piston, as
/// a phasor against `sin(2 pi f t)` at the swim's frequency, N: row `n` of the chain with the
/// tail straight (thesis 2.4, Table 2.3; [`crate::control::coupling`]'s piston form),
/// `-sum_j M_nj theta_j'' / d_n` for `theta_j = A_j sin(2 pi f t - phi_j)`, `d_n` the crank.
/// Zero on a plant without the chain.
pub fn swim_coupling(plant: &PlantParams, swim: &SwimParams, swimming: u8, n: usize) -> Complex64 {
    let LoadParams::Chain { chain } = &plant.load else {
        return Complex64::new(0.0, 0.0);
    };
    let (m, _) = chain.dynamics(&Vector4::zeros(), &Vector4::zeros());
    let w = std::f64::consts::TAU * swim.freq_hz;
    let d = plant.links[n].crank_m;
    (0..N_LINKS)
        .filter(|&j| j != n && swimming & (1 << j) != 0)
        .map(|j| {
            let a = swim.amp_deg[j].to_radians();
            Complex64::from_polar(m[(n, j)] * w * w * a / d, -swim.phase_deg[j].to_radians())
        })
        .sum()
}

/// [`spring_swing`] beside the swim: the rest-position wave's and the swim's forces on the
/// load added as phasors when both run at one frequency (the spring's wave and the swim start
/// together, at the daemon's start), as amplitudes when they do not, mm. Against the offline
/// simulator (`finsim config`, the example with link 3 at 35-100 kN/m) the rod force it
/// implies is within 4 %.
pub fn spring_swing_beside(
    plant: &PlantParams,
    n: usize,
    l: &RestWave,
    swim: &SwimParams,
    swimming: u8,
) -> f64 {
    let ks = l.ks_n_per_m;
    let wave = Complex64::from_polar(ks * l.x0_amp_mm * 1e-3, -l.lag_rad);
    let push = swim_coupling(plant, swim, swimming, n);
    let at = |f: f64| load_response(plant, n, ks, f);
    let x_m = if (l.x0_freq_hz - swim.freq_hz).abs() < 1e-9 {
        driven(wave + push, at(l.x0_freq_hz)).norm()
    } else {
        driven(wave, at(l.x0_freq_hz)).norm() + driven(push, at(swim.freq_hz)).norm()
    };
    l.x0_mm.abs() + 1e3 * x_m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::presets;

    #[test]
    fn the_swing_prediction_follows_the_offline_simulator() {
        // finsim run --controller arc, the rod's half peak-to-peak from 10 s: link 3 at 1.0 /
        // 1.5 Hz 9.80 / 5.12 mm, link 2 (Ks 25239 N/m, 5 mm at 1.0 Hz) 12.82 mm, link 1 (Ks
        // 46966 N/m, 7.93 mm at 1.0 Hz) 6.58 mm, link 4 (Ks 11421 N/m, 3.26 mm at 1.5 Hz) 5.56 mm
        let p = presets::vcuuv();
        for (n, ks, amp, f, sim) in [
            (2, 20000.0, 4.14, 1.0, 9.80),
            (2, 20000.0, 4.14, 1.5, 5.12),
            (1, 25239.0, 5.0, 1.0, 12.82),
            (0, 46966.0, 7.93, 1.0, 6.58),
            (3, 11421.0, 3.26, 1.5, 5.56),
        ] {
            let (swing, _) = spring_swing(&p, n, ks, 0.0, amp, f);
            assert!(
                (swing / sim - 1.0).abs() < 0.2,
                "link {}: {swing} vs {sim}",
                n + 1
            );
        }
        // no spring, no swing; an offset adds
        assert_eq!(spring_swing(&p, 2, 0.0, 1.0, 4.0, 1.0).0, 1.0);
        let (at_rest, fn_hz) = spring_swing(&p, 2, 20000.0, 0.0, 4.0, 0.0);
        assert!((at_rest - 4.0).abs() < 1e-12, "{at_rest}");
        assert!((fn_hz - 1.22).abs() < 0.01, "{fn_hz}");
    }
}
