//! Settings that pass validation but leave the envelope finforce was measured in
//! (docs/control.md). They are not errors: a researcher may mean to go there, so the daemon
//! runs them and says so. `finforced --check-config` prints them, finforced logs each one
//! that a start, a reload or a command brings in, and finctl's reply to that command carries
//! it. Built off the control thread (allocates, and reads a plant file if the configuration
//! names one).

use std::fmt;

use super::config::Config;
use crate::contract::LinkMode;
use crate::model::{presets, PlantParams, N_LINKS};

/// The fastest swim position mode was measured to follow (docs/control.md, the position
/// section): at 1 and 2 Hz every link meets 3 % but link 4 at 2 Hz (4.8 %); all four swimming at
/// 2.5 / 3 Hz missed by 22-57 % / 37-98 %, stable but not tracking.
pub const SWIM_TRACKED_MAX_HZ: f64 = 2.0;

/// One setting outside the measured envelope.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Advisory {
    /// A spring whose rest-position wave drives its load near their joint resonance, so that
    /// the rod is predicted to swing past the soft position limit (docs/control.md: link 2 at
    /// its own scale, 1.0 Hz, resonates at 1.06 Hz and hits its end stops).
    SpringSwingsPastSoftLimit {
        /// The link, 1-4.
        link: usize,
        /// `ks_n_per_m`, N/m.
        ks_n_per_m: f64,
        /// `x0_freq_hz`, Hz.
        x0_freq_hz: f64,
        /// The spring and load's natural frequency, `sqrt(Ks / m) / 2 pi`, Hz.
        natural_hz: f64,
        /// The predicted rod swing about its rest position plus the offset, mm.
        swing_mm: f64,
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
            Self::SpringSwingsPastSoftLimit {
                link,
                ks_n_per_m,
                x0_freq_hz,
                natural_hz,
                swing_mm,
                limit_mm,
            } => write!(
                f,
                "link {link}: the spring (ks_n_per_m = {ks_n_per_m} N/m) and its load resonate at \
                 {natural_hz:.2} Hz; driven at x0_freq_hz = {x0_freq_hz} Hz the rod is predicted to \
                 reach about {swing_mm:.1} mm with the other links still, past the {limit_mm} mm \
                 soft limit, where the valve stops driving out and the spring is not held"
            ),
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

/// `link 3` or `links 1, 2, 4` from a mask, bit `n` for link `n + 1`.
fn links_named(mask: u8) -> String {
    let named: Vec<String> = (0..N_LINKS)
        .filter(|n| mask & (1 << n) != 0)
        .map(|n| (n + 1).to_string())
        .collect();
    let s = if named.len() > 1 { "s" } else { "" };
    format!("link{s} {}", named.join(", "))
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
    let b = plant.links[n].load_viscous_n_s_per_m;
    let w = std::f64::consts::TAU * f_hz;
    let (re, im) = (ks - m * w * w, b * w);
    let gain = if ks > 0.0 { ks / re.hypot(im) } else { 0.0 };
    (
        x0_mm.abs() + amp_mm * gain,
        (ks / m).sqrt() / std::f64::consts::TAU,
    )
}

impl Config {
    /// What in this (valid) configuration leaves the measured envelope; empty when nothing.
    pub fn advisories(&self) -> Vec<Advisory> {
        let mut out = Vec::new();
        if let Ok(plant) = presets::load(&self.plant) {
            out.extend(self.spring_advisories(&plant));
        }
        let swimming = (0..N_LINKS)
            .filter(|&n| self.link[n].mode == LinkMode::Position && self.swim.amp_deg[n] > 0.0)
            .fold(0u8, |m, n| m | (1 << n));
        if let Some(a) = self.coupling_advisory() {
            out.push(a);
        }
        if swimming != 0 && self.swim.freq_hz > SWIM_TRACKED_MAX_HZ {
            out.push(Advisory::SwimFasterThanTracked {
                freq_hz: self.swim.freq_hz,
                links: swimming,
            });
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

    /// The spring links predicted to swing past the soft limit on `plant`.
    fn spring_advisories(&self, plant: &PlantParams) -> Vec<Advisory> {
        let limit_mm = self.safety.soft_position_limit_mm;
        (0..N_LINKS.min(plant.links.len()))
            .filter(|&n| self.link[n].mode == LinkMode::Spring)
            .filter_map(|n| {
                let l = &self.link[n];
                let (swing_mm, natural_hz) =
                    spring_swing(plant, n, l.ks_n_per_m, l.x0_mm, l.x0_amp_mm, l.x0_freq_hz);
                (swing_mm > limit_mm).then_some(Advisory::SpringSwingsPastSoftLimit {
                    link: n + 1,
                    ks_n_per_m: l.ks_n_per_m,
                    x0_freq_hz: l.x0_freq_hz,
                    natural_hz,
                    swing_mm,
                    limit_mm,
                })
            })
            .collect()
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

    fn example() -> Config {
        Config::from_toml(include_str!("../../systemd/finforced.toml"), "t.toml").unwrap()
    }

    #[test]
    fn the_example_is_inside_the_envelope() {
        assert_eq!(example().advisories(), vec![]);
    }

    #[test]
    fn a_swim_past_two_hertz_names_the_swimming_position_links() {
        let mut c = example();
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
        assert_eq!(c.advisories_since(&example()), a);
        assert_eq!(c.advisories_since(&c), vec![]);
        let mut faster = c.clone();
        faster.swim.freq_hz = 3.5;
        assert_eq!(faster.advisories_since(&c).len(), 1);
    }

    #[test]
    fn the_coupling_beside_the_position_loop_is_named() {
        let mut c = example();
        c.coupling_feedforward = true;
        let a = c.advisories();
        assert_eq!(a.len(), 1, "{a:?}");
        let text = a[0].to_string();
        // the example: link 3 a spring on arc, links 1, 2 and 4 on the loop over arc
        assert!(
            text.starts_with("coupling_feedforward = true with link 3 on arc beside links 1, 2, 4"),
            "{text}"
        );
        assert_eq!(c.advisories_since(&example()), a);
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

    #[test]
    fn a_spring_driven_near_its_resonance_past_the_soft_limit_is_named() {
        let mut c = example();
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
            text.starts_with(
                "link 3: the spring (ks_n_per_m = 20000 N/m) and its load resonate at 1.22 Hz"
            ),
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
        // what a command bringing it in adds, once
        assert_eq!(c.advisories_since(&example()), a);
        assert_eq!(c.advisories_since(&c), vec![]);
    }

    #[test]
    fn two_hertz_itself_is_inside() {
        let mut c = example();
        c.swim.freq_hz = SWIM_TRACKED_MAX_HZ;
        assert_eq!(c.advisories(), vec![]);
    }
}
