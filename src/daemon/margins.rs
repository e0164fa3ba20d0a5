//! A configuration's loops as [`crate::control::chain_margin`] sees them, and their margins
//! on the plant description the configuration names: position mode's PID or its loop over
//! `arc`, a spring's stiffness, a force loop without one, an experiment's hold, a closed
//! valve (a link in an experiment as its hold, even after the experiment). Used by `finsim
//! margins` and the control report. The loop over `arc` and the springs are modelled as
//! force loops one period behind their reference; the damping and integral terms of the loop
//! over `arc` also pass `arc`'s own error dynamics, which this leaves out, so their margins
//! are the optimistic side and the ringing check (`sim::ringing`) is the evidence. Off the
//! real-time path.

use super::config::Config;
use super::link::LinkParams;
use super::params::{BuildError, Params};
use crate::contract::LinkMode;
use crate::control::chain_margin::{margins, ChainMargins, Loop};
use crate::model::{presets, N_LINKS};

/// One built link's loop.
pub fn link_loop(p: &LinkParams, dt: f64) -> Loop {
    let velocity_hz = p
        .velocity
        .cutoff_hz
        .unwrap_or(1.0 / (std::f64::consts::PI * dt));
    let force = |k: f64, d: f64, ki: f64| Loop::Force {
        k,
        d,
        ki,
        velocity_hz,
        lag_s: dt,
    };
    match (p.mode, &p.position) {
        (LinkMode::Off, _) => Loop::Locked,
        (LinkMode::Ident, _) => Loop::Valve(p.hold),
        (LinkMode::Position, None) => Loop::Valve(p.pid),
        (LinkMode::Position, Some(pl)) => force(pl.ctl.kp, pl.ctl.kd, pl.ctl.ki),
        (LinkMode::Spring, _) => force(p.spring.ks_n_per_m, 0.0, 0.0),
        (LinkMode::Force, _) => force(0.0, 0.0, 0.0),
    }
}

/// The loops of built parameters.
pub fn loops(p: &Params) -> [Loop; N_LINKS] {
    std::array::from_fn(|n| link_loop(&p.links[n], p.dt))
}

/// The margins of `cfg`'s loops on its plant description.
pub fn config_margins(cfg: &Config) -> Result<ChainMargins, BuildError> {
    let p = Params::build(cfg)?;
    let plant = presets::load(&cfg.plant)?;
    Ok(margins(&plant, &loops(&p), p.dt))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> Config {
        Config::from_toml(include_str!("../../systemd/finforced.toml"), "x.toml").unwrap()
    }

    #[test]
    fn the_examples_loops_are_stable_with_a_margin_on_every_link() {
        let m = config_margins(&example()).unwrap();
        assert!(m.stable, "{m:?}");
        for (n, g) in m.gain_margin.iter().enumerate() {
            // every link runs a loop with gain: position over arc on 1, 2, 4, a spring on 3
            let g = g.unwrap_or_else(|| panic!("link {}: {m:?}", n + 1));
            assert!(g > 2.0, "link {}: gain margin {g}", n + 1);
        }
    }

    #[test]
    fn the_pid_position_loops_are_unstable_past_the_overlap() {
        let mut c = example();
        for l in &mut c.link {
            if l.mode == LinkMode::Position {
                l.position_hz = 0.0;
            }
        }
        let m = config_margins(&c).unwrap();
        assert!(!m.stable && m.least_damped.damping < 0.0, "{m:?}");
        // links 1 and 4 by themselves too; link 3's spring alone is stable
        for n in [0, 3] {
            assert!(m.alone[n].is_some_and(|g| g < 1.0), "link {}: {m:?}", n + 1);
        }
        assert!(m.alone[2].is_none_or(|g| g > 1.0), "{m:?}");
    }
}
