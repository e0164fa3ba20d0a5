//! finforced's configuration (`/etc/finforce/finforced.toml`; the annotated example is
//! `systemd/finforced.toml`): TOML with unknown keys refused, then [`Config::validate`], which
//! names the offending field and its allowed range and never clamps. Read and checked off the
//! control thread only.

use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::ident::IdentConfig;
use crate::control::force::ControllerKind;
use crate::control::model::LinkEstimates;
use crate::control::spring::RestPoint;
use crate::control::swim::SwimParams;
use crate::control::waveform::{ForceWave, WaveShape};
use crate::model::N_LINKS;
use crate::validate::{in_range, positive, InvalidParam};
pub use contact::{ContactConfig, Others, Reflex};

use crate::contract::LinkMode;

/// Control-thread scheduling.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtConfig {
    /// CPU to pin the control thread to (an isolated one on the vehicle); none: any.
    #[serde(default)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority, 1..=99.
    #[serde(default = "d_priority")]
    pub priority: u8,
    /// Longest CPU wake-up latency to ask of the kernel while running, us
    /// (`/dev/cpu_dma_latency`; 0 keeps the CPUs out of deep idle states); `"off"` in the
    /// file (`None`): don't ask.
    #[serde(default = "d_wakeup", deserialize_with = "us_or_off")]
    pub cpu_wakeup_latency_us: Option<u32>,
}

/// A number of microseconds (0-1000) or `"off"`.
fn us_or_off<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u32>, D::Error> {
    use serde::de::Error;
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum UsOrOff {
        Us(i64),
        Word(String),
    }
    match UsOrOff::deserialize(d)? {
        UsOrOff::Us(v) if (0..=1000).contains(&v) => Ok(Some(v as u32)),
        UsOrOff::Word(w) if w == "off" => Ok(None),
        UsOrOff::Us(v) => Err(D::Error::custom(format!(
            "{v}: a wake-up latency of 0 to 1000 us, or \"off\""
        ))),
        UsOrOff::Word(w) => Err(D::Error::custom(format!(
            "\"{w}\": a wake-up latency of 0 to 1000 us, or \"off\""
        ))),
    }
}

/// The output gate's limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Valve saturation, fraction of full opening.
    #[serde(default = "d_u_max")]
    pub u_max: f64,
    /// Slew limit of the valve command, 1/s.
    #[serde(default = "d_slew")]
    pub slew_per_s: f64,
    /// Soft position limit before the end stops, mm: beyond it the valve may not drive further
    /// out.
    #[serde(default = "d_soft_limit")]
    pub soft_position_limit_mm: f64,
    /// Largest |reference - measured force| in force and spring modes, N.
    #[serde(default = "d_tracking_limit")]
    pub tracking_limit_n: f64,
    /// Cycles beyond the tracking limit before the link faults.
    #[serde(default = "d_tracking_cycles")]
    pub tracking_cycles: u32,
    /// Stiffest virtual spring a link may be given (file or `finctl set`), N/m.
    #[serde(default = "d_ks_max")]
    pub ks_max_n_per_m: f64,
}

/// Input-check thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    /// Consecutive cycles with failed inputs before a link faults (2 = 5 ms at 400 Hz).
    #[serde(default = "d_fail_cycles")]
    pub input_fail_cycles: u32,
    /// Supply pressure below which every link faults, MPa.
    #[serde(default = "d_hpu_min")]
    pub hpu_min_mpa: f64,
    /// Cycles of bit-identical force and position readings before a link faults as stuck
    /// (a live load cell and DVRT never repeat that long); 0 disables (noise-free plants).
    #[serde(default = "d_stuck")]
    pub stuck_cycles: u32,
}

/// One link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// Mode at start.
    pub mode: LinkMode,
    /// Force controller in force and spring modes: linear, linear-vcuuv, slide2, slide3 or arc.
    #[serde(default = "d_controller")]
    pub controller: ControllerKind,
    /// Spring constant, N/m.
    #[serde(default = "d_ks")]
    pub ks_n_per_m: f64,
    /// Spring rest position, mm.
    #[serde(default)]
    pub x0_mm: f64,
    /// Spring rest-position sinusoid amplitude, mm.
    #[serde(default)]
    pub x0_amp_mm: f64,
    /// Spring rest-position sinusoid frequency, Hz.
    #[serde(default)]
    pub x0_freq_hz: f64,
    /// What the spring's rest point follows: `"own"`, `x0_mm` plus its own sinusoid, or
    /// `"swim"`, `x0_mm` plus the link's swim wave (`[swim]`'s amplitude and phase through the
    /// linkage, as position mode's reference), so that springs on every link swim the
    /// travelling wave; with `"swim"`, `x0_amp_mm` and `x0_freq_hz` are 0.
    #[serde(default)]
    pub x0: RestPoint,
    /// Force reference in force mode (the constant part when a wave is set), N.
    #[serde(default)]
    pub force_n: f64,
    /// Force mode's wave amplitude, N (0: a constant reference).
    #[serde(default)]
    pub force_amp_n: f64,
    /// Force mode's wave frequency, Hz.
    #[serde(default)]
    pub force_freq_hz: f64,
    /// Force mode's wave shape: sine, or square (steps of twice the amplitude).
    #[serde(default)]
    pub force_wave: WaveShape,
    /// Position offset added to the swim reference in position mode, mm.
    #[serde(default)]
    pub position_mm: f64,
    /// Position mode's loop: 0 (the default) is the PID straight to the valve; a bandwidth in
    /// 0.5-4 Hz runs the position loop over the `arc` force loop, with the tail's inverse
    /// dynamics and a learned periodic force fed forward ([`crate::control::position`]).
    #[serde(default)]
    pub position_hz: f64,
    /// Force limit of the output gate, N.
    #[serde(default = "d_force_limit")]
    pub force_limit_n: f64,
    /// Low-pass cutoff of the velocity estimate, Hz.
    #[serde(default = "d_vel_cutoff")]
    pub velocity_cutoff_hz: f64,
    /// The controller's plant estimates; default: the plant preset's nominal values.
    #[serde(default)]
    pub estimates: Option<LinkEstimates>,
    /// The identification experiment of `ident` mode (required in that mode).
    #[serde(default)]
    pub ident: Option<IdentConfig>,
    /// Run this spring even where it is predicted to swing past the soft position limit
    /// (towards its end stops); finforced refuses such a spring otherwise, at start, at a
    /// reload and in a command ([`Config::refuse_swing`]).
    #[serde(default)]
    pub allow_past_soft_limit: bool,
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// CAN interface (`can0` on the vehicle, `vcan0` on a bench).
    pub interface: String,
    /// Control rate, Hz.
    #[serde(default = "d_rate")]
    pub rate_hz: f64,
    /// How long after SYNC the sensor frames may come, us.
    #[serde(default = "d_deadline")]
    pub receive_deadline_us: f64,
    /// Plant preset or TOML file the nominal estimates and position gains come from.
    #[serde(default = "d_plant")]
    pub plant: String,
    /// Control-thread scheduling.
    #[serde(default)]
    pub rt: RtConfig,
    /// Output gate.
    #[serde(default)]
    pub safety: SafetyConfig,
    /// Input checks.
    #[serde(default)]
    pub faults: FaultConfig,
    /// Travelling-wave reference of the position-mode links.
    #[serde(default = "d_swim")]
    pub swim: SwimParams,
    /// Feed the chain's inertia coupling forward: a spring or force link on `arc` takes its
    /// load estimate from the whole-chain observer, a position link on `arc` the force its
    /// neighbours' accelerations put on it ([`crate::control::coupling`]).
    #[serde(default = "d_true")]
    pub coupling_feedforward: bool,
    /// When a link is in contact with something.
    #[serde(default)]
    pub contact: ContactConfig,
    /// The four links, tail-root first.
    pub link: Vec<LinkConfig>,
}

fn d_true() -> bool {
    true
}
fn d_priority() -> u8 {
    80
}
fn d_wakeup() -> Option<u32> {
    Some(0)
}
fn d_u_max() -> f64 {
    1.0
}
fn d_slew() -> f64 {
    400.0
}
fn d_soft_limit() -> f64 {
    13.0
}
fn d_tracking_limit() -> f64 {
    400.0
}
fn d_tracking_cycles() -> u32 {
    40
}
fn d_ks_max() -> f64 {
    100_000.0
}
fn d_fail_cycles() -> u32 {
    2
}
fn d_hpu_min() -> f64 {
    5.0
}
fn d_stuck() -> u32 {
    40
}
fn d_controller() -> ControllerKind {
    ControllerKind::Linear
}
fn d_ks() -> f64 {
    20_000.0
}
fn d_force_limit() -> f64 {
    450.0
}
fn d_vel_cutoff() -> f64 {
    40.0
}
fn d_rate() -> f64 {
    400.0
}
fn d_deadline() -> f64 {
    1500.0
}
fn d_plant() -> String {
    "vcuuv".into()
}
fn d_swim() -> SwimParams {
    SwimParams {
        freq_hz: 0.0,
        amp_deg: [0.0; N_LINKS],
        phase_deg: [0.0; N_LINKS],
    }
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            cpu: None,
            priority: d_priority(),
            cpu_wakeup_latency_us: d_wakeup(),
        }
    }
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            u_max: d_u_max(),
            slew_per_s: d_slew(),
            soft_position_limit_mm: d_soft_limit(),
            tracking_limit_n: d_tracking_limit(),
            tracking_cycles: d_tracking_cycles(),
            ks_max_n_per_m: d_ks_max(),
        }
    }
}

impl Default for FaultConfig {
    fn default() -> Self {
        Self {
            input_fail_cycles: d_fail_cycles(),
            hpu_min_mpa: d_hpu_min(),
            stuck_cycles: d_stuck(),
        }
    }
}

/// A key a running daemon cannot change on reload: it shapes the socket or the control
/// thread, fixed when the daemon starts.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{key} cannot change on reload ({from} -> {to}): restart the service to apply it")]
pub struct NeedsRestart {
    /// The key, as in the file.
    pub key: &'static str,
    /// Its running value.
    pub from: String,
    /// The reloaded file's value.
    pub to: String,
}

/// Why a configuration is refused.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{path}: {err}")]
    Read {
        /// File.
        path: String,
        /// OS error.
        err: std::io::Error,
    },
    /// Not TOML, an unknown key, or a wrong type (the message names it).
    #[error("{path}: {message}")]
    Parse {
        /// File.
        path: String,
        /// The parser's message, with line and key.
        message: String,
    },
    /// A value out of range.
    #[error("{path}: {err}")]
    Invalid {
        /// File.
        path: String,
        /// Field, value and allowed range.
        err: InvalidParam,
    },
}

/// A file of estimates as `finsim fit` writes it: `estimates = { ... }` (comments allowed),
/// what `link.estimates` takes and `finctl set --estimates` sends. Read, parsed and
/// validated; errors name the file, the line or key, and the field.
pub fn load_estimates(path: &Path) -> Result<LinkEstimates, ConfigError> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        estimates: LinkEstimates,
    }
    let p = path.display().to_string();
    let text = crate::files::read_text(path).map_err(|err| ConfigError::Read {
        path: p.clone(),
        err,
    })?;
    let f: File = toml::from_str(&text).map_err(|e| ConfigError::Parse {
        path: p.clone(),
        message: crate::validate::clip(e.to_string().trim_end().replace('\n', " "), 400),
    })?;
    f.estimates.validate().map_err(|err| ConfigError::Invalid {
        path: p,
        err: err.within("estimates"),
    })?;
    Ok(f.estimates)
}

/// The annotated example configuration the package installs (`systemd/finforced.toml`).
pub const EXAMPLE_TOML: &str = include_str!("../../../systemd/finforced.toml");

impl Config {
    /// The annotated example ([`EXAMPLE_TOML`]), which the offline studies overlay.
    pub fn example() -> Self {
        Self::from_toml(EXAMPLE_TOML, "systemd/finforced.toml")
            .expect("the shipped example configuration parses and validates (a unit test)")
    }

    /// Parse and validate TOML text (`origin` names it in errors).
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: crate::validate::clip(e.to_string().trim_end().replace('\n', " "), 400),
        })?;
        cfg.validate().map_err(|err| ConfigError::Invalid {
            path: origin.into(),
            err,
        })?;
        Ok(cfg)
    }

    /// Read (a regular file of at most 1 MiB), parse and validate a file. A relative `plant`
    /// path is taken relative to the file's directory (systemd starts the service in `/`).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = crate::files::read_text(path).map_err(|err| ConfigError::Read {
            path: p.clone(),
            err,
        })?;
        let mut cfg = Self::from_toml(&text, &p)?;
        let plant = Path::new(&cfg.plant);
        if crate::model::presets::preset(&cfg.plant).is_none() && plant.is_relative() {
            if let Some(dir) = path.parent() {
                // a file's name, not a mistyped preset (which stays as written in its error)
                let file = dir.join(plant);
                if cfg.plant.ends_with(".toml") || file.is_file() {
                    cfg.plant = file.display().to_string();
                }
            }
        }
        Ok(cfg)
    }

    /// Control period, s.
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Check every field; the error names it and its allowed range.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        use crate::can::bus::IfName;
        if IfName::new(&self.interface).is_none() {
            return Err(InvalidParam::new(
                "interface",
                &self.interface,
                IfName::RULE,
            ));
        }
        in_range("rate_hz", self.rate_hz, 100.0, 2000.0)?;
        let period_us = 1e6 / self.rate_hz;
        in_range(
            "receive_deadline_us",
            self.receive_deadline_us,
            100.0,
            0.9 * period_us,
        )?;
        self.check_bus()?;
        self.check_rt()?;
        self.check_safety()?;
        self.check_faults()?;
        self.swim.validate().map_err(|e| e.within("swim"))?;
        self.contact.validate()?;
        if self.link.len() != N_LINKS {
            return Err(InvalidParam::new(
                "link",
                self.link.len(),
                "exactly 4 [[link]] tables, tail-root first",
            ));
        }
        for (n, l) in self.link.iter().enumerate() {
            l.validate(&self.safety).map_err(|e| e.within_link(n))?;
        }
        Ok(())
    }

    /// The `rt` keys.
    fn check_rt(&self) -> Result<(), InvalidParam> {
        in_range("rt.priority", f64::from(self.rt.priority), 1.0, 99.0)?;
        if let Some(c) = self.rt.cpu {
            in_range("rt.cpu", c as f64, 0.0, 1023.0)?;
        }
        if let Some(us) = self.rt.cpu_wakeup_latency_us {
            in_range("rt.cpu_wakeup_latency_us", f64::from(us), 0.0, 1000.0)?;
        }
        Ok(())
    }

    /// The `safety` keys.
    fn check_safety(&self) -> Result<(), InvalidParam> {
        let s = &self.safety;
        positive("safety.u_max", s.u_max, 1.0)?;
        positive("safety.slew_per_s", s.slew_per_s, 1.0e5)?;
        positive(
            "safety.soft_position_limit_mm",
            s.soft_position_limit_mm,
            25.0,
        )?;
        positive("safety.tracking_limit_n", s.tracking_limit_n, 4000.0)?;
        positive("safety.ks_max_n_per_m", s.ks_max_n_per_m, 1.0e6)?;
        in_range(
            "safety.tracking_cycles",
            f64::from(s.tracking_cycles),
            1.0,
            10_000.0,
        )?;
        Ok(())
    }

    /// The `faults` keys.
    fn check_faults(&self) -> Result<(), InvalidParam> {
        let f = &self.faults;
        in_range(
            "faults.input_fail_cycles",
            f64::from(f.input_fail_cycles),
            1.0,
            100.0,
        )?;
        in_range("faults.hpu_min_mpa", f.hpu_min_mpa, 0.0, 20.0)?;
        in_range(
            "faults.stuck_cycles",
            f64::from(f.stuck_cycles),
            0.0,
            100_000.0,
        )?;
        Ok(())
    }
}

impl Config {
    /// Whether a reload of `self` over the `running` configuration can apply whole. The
    /// interface, the rate (the loop's period and schedule, every discretisation, the heartbeat
    /// divider, the SYNC period) and the `rt` keys (the control thread's CPU, priority and the
    /// wake-up latency request) are fixed at start: a reload changing any of them is refused
    /// whole, naming the first, never half applied.
    pub fn reload_check(&self, running: &Config) -> Result<(), NeedsRestart> {
        let wake = |c: &Config| {
            c.rt.cpu_wakeup_latency_us
                .map_or_else(|| "\"off\"".into(), |us| us.to_string())
        };
        let cpu = |c: &Config| c.rt.cpu.map_or_else(|| "none".into(), |c| c.to_string());
        let keys: [(&'static str, String, String); 5] = [
            (
                "interface",
                running.interface.clone(),
                self.interface.clone(),
            ),
            (
                "rate_hz",
                running.rate_hz.to_string(),
                self.rate_hz.to_string(),
            ),
            ("rt.cpu", cpu(running), cpu(self)),
            (
                "rt.priority",
                running.rt.priority.to_string(),
                self.rt.priority.to_string(),
            ),
            ("rt.cpu_wakeup_latency_us", wake(running), wake(self)),
        ];
        match keys.into_iter().find(|(_, from, to)| from != to) {
            Some((key, from, to)) => Err(NeedsRestart { key, from, to }),
            None => Ok(()),
        }
    }

    /// What the bus carries (the DBC's frames, worst-case bit stuffing, 1 Mbit/s): at most
    /// half the bit rate at `rate_hz`, and every node frame of a cycle on the wire before the
    /// receive deadline.
    fn check_bus(&self) -> Result<(), InvalidParam> {
        use crate::can::busload::{load_at, receive_window_us, BITRATE};
        let load = load_at(self.rate_hz);
        if load > 0.5 {
            // the whole rate that holds (the load is proportional to the rate)
            let max = ((0.5 / load) * self.rate_hz).floor();
            return Err(InvalidParam::new(
                "rate_hz",
                self.rate_hz,
                format!(
                    "at most {max:.0} Hz: at {} Hz the protocol's frames take {:.0} % of the \
                     {:.0} kbit/s bus worst case, and the limit is 50 %",
                    self.rate_hz,
                    100.0 * load,
                    BITRATE / 1e3
                ),
            ));
        }
        let window = receive_window_us(&crate::can::codec::id::VALVE_CMD);
        if self.receive_deadline_us < window {
            return Err(InvalidParam::new(
                "receive_deadline_us",
                self.receive_deadline_us,
                format!(
                    "at least {window:.0} us: the SYNC and the six node frames of a cycle take \
                     that long on the wire, worst case"
                ),
            ));
        }
        Ok(())
    }
}

impl LinkConfig {
    /// Its stiffness and rest-position wave, as the swing predictions take them: its own, or
    /// (`x0 = "swim"`) link `n`'s swim wave through the linkage `ka_rad_per_m`.
    pub fn rest_wave(
        &self,
        n: usize,
        swim: &SwimParams,
        ka_rad_per_m: f64,
    ) -> crate::control::swing::RestWave {
        let (x0_amp_mm, x0_freq_hz, lag_rad) = match self.x0 {
            RestPoint::Own => (self.x0_amp_mm, self.x0_freq_hz, 0.0),
            RestPoint::Swim => (
                swim.amp_deg[n].to_radians() / ka_rad_per_m * 1e3,
                swim.freq_hz,
                swim.phase_deg[n].to_radians(),
            ),
        };
        crate::control::swing::RestWave {
            ks_n_per_m: self.ks_n_per_m,
            x0_mm: self.x0_mm,
            x0_amp_mm,
            x0_freq_hz,
            lag_rad,
        }
    }

    /// Whether it runs a spring: in spring mode, or in an experiment that hands over to one.
    pub fn spring_runs(&self) -> bool {
        self.mode == LinkMode::Spring
            || (self.mode == LinkMode::Ident
                && self.ident.is_some_and(|i| i.then == LinkMode::Spring))
    }

    /// Force mode's reference.
    pub fn force_wave(&self) -> ForceWave {
        ForceWave {
            offset_n: self.force_n,
            amp_n: self.force_amp_n,
            freq_hz: self.force_freq_hz,
            shape: self.force_wave,
        }
    }

    fn validate(&self, s: &SafetyConfig) -> Result<(), InvalidParam> {
        in_range("ks_n_per_m", self.ks_n_per_m, 0.0, 1.0e7)?;
        if self.ks_n_per_m > s.ks_max_n_per_m {
            // a bound that comes from another key: name it, the link's value may be a default
            return Err(InvalidParam::new(
                "ks_n_per_m",
                self.ks_n_per_m,
                format!(
                    "at most safety.ks_max_n_per_m = {}: lower the link's ks_n_per_m (set it \
                     in its [[link]] if it is the default) or raise safety.ks_max_n_per_m",
                    crate::validate::num(s.ks_max_n_per_m)
                ),
            ));
        }
        in_range(
            "x0_mm",
            self.x0_mm,
            -s.soft_position_limit_mm,
            s.soft_position_limit_mm,
        )?;
        in_range("x0_amp_mm", self.x0_amp_mm, 0.0, s.soft_position_limit_mm)?;
        // the rest position's whole swing stays inside the soft limit
        if self.x0_mm.abs() + self.x0_amp_mm > s.soft_position_limit_mm {
            return Err(InvalidParam::new(
                "x0_amp_mm",
                self.x0_amp_mm,
                format!(
                    "at most {} mm with x0_mm = {}: |x0_mm| + x0_amp_mm must stay inside \
                     safety.soft_position_limit_mm = {}",
                    s.soft_position_limit_mm - self.x0_mm.abs(),
                    self.x0_mm,
                    s.soft_position_limit_mm
                ),
            ));
        }
        in_range("x0_freq_hz", self.x0_freq_hz, 0.0, 5.0)?;
        if self.x0 == RestPoint::Swim {
            for (key, v) in [
                ("x0_amp_mm", self.x0_amp_mm),
                ("x0_freq_hz", self.x0_freq_hz),
            ] {
                if v != 0.0 {
                    return Err(InvalidParam::new(
                        key,
                        v,
                        "0 with x0 = \"swim\" (the rest point follows the swim wave)",
                    ));
                }
            }
        }
        positive("force_limit_n", self.force_limit_n, 4000.0)?;
        self.force_wave().validate(self.force_limit_n)?;
        in_range(
            "position_mm",
            self.position_mm,
            -s.soft_position_limit_mm,
            s.soft_position_limit_mm,
        )?;
        if self.position_hz != 0.0 {
            let (lo, hi) = crate::control::position::BANDWIDTH_HZ;
            in_range("position_hz", self.position_hz, lo, hi)?;
        }
        positive("velocity_cutoff_hz", self.velocity_cutoff_hz, 200.0)?;
        if let Some(e) = &self.estimates {
            e.validate().map_err(|e| e.within("estimates"))?;
        }
        match &self.ident {
            Some(i) => i
                .validate(s.u_max, s.soft_position_limit_mm)
                .map_err(|e| e.within("ident"))?,
            None if self.mode == LinkMode::Ident => {
                return Err(InvalidParam::new(
                    "ident",
                    "(none)",
                    "an [link.ident] table in ident mode",
                ))
            }
            None => {}
        }
        Ok(())
    }
}

mod contact;
#[cfg(test)]
mod tests;
