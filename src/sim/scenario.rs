//! Named offline scenarios (`finsim scenarios`) and their settings, which `finsim run`'s flags
//! override. Names and values follow the thesis: Appendix B's sliding-control runs, chapter 3's
//! spring tracking at 0.25-1.5 Hz, and its neighbour-link tests.

use serde::{Deserialize, Serialize};

use crate::contract::LinkMode;
use crate::control::arc::ArcPieces;
use crate::control::force::ControllerKind;
use crate::control::limits::OutputLimits;
use crate::control::model::Estimates;
use crate::control::swim::SwimParams;
use crate::control::velocity::VelocityParams;
use crate::control::waveform::ForceWave;
use crate::daemon::config::Config;
use crate::daemon::link::LinkStudy;
use crate::model::{presets, PlantParams, N_LINKS};
use crate::validate::{in_range, positive, InvalidParam};

/// A neighbouring link moved by position control, `theta = amp sin(2 pi f t)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Neighbor {
    /// Link number, 1..=4.
    pub link: usize,
    /// Amplitude, degrees.
    pub amp_deg: f64,
    /// Frequency, Hz.
    pub freq_hz: f64,
}

/// Relative errors of the controller's estimates against the plant's nominal values
/// (`--param-error be=-0.3,kt=0.2`): `estimate = nominal * (1 + error)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamError {
    /// Bulk modulus.
    pub be: f64,
    /// Valve flow constant.
    pub kt: f64,
    /// Fluid volume.
    pub vt: f64,
    /// Piston area.
    pub a: f64,
    /// Supply pressure.
    pub ps: f64,
}

/// Where the controller's estimates come from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EstimateSource {
    /// The chosen plant's nominal values (what a designer reads off the data sheets).
    Nominal,
    /// Appendix B's `defcons` for link 3 ("ballpark"), with `KtE = 0.9 Kt` for `slide3`.
    AppendixB,
    /// Given, as `link.estimates` takes them (`finsim fit`'s file): the hydraulics, and the
    /// overlap, spool and friction in place of the plant description's in `arc`'s model.
    Given(crate::control::model::LinkEstimates),
}

/// Everything one offline run needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Scenario name.
    pub name: String,
    /// What it reproduces.
    pub description: String,
    /// Plant preset or TOML file.
    pub plant: String,
    /// Force controller of the spring link.
    pub controller: ControllerKind,
    /// The force-controlled link, 1..=4.
    pub link: usize,
    /// Spring constant, N/m.
    pub ks_n_per_m: f64,
    /// Spring reference sinusoid amplitude, m.
    pub x0_amp_m: f64,
    /// Spring reference sinusoid frequency, Hz.
    pub x0_freq_hz: f64,
    /// A neighbour moved meanwhile.
    pub neighbor: Option<Neighbor>,
    /// Controller estimate source.
    pub estimates: EstimateSource,
    /// Estimate errors on top of the source.
    pub param_error: ParamError,
    /// Initial piston velocity of the spring link, m/s.
    pub initial_velocity_m_s: f64,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Metrics start after this, s.
    pub settle_s: f64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Sensor noise seed.
    pub seed: u64,
    /// Output limits on the spring link.
    pub limits: OutputLimits,
    /// Velocity estimator.
    pub velocity: VelocityParams,
    /// Feed the neighbours' inertia coupling forward (`arc` only).
    #[serde(default = "yes")]
    pub coupling: bool,
    /// `arc`'s pieces (all on but for the ablation).
    #[serde(default)]
    pub arc_pieces: ArcPieces,
    /// Run the link in force mode with this reference instead of the spring.
    #[serde(default)]
    pub force: Option<ForceWave>,
}

fn yes() -> bool {
    true
}

impl Scenario {
    /// Check every field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        in_range("link", self.link as f64, 1.0, N_LINKS as f64)?;
        if let Some(w) = &self.force {
            let limit = self.limits.force_limit_n.unwrap_or(1.0e5);
            w.validate(limit).map_err(|e| e.within("force"))?;
        }
        in_range("ks_n_per_m", self.ks_n_per_m, 0.0, 1.0e7)?;
        in_range("x0_amp_m", self.x0_amp_m, 0.0, 0.05)?;
        in_range("x0_freq_hz", self.x0_freq_hz, 0.0, 20.0)?;
        if let Some(nb) = &self.neighbor {
            in_range("neighbor.link", nb.link as f64, 1.0, N_LINKS as f64)?;
            if nb.link == self.link {
                return Err(InvalidParam::new(
                    "neighbor.link",
                    nb.link,
                    "a link other than the force-controlled one",
                ));
            }
            in_range("neighbor.amp_deg", nb.amp_deg, 0.0, 45.0)?;
            in_range("neighbor.freq_hz", nb.freq_hz, 0.0, 5.0)?;
        }
        let pe = &self.param_error;
        for (f, v) in [
            ("be", pe.be),
            ("kt", pe.kt),
            ("vt", pe.vt),
            ("a", pe.a),
            ("ps", pe.ps),
        ] {
            in_range(&format!("param_error.{f}"), v, -0.9, 5.0)?;
        }
        in_range("initial_velocity_m_s", self.initial_velocity_m_s, -2.0, 2.0)?;
        positive("duration_s", self.duration_s, 3600.0)?;
        in_range("settle_s", self.settle_s, 0.0, self.duration_s * 0.99)?;
        in_range("rate_hz", self.rate_hz, 50.0, 20_000.0)?;
        self.check_size()?;
        self.limits.validate().map_err(|e| e.within("limits"))?;
        self.velocity.validate().map_err(|e| e.within("velocity"))
    }
}

/// The most a run's kept periods may take in memory, bytes.
pub const MAX_RUN_BYTES: f64 = 1.0e9;

impl Scenario {
    /// A run keeps every period's sample: refuse one whose samples would not fit in
    /// [`MAX_RUN_BYTES`], naming the longest duration at this rate.
    fn check_size(&self) -> Result<(), InvalidParam> {
        let per = std::mem::size_of::<crate::sim::metrics::Sample>() as f64;
        let bytes = self.duration_s * self.rate_hz * per;
        if bytes <= MAX_RUN_BYTES {
            return Ok(());
        }
        Err(InvalidParam::new(
            "duration_s",
            self.duration_s,
            format!(
                "at most {:.0} s at rate_hz = {} (every period is kept: {:.1} GB, at most {:.0} GB)",
                (MAX_RUN_BYTES / (per * self.rate_hz)).floor(),
                self.rate_hz,
                bytes * 1e-9,
                MAX_RUN_BYTES * 1e-9
            ),
        ))
    }

    /// The loop this scenario runs, in the daemon's vocabulary: the example configuration on
    /// the scenario's plant and rate, the force-controlled link in spring mode (force mode with
    /// [`Self::force`]) with the scenario's controller and spring, the other links in position
    /// mode, still or swinging as the neighbour, the coupling feedforward as asked.
    pub fn config(&self) -> Config {
        let mut c = Config::example();
        let fl = self.link - 1;
        c.plant = self.plant.clone();
        c.rate_hz = self.rate_hz;
        c.coupling_feedforward = self.coupling;
        c.swim = SwimParams {
            freq_hz: self.neighbor.map_or(0.0, |nb| nb.freq_hz),
            amp_deg: std::array::from_fn(|n| match self.neighbor {
                Some(nb) if nb.link - 1 == n => nb.amp_deg,
                _ => 0.0,
            }),
            phase_deg: [0.0; N_LINKS],
        };
        let wave = self.force.unwrap_or_default();
        for (n, l) in c.link.iter_mut().enumerate() {
            l.mode = match (n == fl, self.force.is_some()) {
                (true, true) => LinkMode::Force,
                (true, false) => LinkMode::Spring,
                (false, _) => LinkMode::Position,
            };
            l.controller = self.controller;
            l.ks_n_per_m = self.ks_n_per_m;
            l.x0_mm = 0.0;
            l.x0_amp_mm = self.x0_amp_m * 1e3;
            l.x0_freq_hz = self.x0_freq_hz;
            l.force_n = wave.offset_n;
            l.force_amp_n = wave.amp_n;
            l.force_freq_hz = wave.freq_hz;
            l.force_wave = wave.shape;
            l.position_mm = 0.0;
            l.position_hz = 0.0;
            l.ident = None;
            l.estimates = match self.estimates {
                EstimateSource::Given(e) if n == fl => Some(e),
                _ => None,
            };
        }
        c
    }

    /// What the thesis's runs change in each link's build beyond [`Self::config`]: the
    /// force-controlled link's estimates ([`Self::estimates`]) and limits, the initial piston
    /// velocity, `arc`'s pieces, the velocity estimate, and no fade-in, soft position limit or
    /// tracking limit on any link.
    pub fn studies(&self, plant: &PlantParams) -> Result<[LinkStudy; N_LINKS], InvalidParam> {
        let fl = self.link - 1;
        if let EstimateSource::Given(e) = self.estimates {
            e.validate().map_err(|e| e.within("estimates"))?;
        }
        let est = self.estimates(plant, fl);
        est.validate().map_err(|e| e.within("estimates"))?;
        Ok(std::array::from_fn(|n| LinkStudy {
            arc_pieces: self.arc_pieces,
            initial_velocity_m_s: if n == fl {
                self.initial_velocity_m_s
            } else {
                0.0
            },
            open_gate: Some(if n == fl {
                self.limits
            } else {
                OutputLimits::NONE
            }),
            fade_in_s: 0.0,
            velocity: Some(self.velocity),
            estimates: (n == fl).then_some(est),
        }))
    }

    /// The controller's estimates of link `n`: from the scenario's source, with its errors.
    pub fn estimates(&self, plant: &PlantParams, n: usize) -> Estimates {
        let base = match self.estimates {
            EstimateSource::Nominal => crate::control::design::nominal_estimates(plant, n),
            EstimateSource::Given(e) => e.hydraulics,
            EstimateSource::AppendixB => {
                // defcons: "KtE = Kt*0.9; A_E = A; PsE = Ps; BpE = Bp;" (slide3 only; slide2
                // uses Kt)
                let kt_factor = if self.controller == ControllerKind::Slide3 {
                    0.9
                } else {
                    1.0
                };
                Estimates {
                    area_m2: presets::A3_M2,
                    kt: 9.6e-9 * kt_factor,
                    ps_pa: 8.27e6,
                    volume_m3: 0.02,
                    bulk_modulus_pa: presets::BE_PA,
                }
            }
        };
        let pe = &self.param_error;
        Estimates {
            area_m2: base.area_m2 * (1.0 + pe.a),
            kt: base.kt * (1.0 + pe.kt),
            ps_pa: base.ps_pa * (1.0 + pe.ps),
            volume_m3: base.volume_m3 * (1.0 + pe.vt),
            bulk_modulus_pa: base.bulk_modulus_pa * (1.0 + pe.be),
        }
    }
}

fn base(name: &str, description: &str) -> Scenario {
    Scenario {
        name: name.into(),
        description: description.into(),
        plant: "vcuuv".into(),
        controller: ControllerKind::Linear,
        link: 3,
        ks_n_per_m: 20_000.0,
        x0_amp_m: 0.0,
        x0_freq_hz: 0.0,
        neighbor: None,
        estimates: EstimateSource::Nominal,
        param_error: ParamError::default(),
        initial_velocity_m_s: 0.0,
        duration_s: 20.0,
        settle_s: 5.0,
        rate_hz: 400.0,
        seed: 1,
        limits: OutputLimits {
            u_max: 1.0,
            slew_per_s: Some(400.0),
            force_limit_n: Some(450.0),
        },
        velocity: VelocityParams {
            cutoff_hz: Some(40.0),
        },
        coupling: true,
        arc_pieces: ArcPieces::ALL_ON,
        force: None,
    }
}

fn thesis(name: &str, controller: ControllerKind, description: &str) -> Scenario {
    Scenario {
        plant: "thesis-matlab".into(),
        controller,
        ks_n_per_m: 3000.0,
        estimates: EstimateSource::AppendixB,
        initial_velocity_m_s: 0.2,
        duration_s: 4.0,
        settle_s: 0.5,
        limits: OutputLimits::NONE,
        velocity: VelocityParams { cutoff_hz: None },
        ..base(name, description)
    }
}

/// Every named scenario.
pub fn all() -> Vec<Scenario> {
    let mut v = vec![
        thesis(
            "thesis-slide2",
            ControllerKind::Slide2,
            "Appendix B slide2/show2: link 3 alone, Ks = 3000, x = [0, 0.2 m/s, 0], 4 s (fig 4-4..4-6)",
        ),
        thesis(
            "thesis-slide3",
            ControllerKind::Slide3,
            "Appendix B slide3/show3: boundary layer, KtE = 0.9 Kt (fig 4-7, 4-8)",
        ),
    ];
    for (f, tag) in [(0.25, "0.25"), (0.5, "0.5"), (1.0, "1.0"), (1.5, "1.5")] {
        v.push(Scenario {
            x0_amp_m: 0.00414,
            x0_freq_hz: f,
            ..base(
                &format!("spring-{tag}hz"),
                &format!("chapter 3: link 3 spring Ks = 20000, x0 4.14 mm (+-8 deg) at {f} Hz (fig 3-4..3-7)"),
            )
        });
    }
    for (link, amp, f) in [(2, 8.0, 0.5), (2, 8.0, 1.0), (4, 30.0, 0.5), (4, 30.0, 1.0)] {
        v.push(Scenario {
            neighbor: Some(Neighbor {
                link,
                amp_deg: amp,
                freq_hz: f,
            }),
            ..base(
                &format!("neighbor-link{link}-{f:.1}hz"),
                &format!("chapter 3: link 3 stationary spring, link {link} moving +-{amp} deg at {f} Hz (fig 3-8..3-11)"),
            )
        });
    }
    v
}

/// A named scenario.
pub fn by_name(name: &str) -> Option<Scenario> {
    all().into_iter().find(|s| s.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_the_issue_s() {
        let names: Vec<String> = all().into_iter().map(|s| s.name).collect();
        assert_eq!(
            names,
            [
                "thesis-slide2",
                "thesis-slide3",
                "spring-0.25hz",
                "spring-0.5hz",
                "spring-1.0hz",
                "spring-1.5hz",
                "neighbor-link2-0.5hz",
                "neighbor-link2-1.0hz",
                "neighbor-link4-0.5hz",
                "neighbor-link4-1.0hz"
            ]
        );
        for s in all() {
            s.validate().unwrap();
        }
    }
}
