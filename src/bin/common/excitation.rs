//! The excitation flags `finsim ident` and `finctl ident` share (one definition, included by
//! path into both binaries).

use anyhow::{Context, Result};
use finforce::control::excitation::{ExcitationConfig, Signal};
use finforce::daemon::ident::IdentConfig;

/// The excitation, as `finctl ident` takes it too.
#[derive(clap::Args, Debug, Clone)]
pub struct ExcitationArgs {
    /// chirp, multisine or steps.
    #[arg(long, default_value = "chirp")]
    pub signal: String,
    /// Amplitude, fraction of full spool stroke.
    #[arg(long)]
    pub amp: Option<f64>,
    /// Lowest frequency (chirp, multisine), Hz.
    #[arg(long)]
    pub f0: Option<f64>,
    /// Highest frequency (chirp, multisine), Hz.
    #[arg(long)]
    pub f1: Option<f64>,
    /// Amplitude at the highest frequency (chirp, multisine), geometric in frequency from
    /// --amp.
    #[arg(long)]
    pub amp_f1: Option<f64>,
    /// Each step's hold (steps), s.
    #[arg(long)]
    pub step: Option<f64>,
    /// Length, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Largest rod excursion from the hold point, mm.
    #[arg(long)]
    pub max_excursion: Option<f64>,
}

impl ExcitationArgs {
    /// The experiment these ask for (the defaults where they are silent).
    pub fn config(&self) -> Result<IdentConfig> {
        let signal = Signal::from_name(&self.signal).with_context(|| {
            format!(
                "--signal {}: one of {}",
                self.signal,
                Signal::ALL.map(Signal::name).join(", ")
            )
        })?;
        let d = IdentConfig::default();
        let e = d.excitation;
        Ok(IdentConfig {
            excitation: ExcitationConfig {
                signal,
                amp: self.amp.unwrap_or(e.amp),
                f0_hz: self.f0.unwrap_or(e.f0_hz),
                f1_hz: self.f1.unwrap_or(e.f1_hz),
                amp_f1: self.amp_f1.or(e.amp_f1),
                step_s: self.step.unwrap_or(e.step_s),
                duration_s: self.duration.unwrap_or(e.duration_s),
            },
            max_excursion_mm: self.max_excursion.unwrap_or(d.max_excursion_mm),
            then: d.then,
        })
    }
}
