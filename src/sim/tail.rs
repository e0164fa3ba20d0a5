//! The whole tail as virtual springs on the swim wave: a finforced configuration whose four
//! links are springs with their rest points on the travelling wave (`x0 = "swim"`), each
//! stiffness a factor of the link's resonant stiffness at the swim frequency
//! ([`resonant_ks`]); and the same wave swum in position mode, for comparison. Built on the
//! example configuration and run by [`super::config_run`] (the daemon's tail controller).
//! Off the control path.

use crate::contract::LinkMode;
use crate::control::spring::RestPoint;
use crate::daemon::config::Config;
use crate::model::{PlantParams, N_LINKS};

/// The whole tail's wave: the example's (`systemd/finforced.toml`), with link 3, a spring
/// there, given the amplitude between its neighbours', deg.
pub const TAIL_AMP_DEG: [f64; N_LINKS] = [4.0, 6.0, 8.0, 12.0];

/// The stiffness that makes link `n`'s spring resonate with its load at `freq_hz`,
/// `Ks = m_eff (2 pi f)^2`, N/m, `m_eff` the load's inertia at the piston with the tail
/// straight (the chain's aft inertia and added water, [`PlantParams::meff`]).
pub fn resonant_ks(plant: &PlantParams, n: usize, freq_hz: f64) -> f64 {
    let w = std::f64::consts::TAU * freq_hz;
    plant.meff(n) * w * w
}

/// `base` with the whole-tail wave at `freq_hz` and every link in `mode`: for
/// [`LinkMode::Spring`], `arc` springs on the wave, link `n` at `factor` times its
/// [`resonant_ks`], or at `safety.ks_max_n_per_m` where that is stiffer than allowed (the
/// heavy root link's resonant stiffness passes it above about 1 Hz);
/// for [`LinkMode::Position`], the position links of `base` on the same wave.
pub fn tail_config(
    base: &Config,
    plant: &PlantParams,
    mode: LinkMode,
    freq_hz: f64,
    factor: f64,
) -> Config {
    let mut cfg = base.clone();
    cfg.swim.freq_hz = freq_hz;
    cfg.swim.amp_deg = TAIL_AMP_DEG;
    for (n, l) in cfg.link.iter_mut().enumerate() {
        l.mode = mode;
        if mode == LinkMode::Spring {
            l.controller = crate::control::force::ControllerKind::Arc;
            l.ks_n_per_m =
                (factor * resonant_ks(plant, n, freq_hz)).min(base.safety.ks_max_n_per_m);
            l.x0 = RestPoint::Swim;
            l.x0_mm = 0.0;
            l.x0_amp_mm = 0.0;
            l.x0_freq_hz = 0.0;
            l.allow_past_soft_limit = false;
        }
    }
    cfg
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::presets;

    #[test]
    fn the_resonant_stiffness_puts_the_resonance_at_the_frequency() {
        let p = presets::vcuuv();
        for n in 0..N_LINKS {
            let ks = resonant_ks(&p, n, 1.5);
            let f = (ks / p.meff(n)).sqrt() / std::f64::consts::TAU;
            assert!((f - 1.5).abs() < 1e-12, "link {}: {f}", n + 1);
        }
    }

    #[test]
    fn a_tail_configuration_validates_and_builds() {
        let base = Config::example();
        let p = presets::load(&base.plant).unwrap();
        for mode in [LinkMode::Spring, LinkMode::Position] {
            let c = tail_config(&base, &p, mode, 1.0, 1.0);
            c.validate().unwrap();
            assert!(c.link.iter().all(|l| l.mode == mode));
        }
    }
}
