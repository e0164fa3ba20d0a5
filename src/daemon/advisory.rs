//! Settings that pass validation but leave the envelope finforce was measured in
//! (docs/control.md). They are not errors: a researcher may mean to go there, so the daemon
//! runs them and says so. `finforced --check-config` prints them, finforced logs each one
//! that a start, a reload or a command brings in, and finctl's reply to that command carries
//! it. Built off the control thread (allocates).

use std::fmt;

use super::config::Config;
use crate::contract::LinkMode;
use crate::model::N_LINKS;

/// The fastest swim position mode was measured to follow (docs/control.md, the position
/// section): at 1 and 2 Hz every link meets 3 % but link 4 at 2 Hz (4.8 %); all four swimming at
/// 2.5 / 3 Hz missed by 22-57 % / 37-98 %, stable but not tracking.
pub const SWIM_TRACKED_MAX_HZ: f64 = 2.0;

/// One setting outside the measured envelope.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Advisory {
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
            Self::SwimFasterThanTracked { freq_hz, links } => {
                write!(f, "swim.freq_hz = {freq_hz} Hz is above {SWIM_TRACKED_MAX_HZ} Hz, the fastest swim position mode was measured to follow; link")?;
                let named: Vec<String> = (0..N_LINKS)
                    .filter(|n| links & (1 << n) != 0)
                    .map(|n| (n + 1).to_string())
                    .collect();
                if named.len() > 1 {
                    write!(f, "s")?;
                }
                write!(
                    f,
                    " {} will lag it (2.5-3 Hz: 22-98 % RMS error, docs/control.md)",
                    named.join(", ")
                )
            }
        }
    }
}

impl Config {
    /// What in this (valid) configuration leaves the measured envelope; empty when nothing.
    pub fn advisories(&self) -> Vec<Advisory> {
        let mut out = Vec::new();
        let swimming = (0..N_LINKS)
            .filter(|&n| self.link[n].mode == LinkMode::Position && self.swim.amp_deg[n] > 0.0)
            .fold(0u8, |m, n| m | (1 << n));
        if swimming != 0 && self.swim.freq_hz > SWIM_TRACKED_MAX_HZ {
            out.push(Advisory::SwimFasterThanTracked {
                freq_hz: self.swim.freq_hz,
                links: swimming,
            });
        }
        out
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
    fn two_hertz_itself_is_inside() {
        let mut c = example();
        c.swim.freq_hz = SWIM_TRACKED_MAX_HZ;
        assert_eq!(c.advisories(), vec![]);
    }
}
