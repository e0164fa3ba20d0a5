//! The whole tail as virtual springs on the swim wave: a finforced configuration whose four
//! links are springs with their rest points on the travelling wave (`x0 = "swim"`), each
//! stiffness a factor of a base stiffness chosen by a [`StiffnessRule`] (the link's resonant
//! stiffness at the swim frequency, [`resonant_ks`], or the stiffer of that and the softest
//! spring predicted to keep the rod within the soft limit); and the same wave swum in
//! position mode, for comparison. Built on the example configuration and run by
//! [`super::config_run`] (the daemon's tail controller). Off the control path.

use std::path::Path;

use serde::Serialize;

use super::config_run::{run_config, LinkFigures};
use super::output::OutputError;
use super::sweep::{par_map, SweepError};
use super::SimError;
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

/// What a whole-tail spring's stiffness is a factor of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StiffnessRule {
    /// The link's [`resonant_ks`] at the swim frequency.
    Resonant,
    /// The stiffer of the factor times the link's [`resonant_ks`] and the softest spring
    /// predicted to keep its rod within the soft limit on the wave beside the other springs
    /// (`Config::softest_spring_within`, every spring free on the chain): resonant where the
    /// wave leaves it room, stiffened where resonance would swing it into its stops (the light
    /// aft links, whose wave is the largest); as resonant where no spring up to
    /// `safety.ks_max_n_per_m` is predicted within.
    Within,
}

impl StiffnessRule {
    /// Every rule, in its command-line order.
    pub const ALL: [Self; 2] = [Self::Within, Self::Resonant];

    /// Its command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Resonant => "resonant",
            Self::Within => "within",
        }
    }

    /// The rule of a name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == s)
    }
}

/// `base` with the whole-tail wave at `freq_hz` and every link in `mode`: for
/// [`LinkMode::Spring`], `arc` springs on the wave with the whole-chain observer's coupling
/// (no position link beside them), link `n` at `factor` times its `rule`'s stiffness, or at
/// `safety.ks_max_n_per_m` where that is stiffer than allowed (the heavy root link's resonant
/// stiffness passes it above about 1.1 Hz); for [`LinkMode::Position`], the position links of
/// `base` on the same wave.
pub fn tail_config(
    base: &Config,
    plant: &PlantParams,
    mode: LinkMode,
    freq_hz: f64,
    (factor, rule): (f64, StiffnessRule),
) -> Config {
    let mut cfg = base.clone();
    cfg.swim.freq_hz = freq_hz;
    cfg.swim.amp_deg = TAIL_AMP_DEG;
    for l in &mut cfg.link {
        l.mode = mode;
        if mode == LinkMode::Spring {
            l.controller = crate::control::force::ControllerKind::Arc;
            l.x0 = RestPoint::Swim;
            l.x0_mm = 0.0;
            l.x0_amp_mm = 0.0;
            l.x0_freq_hz = 0.0;
            l.allow_past_soft_limit = false;
        }
    }
    if mode == LinkMode::Spring {
        cfg.coupling_feedforward = true;
        let top = base.safety.ks_max_n_per_m;
        for (n, l) in cfg.link.iter_mut().enumerate() {
            l.ks_n_per_m = (factor * resonant_ks(plant, n, freq_hz)).min(top);
        }
        if rule == StiffnessRule::Within {
            stiffen_within(&mut cfg, plant);
        }
    }
    cfg
}

/// Raise each spring of `cfg` to the softest predicted to keep its rod within the soft limit
/// beside the others as they are, where that is stiffer, until none moves (each pass can
/// only stiffen, on a grid of 1000 N/m, so it ends); a link with none within keeps its own.
fn stiffen_within(cfg: &mut Config, plant: &PlantParams) {
    for _ in 0..8 {
        let mut moved = false;
        // from the tip, whose swing is the largest, to the root
        for n in (0..N_LINKS).rev() {
            if let Some(k) = cfg.softest_spring_within(plant, n) {
                if k > cfg.link[n].ks_n_per_m {
                    cfg.link[n].ks_n_per_m = k;
                    moved = true;
                }
            }
        }
        if !moved {
            return;
        }
    }
}

/// One whole-tail run: every link a spring at `factor` times its resonant stiffness, or every
/// link in position mode (`factor` `None`), on the wave at `freq_hz`.
#[derive(Debug, Clone, Serialize)]
pub struct TailPoint {
    /// `spring` or `position`.
    pub mode: &'static str,
    /// The stiffness factor (springs).
    pub factor: Option<f64>,
    /// What it is a factor of (springs).
    pub rule: Option<StiffnessRule>,
    /// Swim frequency, Hz.
    pub freq_hz: f64,
    /// Each link's stiffness, N/m (springs; 0 in position mode).
    pub ks_n_per_m: [f64; N_LINKS],
    /// Each link's figures (`finsim config`'s).
    pub links: [LinkFigures; N_LINKS],
    /// The four links' mean mechanical power, W.
    pub mech_w: f64,
    /// The four links' mean hydraulic power drawn, W.
    pub hydraulic_w: f64,
    /// `mech_w / hydraulic_w`.
    pub efficiency: f64,
    /// The run stayed bounded.
    pub stable: bool,
}

/// Each point's figures start after this, s.
pub const SETTLE_S: f64 = 5.0;

/// One point of the whole-tail grid, as `finsim config` runs it.
fn run_point(
    base: &Config,
    plant: &PlantParams,
    (mode, factor, freq_hz): (LinkMode, f64, f64),
    (rule, periods, seed): (StiffnessRule, u32, u64),
) -> Result<TailPoint, SimError> {
    let cfg = tail_config(base, plant, mode, freq_hz, (factor, rule));
    let r = run_config(
        &cfg,
        SETTLE_S + f64::from(periods) / freq_hz,
        SETTLE_S,
        seed,
    )?;
    let mech_w: f64 = r.links.iter().map(|l| l.mean_mech_w).sum();
    let hydraulic_w: f64 = r.links.iter().map(|l| l.mean_hydraulic_w).sum();
    let spring = mode == LinkMode::Spring;
    Ok(TailPoint {
        mode: mode.name(),
        factor: spring.then_some(factor),
        rule: spring.then_some(rule),
        freq_hz,
        ks_n_per_m: std::array::from_fn(|n| if spring { cfg.link[n].ks_n_per_m } else { 0.0 }),
        links: r.links,
        mech_w,
        hydraulic_w,
        efficiency: mech_w / hydraulic_w.max(1e-12),
        stable: r.stable,
    })
}

/// The whole tail over `factors` (of `rule`'s stiffness) x `freqs` as springs, and at each
/// frequency in position mode, each judged over `periods` whole swim periods after
/// [`SETTLE_S`], on `jobs` threads; `progress(done, total)` after each point.
pub fn run_tail_grid(
    base: &Config,
    plant: &PlantParams,
    (factors, rule): (&[f64], StiffnessRule),
    freqs: &[f64],
    periods: u32,
    jobs: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<TailPoint>, SweepError> {
    let mut grid: Vec<(LinkMode, f64, f64)> = factors
        .iter()
        .flat_map(|&k| freqs.iter().map(move |&f| (LinkMode::Spring, k, f)))
        .collect();
    grid.extend(freqs.iter().map(|&f| (LinkMode::Position, 1.0, f)));
    par_map(&grid, jobs, progress, |&p| {
        run_point(base, plant, p, (rule, periods, 1)).map_err(|err| SweepError::Point {
            ks_n_per_m: p.1,
            freq_hz: p.2,
            err,
        })
    })
}

/// The spring points' four heat maps (the worst link's tracking error, the tail's mechanical
/// power, its net work per swim cycle, its efficiency) over factor x frequency, as
/// `finsim sweep` draws a link's; the factors are in `factors`, the frequencies `freqs`.
pub fn write_tail_maps(
    points: &[TailPoint],
    factors: &[f64],
    freqs: &[f64],
    path: &Path,
) -> Result<(), OutputError> {
    let cells: Vec<super::sweep::Point> = points
        .iter()
        .filter(|p| p.factor.is_some())
        .map(|p| super::sweep::Point {
            ks_n_per_m: p.factor.unwrap_or(f64::NAN),
            freq_hz: p.freq_hz,
            rms_error_pct: worst_error_pct(p),
            mean_mech_w: p.mech_w,
            work_per_cycle_j: p.mech_w / p.freq_hz,
            returned_per_cycle_j: 0.0,
            mean_hydraulic_w: p.hydraulic_w,
            efficiency: p.efficiency,
            periods: 0,
            saturation_fraction: 0.0,
            stable: p.stable,
        })
        .collect();
    let axes = super::sweep::Axes {
        x: factors,
        x_desc: "stiffness, x each link's resonant m_eff (2 pi f)^2",
        freq: freqs,
    };
    super::sweep::write_grid_maps(
        &cells,
        &axes,
        None,
        "finsim sweep --tail: every link an arc spring on the swim wave (tracking: the worst link's)",
        path,
    )
}

/// The largest of the four links' RMS force error, % of its RMS reference.
pub fn worst_error_pct(p: &TailPoint) -> f64 {
    p.links
        .iter()
        .map(|l| l.rms_error_pct.unwrap_or(f64::NAN))
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The grid as CSV: one row a point, each link's figures side by side.
pub fn write_tail_csv(points: &[TailPoint], path: &Path) -> Result<(), OutputError> {
    use std::io::Write;
    let io = |source| OutputError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut w = std::io::BufWriter::new(std::fs::File::create_new(path).map_err(io)?);
    let mut head = "mode,factor,rule,freq_hz,mech_w,hydraulic_w,efficiency,stable".to_string();
    for n in 1..=N_LINKS {
        head += &format!(
            ",ks{n}_n_per_m,err{n}_pct,wave{n}_pct,soft{n}_fraction,sat{n}_fraction,mech{n}_w,\
             hydraulic{n}_w"
        );
    }
    writeln!(w, "{head}").map_err(io)?;
    for p in points {
        let mut row = format!(
            "{},{},{},{},{:.6},{:.6},{:.6},{}",
            p.mode,
            p.factor.map_or(String::new(), |f| f.to_string()),
            p.rule.map_or("", |r| r.name()),
            p.freq_hz,
            p.mech_w,
            p.hydraulic_w,
            p.efficiency,
            p.stable
        );
        for (n, l) in p.links.iter().enumerate() {
            row += &format!(
                ",{:.1},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
                p.ks_n_per_m[n],
                l.rms_error_pct.unwrap_or(f64::NAN),
                l.wave_error_pct.unwrap_or(f64::NAN),
                l.soft_limit_fraction,
                l.saturation_fraction,
                l.mean_mech_w,
                l.mean_hydraulic_w
            );
        }
        writeln!(w, "{row}").map_err(io)?;
    }
    w.flush().map_err(io)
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
    fn the_grid_runs_every_point_and_position_mode_at_each_frequency() {
        let base = Config::example();
        let p = presets::load(&base.plant).unwrap();
        let axis = (&[0.5, 2.0][..], StiffnessRule::Resonant);
        let pts = run_tail_grid(&base, &p, axis, &[1.0, 2.0], 2, 2, &|_, _| {}).unwrap();
        assert_eq!(pts.len(), 6);
        assert_eq!(pts.iter().filter(|p| p.mode == "position").count(), 2);
        for pt in &pts {
            assert!(pt.stable && pt.hydraulic_w > 0.0, "{pt:?}");
            // every link moves on the wave: a reference that moves, and hydraulic power drawn
            for l in &pt.links {
                assert!(l.rms_reference > 0.0 && l.mean_hydraulic_w > 0.0, "{pt:?}");
            }
        }
        // the springs are built as the rule says, held to the configuration's stiffest
        let s = &pts[0];
        for n in 0..N_LINKS {
            let want = (0.5 * resonant_ks(&p, n, 1.0)).min(base.safety.ks_max_n_per_m);
            assert_eq!(s.ks_n_per_m[n], want);
        }
    }

    #[test]
    fn a_tail_configuration_validates_and_builds() {
        let base = Config::example();
        let p = presets::load(&base.plant).unwrap();
        for mode in [LinkMode::Spring, LinkMode::Position] {
            let c = tail_config(&base, &p, mode, 1.0, (1.0, StiffnessRule::Within));
            c.validate().unwrap();
            assert!(c.link.iter().all(|l| l.mode == mode));
        }
    }

    #[test]
    fn the_within_rule_stiffens_only_the_springs_resonance_would_swing_too_far() {
        let base = Config::example();
        let p = presets::load(&base.plant).unwrap();
        let rule = |r| tail_config(&base, &p, LinkMode::Spring, 1.0, (1.0, r));
        let (resonant, within) = (rule(StiffnessRule::Resonant), rule(StiffnessRule::Within));
        assert!(within.coupling_feedforward && resonant.coupling_feedforward);
        // never softer than resonant; stiffer where the prediction finds a spring within the
        // soft limit that is
        for n in 0..N_LINKS {
            let (r, w) = (resonant.link[n].ks_n_per_m, within.link[n].ks_n_per_m);
            assert!(w >= r, "link {}: {w} < {r}", n + 1);
            // stiffened to exactly the softest within, beside the others as they ended
            if w > r {
                assert_eq!(
                    within.softest_spring_within(&p, n),
                    Some(w),
                    "link {}",
                    n + 1
                );
            }
        }
        within.refuse_swing().unwrap();
        // at 1 Hz: the tip, whose wave is the largest
        assert!(within.link[3].ks_n_per_m > resonant.link[3].ks_n_per_m);
    }

    /// `cfg` with every link's estimates of Be and Kt scaled, the plant unchanged.
    fn estimates_off(mut cfg: Config, plant: &PlantParams, be: f64, kt: f64) -> Config {
        for (n, l) in cfg.link.iter_mut().enumerate() {
            let mut e = crate::control::design::nominal_estimates(plant, n);
            e.bulk_modulus_pa *= be;
            e.kt *= kt;
            l.estimates = Some(crate::control::model::LinkEstimates::hydraulic(e));
        }
        cfg
    }

    #[test]
    fn the_whole_tail_of_springs_holds_each_at_1_hz_with_the_estimates_off() {
        // the goal: every link's RMS force error within 1 % of its RMS reference or 1 N, no
        // soft-limit contact, saturation at most 1 % of cycles (docs/control.md's table)
        let base = Config::example();
        let p = presets::load(&base.plant).unwrap();
        let tail = tail_config(
            &base,
            &p,
            LinkMode::Spring,
            1.0,
            (2.0, StiffnessRule::Within),
        );
        for (be, kt) in [(1.0, 1.0), (0.5, 0.7), (1.5, 1.3)] {
            let cfg = estimates_off(tail.clone(), &p, be, kt);
            let r = run_config(&cfg, 15.0, 5.0, 1).unwrap();
            assert!(r.stable, "Be x{be}, Kt x{kt}");
            for (n, l) in r.links.iter().enumerate() {
                let what = format!("Be x{be}, Kt x{kt}, link {}: {l:?}", n + 1);
                assert!(l.rms_error <= (0.01 * l.rms_reference).max(1.0), "{what}");
                assert!(
                    l.soft_limit_fraction == 0.0 && l.saturation_fraction <= 0.01,
                    "{what}"
                );
                assert!(l.fault.is_none(), "{what}");
            }
        }
    }
}
