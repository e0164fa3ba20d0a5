//! Settings that pass validation but leave the envelope finforce was measured in
//! (docs/control.md). They are not errors: a researcher may mean to go there, so the daemon
//! runs them and says so. `finforced --check-config` prints them, finforced logs each one
//! that a start, a reload or a command brings in, and finctl's reply to that command carries
//! it. Built off the control thread (allocates, and reads a plant file if the configuration
//! names one).

use std::fmt;

use super::config::Config;
use crate::contract::LinkMode;
use crate::control::swing::{spring_swing, tail_swing, Motion, RestWave};
use crate::model::{presets, PlantParams, N_LINKS};

/// The fastest swim position mode was measured to follow (docs/control.md, the position
/// section): at 1 and 2 Hz every link meets 3 % but link 4 at 2 Hz (4.8 %); all four swimming at
/// 2.5 / 3 Hz missed by 22-57 % / 37-98 %, stable but not tracking.
pub const SWIM_TRACKED_MAX_HZ: f64 = 2.0;

/// One setting outside the measured envelope.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Advisory {
    /// A spring whose rod is predicted to swing past the soft position limit: its rest-position
    /// wave drives its load near their joint resonance (docs/control.md: link 2 at its own
    /// scale, 1.0 Hz, resonates at 1.06 Hz and hits its end stops), or the swimming links'
    /// accelerations push it through the chain (the example's 20 kN/m spring beside the swim:
    /// 24 mm predicted, its end stops in the simulator).
    SpringSwingsPastSoftLimit {
        /// The link, 1-4.
        link: usize,
        /// `ks_n_per_m`, N/m.
        ks_n_per_m: f64,
        /// The rest point's frequency: `x0_freq_hz`, or `swim.freq_hz` on the swim wave, Hz.
        x0_freq_hz: f64,
        /// The rest point follows the swim wave (`x0 = "swim"`).
        rest_on_swim: bool,
        /// The spring and load's natural frequency, `sqrt(Ks / m) / 2 pi`, Hz.
        natural_hz: f64,
        /// The predicted rod swing about its rest position plus the offset with the other
        /// links still, mm.
        still_mm: f64,
        /// The same beside the swim of the position links in `swimming` (equal to `still_mm`
        /// when none swims), mm.
        swing_mm: f64,
        /// The swimming position links, bit `n` for link `n + 1`.
        swimming: u8,
        /// The softest `ks_n_per_m` from this one up to `safety.ks_max_n_per_m` whose predicted
        /// swing stays within the limit, and every stiffer one's too (`None`: none does), N/m.
        ks_within_n_per_m: Option<f64>,
        /// `safety.soft_position_limit_mm`, mm.
        limit_mm: f64,
    },
    /// The coupling feedforward on, with spring or force links on `arc` beside position links
    /// on their loop over `arc` (`position_hz` > 0): measured to feed an oscillation through
    /// them (docs/control.md, the position section's "coupling feedforward on" rows).
    CouplingBesidePositionLoop {
        /// The spring and force links on `arc`, bit `n` for link `n + 1`.
        force_links: u8,
        /// The position links on the loop over `arc`, bit `n` for link `n + 1`.
        position_links: u8,
    },
    /// Position links swim faster than position mode was measured to follow.
    SwimFasterThanTracked {
        /// `swim.freq_hz`, Hz.
        freq_hz: f64,
        /// The position links that swim (a non-zero amplitude), bit `n` for link `n + 1`.
        links: u8,
    },
}

impl fmt::Display for Advisory {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::SpringSwingsPastSoftLimit { .. } => self.write_swing(f),
            Self::CouplingBesidePositionLoop {
                force_links,
                position_links,
            } => write!(
                f,
                "coupling_feedforward = true with {} on arc beside {} on the position loop over arc \
                 (position_hz > 0): measured to feed an oscillation through them (the example with \
                 its spring at 60 kN/m: 4.7-27 % RMS error on every link, 0.1-1.0 % with it off, \
                 docs/control.md); it helps a spring or force link beside neighbours on the PID",
                links_named(force_links),
                links_named(position_links)
            ),
            Self::SwimFasterThanTracked { freq_hz, links } => write!(
                f,
                "swim.freq_hz = {freq_hz} Hz is above {SWIM_TRACKED_MAX_HZ} Hz, the fastest swim \
                 position mode was measured to follow; {} will lag it (2.5-3 Hz: 22-98 % RMS \
                 error, docs/control.md)",
                links_named(links)
            ),
        }
    }
}

impl Advisory {
    /// A spring predicted past the soft limit: what to do first, then why.
    fn write_swing(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let Self::SpringSwingsPastSoftLimit {
            link,
            ks_n_per_m,
            x0_freq_hz,
            rest_on_swim,
            natural_hz,
            still_mm,
            swing_mm,
            swimming,
            ks_within_n_per_m,
            limit_mm,
        } = *self
        else {
            return Ok(());
        };
        // what to do first: a finctl reply carries the first 240 bytes
        write!(
            f,
            "link {link}: the spring (ks_n_per_m = {ks_n_per_m} N/m) is predicted to \
             swing to {swing_mm:.1} mm"
        )?;
        if swimming != 0 {
            write!(f, " beside the swim of {}", links_named(swimming))?;
        } else {
            write!(f, " with the other links still")?;
        }
        write!(f, ", past the {limit_mm} mm soft limit; ")?;
        match ks_within_n_per_m {
            Some(ks) => write!(f, "ks_n_per_m >= {ks:.0} N/m keeps it within")?,
            None => write!(f, "no spring up to safety.ks_max_n_per_m keeps it within")?,
        }
        write!(f, " (")?;
        if swimming != 0 {
            write!(
                f,
                "{still_mm:.1} mm with them still, their accelerations pushing it \
                 through the chain; "
            )?;
        }
        let driven = if rest_on_swim {
            "on the swim wave at swim.freq_hz"
        } else {
            "driven at x0_freq_hz"
        };
        write!(
            f,
            "the spring and its load resonate at {natural_hz:.2} Hz, x0 {driven} = \
             {x0_freq_hz} Hz; past the limit the valve stops driving out and the spring is \
             not held)"
        )
    }
}

/// `link 3` or `links 1, 2, 4` from a mask, bit `n` for link `n + 1`.
fn links_named(mask: u8) -> String {
    let named: Vec<String> = (0..N_LINKS)
        .filter(|n| mask & (1 << n) != 0)
        .map(|n| (n + 1).to_string())
        .collect();
    let s = if named.len() > 1 { "s" } else { "" };
    format!("link{s} {}", named.join(", "))
}

/// A spring finforced does not run: predicted past the soft limit, and not allowed there.
#[derive(Debug, Clone, PartialEq)]
pub struct SwingRefused(pub Advisory);

impl std::fmt::Display for SwingRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let link = match self.0 {
            Advisory::SpringSwingsPastSoftLimit { link, .. } => link,
            _ => 0,
        };
        write!(
            f,
            "refused: {}. To run it anyway, say so in the configuration: link {link}'s \
             allow_past_soft_limit = true",
            self.0
        )
    }
}

impl std::error::Error for SwingRefused {}

impl Config {
    /// What in this (valid) configuration leaves the measured envelope; empty when nothing.
    /// The shortest first: a `finctl` reply carries as many as its 240 bytes hold (finforced's
    /// log has every one whole).
    pub fn advisories(&self) -> Vec<Advisory> {
        let mut out = Vec::new();
        let swimming = self.swimming();
        if swimming != 0 && self.swim.freq_hz > SWIM_TRACKED_MAX_HZ {
            out.push(Advisory::SwimFasterThanTracked {
                freq_hz: self.swim.freq_hz,
                links: swimming,
            });
        }
        if let Some(a) = self.coupling_advisory() {
            out.push(a);
        }
        if let Ok(plant) = presets::load(&self.plant) {
            out.extend(self.spring_advisories(&plant));
        }
        out
    }

    /// The coupling feedforward beside position links on their loop over `arc`.
    fn coupling_advisory(&self) -> Option<Advisory> {
        if !self.coupling_feedforward {
            return None;
        }
        let mask = |f: &dyn Fn(&super::config::LinkConfig) -> bool| {
            (0..N_LINKS)
                .filter(|&n| f(&self.link[n]))
                .fold(0u8, |m, n| m | (1 << n))
        };
        let force_links = mask(&|l| {
            matches!(l.mode, LinkMode::Spring | LinkMode::Force)
                && l.controller == crate::control::force::ControllerKind::Arc
        });
        let position_links = mask(&|l| l.mode == LinkMode::Position && l.position_hz > 0.0);
        (force_links != 0 && position_links != 0).then_some(Advisory::CouplingBesidePositionLoop {
            force_links,
            position_links,
        })
    }

    /// The position links that swim (a non-zero amplitude), bit `n` for link `n + 1`.
    fn swimming(&self) -> u8 {
        (0..N_LINKS)
            .filter(|&n| self.link[n].mode == LinkMode::Position && self.swim.amp_deg[n] > 0.0)
            .fold(0u8, |m, n| m | (1 << n))
    }

    /// The links that move on the swim wave: the swimming position links, and the springs
    /// whose rest point follows it (nearly the wave, pushing their neighbours alike).
    fn on_wave(&self) -> u8 {
        (0..N_LINKS)
            .filter(|&n| {
                let l = &self.link[n];
                l.x0 == crate::control::spring::RestPoint::Swim
                    && l.spring_runs()
                    && self.swim.amp_deg[n] > 0.0
            })
            .fold(self.swimming(), |m, n| m | (1 << n))
    }

    /// The spring links predicted to swing past the soft limit on `plant`, with the other
    /// links still or beside the swim.
    fn spring_advisories(&self, plant: &PlantParams) -> Vec<Advisory> {
        let limit_mm = self.safety.soft_position_limit_mm;
        let swimming = self.on_wave();
        (0..N_LINKS.min(plant.links.len()))
            // a spring now, or the spring an experiment hands over to when it ends
            .filter(|&n| self.link[n].spring_runs())
            .filter_map(|n| {
                let l = &self.link[n];
                let rw = l.rest_wave(n, &self.swim, plant.links[n].ka_rad_per_m);
                let still =
                    |ks: f64| spring_swing(plant, n, ks, rw.x0_mm, rw.x0_amp_mm, rw.x0_freq_hz);
                let swing = |ks: f64| self.predicted_swing(plant, n, ks);
                let (still_mm, natural_hz) = still(l.ks_n_per_m);
                let swing_mm = swing(l.ks_n_per_m);
                // a prediction that is not a number is not within the limit either
                (swing_mm > limit_mm || swing_mm.is_nan()).then(|| {
                    Advisory::SpringSwingsPastSoftLimit {
                        link: n + 1,
                        ks_n_per_m: l.ks_n_per_m,
                        x0_freq_hz: rw.x0_freq_hz,
                        rest_on_swim: l.x0 == crate::control::spring::RestPoint::Swim,
                        natural_hz,
                        still_mm,
                        swing_mm,
                        // a spring link is not among the swimming (position) links
                        swimming,
                        ks_within_n_per_m: self
                            .ks_within(l.ks_n_per_m, &|ks| swing(ks) <= limit_mm),
                        limit_mm,
                    }
                })
            })
            .collect()
    }

    /// Link `n`'s predicted rod swing, mm, were its spring `ks` N/m (its rest point as
    /// configured, the other links moving as configured: every spring free on the chain, the
    /// swimming position links on their wave, the rest still): the larger of that and the
    /// swing with the others held still, for the swim may also stop, or cancel part of the
    /// wave.
    fn predicted_swing(&self, plant: &PlantParams, n: usize, ks: f64) -> f64 {
        let rest = |j: usize| self.link[j].rest_wave(j, &self.swim, plant.links[j].ka_rad_per_m);
        let rw = RestWave {
            ks_n_per_m: ks,
            ..rest(n)
        };
        let swimming = self.swimming();
        let motions: [Motion; N_LINKS] = std::array::from_fn(|j| {
            if j == n {
                Motion::Spring(rw)
            } else if self.link[j].spring_runs() {
                Motion::Spring(rest(j))
            } else if swimming & (1 << j) != 0 {
                Motion::Prescribed {
                    amp_m: self.swim.amp_deg[j].to_radians() / plant.links[j].ka_rad_per_m,
                    freq_hz: self.swim.freq_hz,
                    lag_rad: self.swim.phase_deg[j].to_radians(),
                }
            } else {
                Motion::STILL
            }
        });
        let still = spring_swing(plant, n, ks, rw.x0_mm, rw.x0_amp_mm, rw.x0_freq_hz).0;
        let joint = tail_swing(plant, &motions)[n];
        // a prediction that is not a number stays one (f64::max would drop it)
        if joint.is_nan() || still.is_nan() {
            f64::NAN
        } else {
            joint.max(still)
        }
    }

    /// The softest spring on link `n`, N/m (a whole 1000 N/m, at most
    /// `safety.ks_max_n_per_m`), predicted to keep its rod within the soft limit with its rest
    /// point and the other links as configured; `None` when even the stiffest is not.
    pub fn softest_spring_within(&self, plant: &PlantParams, n: usize) -> Option<f64> {
        let limit_mm = self.safety.soft_position_limit_mm;
        self.ks_within(1.0, &|ks| self.predicted_swing(plant, n, ks) <= limit_mm)
    }

    /// The softest stiffness from `ks` up to `safety.ks_max_n_per_m`, on a grid of 1 % steps,
    /// from which every stiffer grid point passes `within`; `None` when the stiffest does not.
    fn ks_within(&self, ks: f64, within: &dyn Fn(f64) -> bool) -> Option<f64> {
        let top = self.safety.ks_max_n_per_m;
        let mut k = top;
        let mut found = None;
        while k >= ks.max(1.0) && within(k) {
            found = Some(k);
            k /= 1.01;
        }
        // round up to a figure an operator types: 1000 N/m
        found.map(|k| ((k / 1000.0).ceil() * 1000.0).min(top))
    }

    /// The first spring predicted to swing past the soft position limit whose link does not
    /// say `allow_past_soft_limit = true`: finforced refuses to run it.
    pub fn refuse_swing(&self) -> Result<(), SwingRefused> {
        let plant = match presets::load(&self.plant) {
            Ok(p) => p,
            Err(_) => return Ok(()), // validate() names an unknown plant
        };
        match self.spring_advisories(&plant).into_iter().find(|a| {
            matches!(a, Advisory::SpringSwingsPastSoftLimit { link, .. }
                if !self.link[link - 1].allow_past_soft_limit)
        }) {
            Some(a) => Err(SwingRefused(a)),
            None => Ok(()),
        }
    }

    /// The advisories of `self` that the `before` configuration did not have (a changed value
    /// counts as new): what a change brings in.
    pub fn advisories_since(&self, before: &Config) -> Vec<Advisory> {
        let old = before.advisories();
        self.advisories()
            .into_iter()
            .filter(|a| !old.contains(a))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::swing::{load_response, spring_swing_beside, swim_coupling};
    use crate::model::LoadParams;
    use nalgebra::Complex;

    type Complex64 = Complex<f64>;

    fn example() -> Config {
        Config::from_toml(include_str!("../../systemd/finforced.toml"), "t.toml").unwrap()
    }

    #[test]
    fn a_spring_an_experiment_hands_over_to_is_refused_and_a_free_rod_is_predicted() {
        let mut c = example();
        c.link[2].allow_past_soft_limit = false;
        assert!(
            c.refuse_swing().is_err(),
            "the example's spring, not allowed"
        );
        c.link[2].mode = LinkMode::Ident;
        c.link[2].ident = Some(crate::daemon::ident::IdentConfig {
            then: LinkMode::Spring,
            ..crate::daemon::ident::IdentConfig::default()
        });
        let e = c.refuse_swing().unwrap_err().to_string();
        assert!(
            e.contains("link 3") && e.contains("allow_past_soft_limit"),
            "{e}"
        );
        c.link[2].allow_past_soft_limit = true;
        assert_eq!(c.refuse_swing(), Ok(()));
        // no stiffness beside the swim: the free load's swing, not none
        let plant = presets::load(&c.plant).unwrap();
        let free = RestWave {
            ks_n_per_m: 0.0,
            x0_amp_mm: 0.0,
            ..c.link[2].rest_wave(2, &c.swim, plant.links[2].ka_rad_per_m)
        };
        let swing = spring_swing_beside(&plant, 2, &free, &c.swim, c.swimming());
        assert!(swing.is_finite() && swing > 1.0, "{swing}");
        // and nothing pushing it: no motion
        assert_eq!(spring_swing(&plant, 2, 0.0, 0.0, 0.0, 0.0).0, 0.0);
    }

    /// The example with its spring at 60 kN/m, as `tools/demo` sets it live.
    fn inside() -> Config {
        let mut c = example();
        c.link[2].ks_n_per_m = 60_000.0;
        c
    }

    /// The example with link 3 off: only the position links, for the swim's own advisories.
    fn swim_only() -> Config {
        let mut c = example();
        c.link[2].mode = LinkMode::Off;
        c
    }

    #[test]
    fn the_examples_soft_spring_beside_the_swim_is_named_and_at_60_kn_m_it_is_inside() {
        let a = example().advisories();
        assert_eq!(a.len(), 1, "{a:?}");
        let Advisory::SpringSwingsPastSoftLimit {
            link,
            still_mm,
            swing_mm,
            swimming,
            ks_within_n_per_m,
            ..
        } = a[0]
        else {
            panic!("{a:?}");
        };
        // 9.1 mm with the other links still, 24 mm beside links 1, 2 and 4 swimming (in the
        // simulator the rod reaches its 15 mm end stops)
        assert_eq!((link, swimming), (3, 0b1011));
        assert!((still_mm - 9.13).abs() < 0.05, "{still_mm}");
        assert!((swing_mm - 24.3).abs() < 0.2, "{swing_mm}");
        let ks = ks_within_n_per_m.unwrap();
        assert!(ks > 30_000.0 && ks < 40_000.0, "{ks}");
        let text = a[0].to_string();
        assert!(
            text.starts_with(&format!(
                "link 3: the spring (ks_n_per_m = 20000 N/m) is predicted to swing to 24.3 mm \
                 beside the swim of links 1, 2, 4, past the 13 mm soft limit; ks_n_per_m >= \
                 {ks:.0} N/m keeps it within (9.1 mm with them still"
            )) && text.contains("resonate at 1.22 Hz"),
            "{text}"
        );
        // what it names is enough
        let mut c = example();
        c.link[2].ks_n_per_m = ks;
        assert_eq!(c.advisories(), vec![]);
        assert_eq!(inside().advisories(), vec![]);
    }

    #[test]
    fn the_swim_prediction_follows_the_offline_simulator() {
        // `finsim config` on the example with link 3 at 35 / 40 / 60 / 100 kN/m (rms rod force
        // from 5 s of 20: 218.3 / 207.7 / 182.3 / 166.0 N), against the force the predicted
        // swing implies, `Ks |x - x0|` (the spring held)
        let p = presets::vcuuv();
        let c = example();
        for (ks, sim) in [
            (35_000.0, 218.3),
            (40_000.0, 207.7),
            (60_000.0, 182.3),
            (100_000.0, 166.0),
        ] {
            let l = &c.link[2];
            let wave = Complex64::new(ks * l.x0_amp_mm * 1e-3, 0.0);
            let x = (wave + swim_coupling(&p, &c.swim, 0b1011, 2)) * load_response(&p, 2, ks, 1.0);
            let f = ks * (x - Complex64::new(l.x0_amp_mm * 1e-3, 0.0)).norm() / 2f64.sqrt();
            assert!((f / sim - 1.0).abs() < 0.05, "{ks}: {f} vs {sim}");
            let l = RestWave {
                ks_n_per_m: ks,
                ..l.rest_wave(2, &c.swim, p.links[2].ka_rad_per_m)
            };
            assert!(
                (spring_swing_beside(&p, 2, &l, &c.swim, 0b1011) - 1e3 * x.norm()).abs() < 1e-9
            );
        }
        // a link does not push itself; nothing swims, nothing pushes; no chain, no coupling
        assert_eq!(swim_coupling(&p, &c.swim, 0b0100, 2).norm(), 0.0);
        assert_eq!(swim_coupling(&p, &c.swim, 0, 2).norm(), 0.0);
        let mut free = p.clone();
        free.load = LoadParams::Independent {
            meff_kg: [342.0; 4],
        };
        assert_eq!(swim_coupling(&free, &c.swim, 0b1011, 2).norm(), 0.0);
    }

    #[test]
    fn a_swim_past_two_hertz_names_the_swimming_position_links() {
        let mut c = swim_only();
        c.swim.freq_hz = 3.0;
        let swimming: Vec<usize> = (0..N_LINKS)
            .filter(|&n| c.link[n].mode == LinkMode::Position && c.swim.amp_deg[n] > 0.0)
            .collect();
        assert!(!swimming.is_empty(), "the example swims some links");
        let a = c.advisories();
        assert_eq!(a.len(), 1, "{a:?}");
        let text = a[0].to_string();
        assert!(
            text.starts_with("swim.freq_hz = 3 Hz is above 2 Hz"),
            "{text}"
        );
        let list: Vec<String> = swimming.iter().map(|n| (n + 1).to_string()).collect();
        let s = if list.len() > 1 { "s" } else { "" };
        let named = format!("; link{s} {} will lag it", list.join(", "));
        assert!(text.contains(&named), "{text} should say {named}");
        // what the command would bring in, once
        assert_eq!(c.advisories_since(&swim_only()), a);
        assert_eq!(c.advisories_since(&c), vec![]);
        let mut faster = c.clone();
        faster.swim.freq_hz = 3.5;
        assert_eq!(faster.advisories_since(&c).len(), 1);
    }

    #[test]
    fn the_coupling_beside_the_position_loop_is_named() {
        let mut c = inside();
        c.coupling_feedforward = true;
        let a = c.advisories();
        assert_eq!(a.len(), 1, "{a:?}");
        let text = a[0].to_string();
        // the example: link 3 a spring on arc, links 1, 2 and 4 on the loop over arc
        assert!(
            text.starts_with("coupling_feedforward = true with link 3 on arc beside links 1, 2, 4"),
            "{text}"
        );
        assert_eq!(c.advisories_since(&inside()), a);
        // beside neighbours on the PID (position_hz = 0) the coupling is what helps
        let mut pid = c.clone();
        for l in &mut pid.link {
            l.position_hz = 0.0;
        }
        assert_eq!(pid.advisories(), vec![]);
    }

    #[test]
    fn no_link_swimming_in_position_mode_needs_no_advisory() {
        let mut c = example();
        c.swim.freq_hz = 4.0;
        for l in &mut c.link {
            if l.mode == LinkMode::Position {
                l.mode = LinkMode::Off;
            }
        }
        assert_eq!(c.advisories(), vec![]);
        let mut held = example();
        held.swim.freq_hz = 4.0;
        held.swim.amp_deg = [0.0; N_LINKS];
        assert_eq!(held.advisories(), vec![]);
    }

    #[test]
    fn a_spring_driven_near_its_resonance_past_the_soft_limit_is_named() {
        // the other links held still (no swim): the spring's own resonance alone
        let mut still = example();
        still.swim.amp_deg = [0.0; N_LINKS];
        assert_eq!(still.advisories(), vec![]);
        let mut c = still.clone();
        // link 3's load is 342 kg: at Ks 20 kN/m it resonates at 1.22 Hz
        c.link[2].x0_freq_hz = 1.2;
        c.link[2].x0_amp_mm = 6.0;
        let a = c.advisories();
        assert_eq!(a.len(), 1, "{a:?}");
        let Advisory::SpringSwingsPastSoftLimit {
            link,
            swing_mm,
            natural_hz,
            ..
        } = a[0]
        else {
            panic!("{a:?}");
        };
        assert_eq!(link, 3);
        assert!(swing_mm > 13.0 && (natural_hz - 1.22).abs() < 0.01, "{a:?}");
        let text = a[0].to_string();
        assert!(
            text.starts_with("link 3: the spring (ks_n_per_m = 20000 N/m) is predicted to swing")
                && text.contains("resonate at 1.22 Hz"),
            "{text}"
        );
        assert!(text.contains("past the 13 mm soft limit"), "{text}");
        // away from the resonance, or a position link, or a wider limit: nothing
        let mut far = c.clone();
        far.link[2].x0_freq_hz = 0.5;
        assert_eq!(far.advisories(), vec![]);
        let mut held = c.clone();
        held.link[2].mode = LinkMode::Off;
        assert_eq!(held.advisories(), vec![]);
        let mut wide = c.clone();
        wide.safety.soft_position_limit_mm = swing_mm + 0.1;
        assert_eq!(wide.advisories(), vec![]);
        assert!(
            text.contains(" mm with the other links still, past"),
            "{text}"
        );
        // what a command bringing it in adds, once
        assert_eq!(c.advisories_since(&still), a);
        assert_eq!(c.advisories_since(&c), vec![]);
    }

    #[test]
    fn two_hertz_itself_is_inside() {
        let mut c = swim_only();
        c.swim.freq_hz = SWIM_TRACKED_MAX_HZ;
        assert_eq!(c.advisories(), vec![]);
    }

    #[test]
    fn a_two_hertz_swim_drives_the_60_kn_m_spring_at_its_resonance() {
        // the spring and link 3's 342 kg resonate at 2.11 Hz: beside a 2 Hz swim the rod is
        // predicted past 40 mm, and `finsim config` agrees (link 3 93.6 % RMS error in its end
        // stops, rod-force peak/RMS 7.55; links 1, 2, 4 14-68 %)
        let mut c = inside();
        c.swim.freq_hz = 2.0;
        let a = c.advisories();
        assert_eq!(a.len(), 1, "{a:?}");
        let Advisory::SpringSwingsPastSoftLimit {
            swing_mm,
            natural_hz,
            ks_within_n_per_m,
            ..
        } = a[0]
        else {
            panic!("{a:?}");
        };
        assert!(swing_mm > 40.0 && (natural_hz - 2.11).abs() < 0.01, "{a:?}");
        // at 2 Hz the swim's push (four times the 1 Hz one) passes the limit on every spring up
        // to the 100 kN/m bound: none is named
        assert_eq!(ks_within_n_per_m, None, "{a:?}");
        assert!(
            a[0].to_string()
                .contains("; no spring up to safety.ks_max_n_per_m keeps it within ("),
            "{}",
            a[0]
        );
    }
}
