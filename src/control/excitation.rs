//! The excitation of an identification experiment (`ident` mode): a valve-command
//! signal added to a position hold, bounded by its amplitude and faded in and out.
//!
//! - `chirp`: a logarithmic sweep `amp sin(phi(t))` from `f0_hz` to `f1_hz` over the duration,
//!   `phi = 2 pi f0 D / ln(f1 / f0) (exp(t ln(f1 / f0) / D) - 1)`: equal time per octave, so
//!   every decade of the frequency response gets the same share of the data;
//! - `multisine`: [`MULTISINE_LINES`] log-spaced sines between `f0_hz` and `f1_hz` with
//!   Schroeder phases (a low crest factor), scaled so its peak over the run is `amp`;
//! - `steps`: a staircase around null for the overlap, `0, +a1, 0, -a1, 0, +a2, ...` with
//!   `a_i = i amp / STEP_LEVELS`, each held `step_s`, repeated over the duration.
//!
//! Every signal is multiplied by a raised-cosine taper of [`TAPER_S`] at both ends (bumpless
//! in and out) and clipped to `amp` whatever the arithmetic. The multisine's scale is found
//! when the parameters are built; [`Excitation::value`] is a few dozen flops: no allocation.

use serde::{Deserialize, Serialize};

use crate::validate::{in_range, positive, InvalidParam};

/// Sines in a multisine.
pub const MULTISINE_LINES: usize = 16;
/// Levels on each side of null in the step staircase.
pub const STEP_LEVELS: usize = 5;
/// Fade in and out, s.
pub const TAPER_S: f64 = 0.5;
/// Longest experiment, s.
pub const MAX_DURATION_S: f64 = 600.0;
/// Highest excitation frequency, Hz (below the 400 Hz loop's Nyquist rate with room).
pub const MAX_FREQ_HZ: f64 = 150.0;

/// The signal's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Signal {
    /// Logarithmic sweep.
    #[default]
    Chirp,
    /// Sum of log-spaced sines.
    Multisine,
    /// Staircase around null.
    Steps,
}

impl Signal {
    /// Every signal in code order (the published code is the index).
    pub const ALL: [Self; 3] = [Self::Chirp, Self::Multisine, Self::Steps];

    /// Its configuration name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Chirp => "chirp",
            Self::Multisine => "multisine",
            Self::Steps => "steps",
        }
    }

    /// The signal of a name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }

    /// Its published code.
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// What the operator asks for (the `[link.ident]` table, `finctl ident`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExcitationConfig {
    /// Shape: chirp, multisine or steps.
    #[serde(default)]
    pub signal: Signal,
    /// Amplitude, fraction of full spool stroke (at most `safety.u_max`).
    #[serde(default = "d_amp")]
    pub amp: f64,
    /// Lowest frequency (chirp, multisine), Hz.
    #[serde(default = "d_f0")]
    pub f0_hz: f64,
    /// Highest frequency (chirp, multisine), Hz.
    #[serde(default = "d_f1")]
    pub f1_hz: f64,
    /// Amplitude at `f1_hz` (chirp, multisine), fraction of full stroke: the amplitude
    /// follows the frequency geometrically from `amp` at `f0_hz` (the force a valve opening
    /// makes falls with frequency, and the overlap swallows small openings).
    #[serde(default = "d_amp_f1")]
    pub amp_f1: Option<f64>,
    /// Each step's hold (steps), s.
    #[serde(default = "d_step")]
    pub step_s: f64,
    /// Length of the experiment, tapers included, s.
    #[serde(default = "d_duration")]
    pub duration_s: f64,
}

fn d_amp() -> f64 {
    0.05
}
fn d_f0() -> f64 {
    1.0
}
fn d_f1() -> f64 {
    40.0
}
fn d_amp_f1() -> Option<f64> {
    Some(0.3)
}
fn d_step() -> f64 {
    0.25
}
fn d_duration() -> f64 {
    20.0
}

impl Default for ExcitationConfig {
    fn default() -> Self {
        Self {
            signal: Signal::Chirp,
            amp: d_amp(),
            f0_hz: d_f0(),
            f1_hz: d_f1(),
            amp_f1: d_amp_f1(),
            step_s: d_step(),
            duration_s: d_duration(),
        }
    }
}

impl ExcitationConfig {
    /// `amp_f1 / amp`.
    fn ratio(&self) -> f64 {
        self.amp_f1.map_or(1.0, |a| a / self.amp)
    }

    /// The largest command it adds.
    pub fn peak(&self) -> f64 {
        self.amp.max(self.amp_f1.unwrap_or(0.0))
    }

    /// Check every field; `u_max` is the valve saturation the amplitude must stay within.
    pub fn validate(&self, u_max: f64) -> Result<(), InvalidParam> {
        positive("amp", self.amp, u_max)?;
        if let Some(a) = self.amp_f1 {
            positive("amp_f1", a, u_max)?;
        }
        in_range("duration_s", self.duration_s, 4.0 * TAPER_S, MAX_DURATION_S)?;
        // checked whatever the signal: a value that cannot be is refused, never ignored
        in_range("step_s", self.step_s, 0.01, self.duration_s / 4.0)?;
        if self.signal != Signal::Steps {
            in_range("f0_hz", self.f0_hz, 0.05, MAX_FREQ_HZ)?;
            in_range("f1_hz", self.f1_hz, 0.05, MAX_FREQ_HZ)?;
            if self.f1_hz <= self.f0_hz {
                return Err(InvalidParam::new(
                    "f1_hz",
                    self.f1_hz,
                    format!("above f0_hz ({})", crate::validate::num(self.f0_hz)),
                ));
            }
        }
        Ok(())
    }
}

/// A built excitation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Excitation {
    /// What it was built from.
    pub cfg: ExcitationConfig,
    freqs: [f64; MULTISINE_LINES],
    phases: [f64; MULTISINE_LINES],
    /// Each line's amplitude relative to the first.
    weights: [f64; MULTISINE_LINES],
    /// Multisine: 1 / its largest magnitude over the run.
    scale: f64,
}

impl Excitation {
    /// Build from a validated configuration (the multisine's peak is found here).
    pub fn new(cfg: ExcitationConfig, u_max: f64) -> Result<Self, InvalidParam> {
        cfg.validate(u_max)?;
        let mut out = Self {
            cfg,
            freqs: [0.0; MULTISINE_LINES],
            phases: [0.0; MULTISINE_LINES],
            weights: [1.0; MULTISINE_LINES],
            scale: 1.0,
        };
        if cfg.signal == Signal::Multisine {
            let r = (cfg.f1_hz / cfg.f0_hz).ln();
            for k in 0..MULTISINE_LINES {
                let kf = k as f64;
                out.freqs[k] = cfg.f0_hz * (r * kf / (MULTISINE_LINES - 1) as f64).exp();
                out.weights[k] = cfg.ratio().powf(kf / (MULTISINE_LINES - 1) as f64);
                out.phases[k] = -std::f64::consts::PI * kf * (kf + 1.0) / MULTISINE_LINES as f64;
            }
            // the peak over the run, sampled 20 times per period of the highest line
            let n = (cfg.duration_s * cfg.f1_hz * 20.0).ceil().min(2.0e6) as usize;
            let peak = (0..=n)
                .map(|i| {
                    out.raw_multisine(cfg.duration_s * i as f64 / n as f64)
                        .abs()
                })
                .fold(0.0f64, f64::max);
            out.scale = if peak > 0.0 { 1.0 / peak } else { 1.0 };
        }
        Ok(out)
    }

    fn raw_multisine(&self, t: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        (0..MULTISINE_LINES)
            .map(|k| self.weights[k] * (tau * self.freqs[k] * t + self.phases[k]).sin())
            .sum()
    }

    /// The taper at `t` s into the run: 0 at both ends, 1 in between.
    pub fn taper(&self, t: f64) -> f64 {
        let d = self.cfg.duration_s;
        let edge = t.min(d - t);
        if edge <= 0.0 {
            0.0
        } else if edge >= TAPER_S {
            1.0
        } else {
            0.5 - 0.5 * (std::f64::consts::PI * edge / TAPER_S).cos()
        }
    }

    /// The valve command to add at `t` s into the run (0 outside it), within `+-amp`.
    pub fn value(&self, t: f64) -> f64 {
        let c = &self.cfg;
        if !(0.0..=c.duration_s).contains(&t) {
            return 0.0;
        }
        let raw = match c.signal {
            Signal::Chirp => {
                let r = (c.f1_hz / c.f0_hz).ln();
                let phi = std::f64::consts::TAU * c.f0_hz * c.duration_s / r
                    * ((t * r / c.duration_s).exp() - 1.0);
                phi.sin() * c.ratio().powf(t / c.duration_s)
            }
            // normalised to peak 1, its largest line's amplitude the larger of the two
            Signal::Multisine => self.raw_multisine(t) * self.scale * c.ratio().max(1.0),
            Signal::Steps => {
                // 0, +a1, 0, -a1, 0, +a2, ...: four holds per level
                let k = (t / c.step_s) as usize % (4 * STEP_LEVELS);
                let level = (k / 4 + 1) as f64 / STEP_LEVELS as f64;
                match k % 4 {
                    1 => level,
                    3 => -level,
                    _ => 0.0,
                }
            }
        };
        let peak = c.peak();
        (c.amp * raw * self.taper(t)).clamp(-peak, peak)
    }

    /// The lowest frequency the signal has at `t` s into the run, Hz: the chirp's own, the
    /// multisine's lowest line, the staircase's cycle of four holds.
    pub fn lowest_hz(&self, t: f64) -> f64 {
        let c = &self.cfg;
        match c.signal {
            Signal::Chirp => self.chirp_hz(t),
            Signal::Multisine => c.f0_hz,
            Signal::Steps => 0.25 / c.step_s,
        }
    }

    /// Frequency the chirp is at `t` s into the run, Hz (the others: 0).
    pub fn chirp_hz(&self, t: f64) -> f64 {
        let c = &self.cfg;
        match c.signal {
            Signal::Chirp => c.f0_hz * ((c.f1_hz / c.f0_hz).ln() * t / c.duration_s).exp(),
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn built(signal: Signal) -> Excitation {
        let cfg = ExcitationConfig {
            signal,
            amp: 0.1,
            f0_hz: 0.5,
            f1_hz: 40.0,
            amp_f1: None,
            step_s: 0.25,
            duration_s: 10.0,
        };
        Excitation::new(cfg, 1.0).unwrap()
    }

    #[test]
    fn the_chirp_sweeps_from_f0_to_f1_and_fades_at_both_ends() {
        let e = built(Signal::Chirp);
        assert!((e.chirp_hz(0.0) - 0.5).abs() < 1e-12);
        assert!((e.chirp_hz(10.0) - 40.0).abs() < 1e-9);
        assert_eq!(e.value(0.0), 0.0);
        assert!(e.value(10.0).abs() < 1e-12);
        assert_eq!(e.value(-1.0), 0.0);
        assert_eq!(e.value(11.0), 0.0);
        // the instantaneous frequency is the phase's slope
        let dt = 1e-6;
        let phase = |t: f64| {
            let r = 80.0f64.ln();
            std::f64::consts::TAU * 0.5 * 10.0 / r * ((t * r / 10.0).exp() - 1.0)
        };
        let f = (phase(5.0 + dt) - phase(5.0)) / dt / std::f64::consts::TAU;
        assert!((f - e.chirp_hz(5.0)).abs() < 1e-3, "{f}");
    }

    #[test]
    fn a_rising_amplitude_follows_the_frequency() {
        let cfg = ExcitationConfig {
            amp_f1: Some(0.4),
            ..built(Signal::Chirp).cfg
        };
        let e = Excitation::new(cfg, 1.0).unwrap();
        // the envelope over a stretch around t: 0.1 at the start, 0.4 at the end, 0.2 halfway
        let env = |t: f64| {
            (0..2000)
                .map(|i| e.value(t + i as f64 * 1e-4).abs())
                .fold(0.0f64, f64::max)
        };
        assert!(
            (env(1.0) - 0.1 * 4f64.powf(0.1)).abs() < 0.01,
            "{}",
            env(1.0)
        );
        assert!((env(5.0) - 0.2).abs() < 0.01, "{}", env(5.0));
        assert!(
            (env(9.2) - 0.4 * 4f64.powf(-0.08)).abs() < 0.02,
            "{}",
            env(9.2)
        );
    }

    #[test]
    fn the_multisine_peaks_at_its_amplitude() {
        let e = built(Signal::Multisine);
        let peak = (0..40_000)
            .map(|i| e.value(i as f64 * 10.0 / 40_000.0).abs())
            .fold(0.0f64, f64::max);
        assert!(peak <= 0.1 + 1e-12 && peak > 0.09, "{peak}");
    }

    #[test]
    fn the_steps_climb_around_null() {
        let e = built(Signal::Steps);
        // past the taper: 0 at 2.1 s (hold 8), +3/5 amp at 2.3 s (hold 9), -3/5 at 2.8 s
        assert_eq!(e.value(2.1), 0.0);
        assert!((e.value(2.3) - 0.06).abs() < 1e-12);
        assert!((e.value(2.8) + 0.06).abs() < 1e-12);
    }

    #[test]
    fn bad_settings_name_their_field() {
        let bad = |f: fn(&mut ExcitationConfig), field: &str| {
            let mut c = ExcitationConfig::default();
            f(&mut c);
            let e = c.validate(0.8).unwrap_err();
            assert_eq!(e.field, field, "{e}");
        };
        bad(|c| c.amp = 0.9, "amp");
        bad(|c| c.amp = f64::NAN, "amp");
        bad(|c| c.f1_hz = 0.4, "f1_hz");
        bad(|c| c.f0_hz = 500.0, "f0_hz");
        bad(|c| c.duration_s = 1.0, "duration_s");
        bad(
            |c| {
                c.signal = Signal::Steps;
                c.step_s = 0.0;
            },
            "step_s",
        );
        // whatever the signal (the default is a chirp)
        for v in [-1.0, 0.0, f64::NAN, f64::INFINITY] {
            let c = ExcitationConfig {
                step_s: v,
                ..ExcitationConfig::default()
            };
            assert_eq!(c.validate(0.8).unwrap_err().field, "step_s", "{v}");
        }
    }

    proptest! {
        #[test]
        fn every_signal_stays_within_its_amplitude(
            k in 0usize..3,
            amp in 0.001f64..1.0,
            f0 in 0.1f64..10.0,
            ratio in 1.5f64..100.0,
            t in -1.0f64..40.0,
        ) {
            let cfg = ExcitationConfig {
                signal: Signal::ALL[k],
                amp,
                f0_hz: f0,
                f1_hz: (f0 * ratio).min(MAX_FREQ_HZ),
                step_s: 0.2,
                duration_s: 30.0,
                amp_f1: None,
            };
            prop_assume!(cfg.f1_hz > cfg.f0_hz);
            let e = Excitation::new(cfg, 1.0).unwrap();
            let v = e.value(t);
            prop_assert!(v.is_finite() && v.abs() <= amp);
            let rising = ExcitationConfig { amp_f1: Some((amp * 3.0).min(1.0)), ..cfg };
            let v = Excitation::new(rising, 1.0).unwrap().value(t);
            prop_assert!(v.is_finite() && v.abs() <= rising.peak());
        }
    }
}
