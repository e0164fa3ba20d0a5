//! Operator commands (`finctl set`, `swim`, `estop`, `reset`; `finctl
//! ident`, `finctl set --estimates`) and how the daemon
//! decides on them. Pure: a command is applied to a copy of the running [`Config`], the copy
//! is validated whole against the configuration's own bounds (the same `validate()` a file
//! gets, plus the swim excursion check of [`Params::build`]) and built into new [`Params`],
//! or it is rejected with the reason and nothing changes. The e-stop is always accepted.
//! Runs on the daemon's main thread, never on the control thread: it allocates.

use thiserror::Error;

use super::config::Config;
use super::cycle::{BuildError, Params};
use super::ident::IdentConfig;
use crate::contract::LinkMode;
use crate::control::force::ControllerKind;
use crate::control::model::LinkEstimates;
use crate::control::spring::RestPoint;
use crate::control::swim::SwimParams;
use crate::model::N_LINKS;
use crate::validate::InvalidParam;

/// What may change on one link; `None` keeps the running value.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkChange {
    /// Mode.
    pub mode: Option<LinkMode>,
    /// Force controller.
    pub controller: Option<ControllerKind>,
    /// Spring constant, N/m.
    pub ks_n_per_m: Option<f64>,
    /// Spring rest position, mm.
    pub x0_mm: Option<f64>,
    /// Rest-position sinusoid amplitude, mm.
    pub x0_amp_mm: Option<f64>,
    /// Rest-position sinusoid frequency, Hz.
    pub x0_freq_hz: Option<f64>,
    /// Force reference (force mode), N.
    pub force_n: Option<f64>,
    /// Position offset (position mode), mm.
    pub position_mm: Option<f64>,
    /// What the spring's rest point follows; the swim wave sets its own sinusoid's amplitude
    /// and frequency to 0 unless the same change gives them.
    pub x0: Option<RestPoint>,
}

/// What may change in the swim wave; `None` keeps the running value.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SwimChange {
    /// Frequency, Hz.
    pub freq_hz: Option<f64>,
    /// Amplitude per link, deg.
    pub amp_deg: [Option<f64>; N_LINKS],
    /// Phase per link, deg.
    pub phase_deg: [Option<f64>; N_LINKS],
}

/// One operator command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Change link `link` (0-based).
    SetLink {
        /// Link, 0-based.
        link: usize,
        /// The change.
        change: LinkChange,
    },
    /// Change the swim wave.
    Swim(SwimChange),
    /// Latch the e-stop: every valve neutral until a reset of all links.
    EStop,
    /// Reset the links of the mask (bit n = link n); all four also clears the e-stop.
    Reset {
        /// Link mask, 1..=0x0F.
        mask: u8,
    },
    /// Run an identification experiment on link `link`, then return it to the mode it runs
    /// now (the experiment's `then` is set from it; what the request says there is ignored).
    Ident {
        /// Link, 0-based.
        link: usize,
        /// The experiment.
        exp: IdentConfig,
    },
    /// Give link `link`'s controller new estimates (`finsim fit`'s block).
    Estimates {
        /// Link, 0-based.
        link: usize,
        /// The estimates.
        est: LinkEstimates,
    },
}

/// Why a command is refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Rejected {
    /// No such link.
    #[error("unknown link {link}: links are 1..=4")]
    UnknownLink {
        /// As the operator numbered it (1-based).
        link: usize,
    },
    /// A reset that names no link.
    #[error("reset mask {mask:#010b} names no link, or one beyond 4: links are 1..=4")]
    EmptyReset {
        /// The mask.
        mask: u8,
    },
    /// A change that changes nothing.
    #[error("nothing to change: give at least one value")]
    Empty,
    /// The changed configuration leaves the configuration's bounds.
    #[error("{0}")]
    OutOfBounds(InvalidParam),
    /// The changed configuration does not build (a controller refuses the values).
    #[error("{0}")]
    Build(String),
    /// The request itself is not a command (a wrong version, an unknown code).
    #[error("malformed command: {0}")]
    Malformed(String),
    /// Not in the daemon's present state (a faulted link asked for an experiment).
    #[error("{0}")]
    NotNow(String),
    /// A spring predicted past the soft position limit, not allowed there.
    #[error("{0}")]
    PastSoftLimit(String),
    /// Expired, or already taken: a late or replayed request.
    #[error("stale request: {0}")]
    Stale(String),
}

impl LinkChange {
    fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    fn apply(&self, l: &mut super::config::LinkConfig) {
        let set = |dst: &mut f64, v: Option<f64>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        if let Some(m) = self.mode {
            l.mode = m;
        }
        if let Some(k) = self.controller {
            l.controller = k;
        }
        set(&mut l.ks_n_per_m, self.ks_n_per_m);
        set(&mut l.x0_mm, self.x0_mm);
        set(&mut l.x0_amp_mm, self.x0_amp_mm);
        set(&mut l.x0_freq_hz, self.x0_freq_hz);
        set(&mut l.force_n, self.force_n);
        set(&mut l.position_mm, self.position_mm);
        if let Some(r) = self.x0 {
            l.x0 = r;
            if r == RestPoint::Swim {
                l.x0_amp_mm = self.x0_amp_mm.unwrap_or(0.0);
                l.x0_freq_hz = self.x0_freq_hz.unwrap_or(0.0);
            }
        }
    }
}

impl SwimChange {
    fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// Set the values it gives in the swim wave's configuration.
    fn apply(&self, swim: &mut SwimParams) {
        if let Some(f) = self.freq_hz {
            swim.freq_hz = f;
        }
        for n in 0..N_LINKS {
            if let Some(a) = self.amp_deg[n] {
                swim.amp_deg[n] = a;
            }
            if let Some(p) = self.phase_deg[n] {
                swim.phase_deg[n] = p;
            }
        }
    }
}

/// ` k=v` when the value is given, nothing otherwise.
fn num(f: &mut std::fmt::Formatter<'_>, k: &str, v: Option<f64>) -> std::fmt::Result {
    match v {
        Some(v) => write!(f, " {k}={v}"),
        None => Ok(()),
    }
}

/// A link change as the log shows it: the link (1-based) and each value it gives.
fn write_link_change(
    f: &mut std::fmt::Formatter<'_>,
    link: usize,
    c: &LinkChange,
) -> std::fmt::Result {
    write!(f, "set link {}:", link + 1)?;
    if let Some(m) = c.mode {
        write!(f, " mode={m:?}")?;
    }
    if let Some(k) = c.controller {
        write!(f, " controller={}", k.name())?;
    }
    num(f, "ks_n_per_m", c.ks_n_per_m)?;
    num(f, "x0_mm", c.x0_mm)?;
    num(f, "x0_amp_mm", c.x0_amp_mm)?;
    num(f, "x0_freq_hz", c.x0_freq_hz)?;
    num(f, "force_n", c.force_n)?;
    num(f, "position_mm", c.position_mm)?;
    if let Some(r) = c.x0 {
        write!(f, " x0={}", r.name())?;
    }
    Ok(())
}

/// A swim change as the log shows it: each value it gives, per link by 0-based index.
fn write_swim(f: &mut std::fmt::Formatter<'_>, s: &SwimChange) -> std::fmt::Result {
    write!(f, "swim:")?;
    num(f, "freq_hz", s.freq_hz)?;
    for n in 0..N_LINKS {
        num(f, &format!("amp_deg[{n}]"), s.amp_deg[n])?;
        num(f, &format!("phase_deg[{n}]"), s.phase_deg[n])?;
    }
    Ok(())
}

impl std::fmt::Display for Command {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Command::SetLink { link, change: c } => write_link_change(f, *link, c),
            Command::Swim(s) => write_swim(f, s),
            Command::EStop => write!(f, "e-stop"),
            Command::Reset { mask } => write!(f, "reset mask {mask:#06b}"),
            Command::Ident { link, exp: e } => write!(
                f,
                "ident link {}: {} amp={} f0_hz={} f1_hz={} amp_f1={:?} step_s={} duration_s={} \
                 max_excursion_mm={}",
                link + 1,
                e.excitation.signal.name(),
                e.excitation.amp,
                e.excitation.f0_hz,
                e.excitation.f1_hz,
                e.excitation.amp_f1,
                e.excitation.step_s,
                e.excitation.duration_s,
                e.max_excursion_mm
            ),
            Command::Estimates { link, est: e } => write!(
                f,
                "estimates link {}: area_m2={} kt={} ps_pa={} volume_m3={} bulk_modulus_pa={} \
                 dead_zone={:?} spool_hz={:?} spool_damping={:?} coulomb_n={:?}",
                link + 1,
                e.hydraulics.area_m2,
                e.hydraulics.kt,
                e.hydraulics.ps_pa,
                e.hydraulics.volume_m3,
                e.hydraulics.bulk_modulus_pa,
                e.identified.dead_zone,
                e.identified.spool_hz,
                e.identified.spool_damping,
                e.identified.coulomb_n
            ),
        }
    }
}

impl Command {
    /// The running configuration with this command applied, validated; `Ok(None)` for
    /// the e-stop and resets, which change no configuration.
    pub fn apply_to(&self, running: &Config) -> Result<Option<Config>, Rejected> {
        let mut cfg = running.clone();
        match *self {
            Command::EStop => return Ok(None),
            Command::Reset { mask } => {
                return if mask & 0x0F == 0 || mask & !0x0F != 0 {
                    Err(Rejected::EmptyReset { mask })
                } else {
                    Ok(None)
                };
            }
            Command::SetLink { link, change } => {
                if link >= N_LINKS {
                    return Err(Rejected::UnknownLink { link: link + 1 });
                }
                if change.is_empty() {
                    return Err(Rejected::Empty);
                }
                change.apply(&mut cfg.link[link]);
            }
            Command::Ident { link, exp } => start_ident(&mut cfg, link, exp)?,
            Command::Estimates { link, est } => {
                let l = cfg
                    .link
                    .get_mut(link)
                    .ok_or(Rejected::UnknownLink { link: link + 1 })?;
                l.estimates = Some(est);
            }
            Command::Swim(s) => {
                if s.is_empty() {
                    return Err(Rejected::Empty);
                }
                s.apply(&mut cfg.swim);
            }
        }
        cfg.validate().map_err(Rejected::OutOfBounds)?;
        // a new experiment is checked always, any other change when it makes the pairing
        if matches!(self, Command::Ident { .. }) || pid_beside_experiment(running).is_none() {
            refuse_pid_beside_experiment(&cfg)?;
        }
        Ok(Some(cfg))
    }

    /// Decide: the new parameters to hand to the loop (`None`: nothing to rebuild), or why not.
    pub fn decide(&self, running: &Config) -> Result<Option<Params>, Rejected> {
        let Some(cfg) = self.apply_to(running)? else {
            return Ok(None);
        };
        cfg.refuse_swing()
            .map_err(|e| Rejected::PastSoftLimit(e.to_string()))?;
        Params::build(&cfg).map(Some).map_err(|e| match e {
            BuildError::Invalid(i) => Rejected::OutOfBounds(i),
            e => Rejected::Build(e.to_string()),
        })
    }
}

/// What link `k` runs or will run: an experiment's link counts as the mode it returns to.
fn runs(cfg: &Config, k: usize) -> LinkMode {
    let l = &cfg.link[k];
    match (l.mode, l.ident) {
        (LinkMode::Ident, Some(i)) => i.then,
        (m, _) => m,
    }
}

/// A link in (or after) an experiment and another that holds, or returns to, position on the
/// PID, 0-based: the PID's crossover is past its link's hydraulic damping, unstable past the
/// valve's overlap (`daemon::margins`), and an experiment that drives it there starts a limit
/// cycle; the loop over `arc` (`position_hz` > 0) settles (`tests/ident.rs`).
fn pid_beside_experiment(cfg: &Config) -> Option<(usize, usize)> {
    let on_pid = |k: usize| runs(cfg, k) == LinkMode::Position && cfg.link[k].position_hz == 0.0;
    (0..N_LINKS)
        .filter(|&e| cfg.link[e].mode == LinkMode::Ident)
        .find_map(|e| (0..N_LINKS).find(|&k| k != e && on_pid(k)).map(|k| (e, k)))
}

/// Refuse `cfg` when an experiment's link has a neighbour on the position PID.
fn refuse_pid_beside_experiment(cfg: &Config) -> Result<(), Rejected> {
    match pid_beside_experiment(cfg) {
        None => Ok(()),
        Some((exp, pid)) => Err(Rejected::NotNow(format!(
            "link {} holds position on the PID (position_hz = 0), which can fall into a limit \
             cycle once an experiment excites the chain; give it position_hz = 3 (the loop \
             over arc), or set it off (or force, spring), while link {} is in ident mode",
            pid + 1,
            exp + 1
        ))),
    }
}

/// Put link `link` of `cfg` into the experiment `exp`, returning afterwards to what it runs
/// now; refused for an unknown link.
fn start_ident(cfg: &mut Config, link: usize, exp: IdentConfig) -> Result<(), Rejected> {
    if link >= N_LINKS {
        return Err(Rejected::UnknownLink { link: link + 1 });
    }
    let l = &mut cfg.link[link];
    // back to what it runs now (a running experiment's own `then`)
    let then = match (l.mode, l.ident) {
        (LinkMode::Ident, Some(i)) => i.then,
        (m, _) => m,
    };
    l.ident = Some(IdentConfig { then, ..exp });
    l.mode = LinkMode::Ident;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::excitation::ExcitationConfig;
    use crate::control::model::Identified;

    fn example() -> Config {
        Config::from_toml(include_str!("../../systemd/finforced.toml"), "t").unwrap()
    }

    fn set(link: usize, change: LinkChange) -> Command {
        Command::SetLink { link, change }
    }

    #[test]
    fn a_spring_put_on_the_swim_wave_drops_its_own_sinusoid() {
        let run = example();
        let on_wave = set(
            2,
            LinkChange {
                x0: Some(RestPoint::Swim),
                ..LinkChange::default()
            },
        );
        let new = on_wave.apply_to(&run).unwrap().unwrap();
        let l = &new.link[2];
        assert_eq!(
            (l.x0, l.x0_amp_mm, l.x0_freq_hz),
            (RestPoint::Swim, 0.0, 0.0)
        );
        // given in the same change, the sinusoid is validated as given
        let both = set(
            2,
            LinkChange {
                x0: Some(RestPoint::Swim),
                x0_amp_mm: Some(2.0),
                ..LinkChange::default()
            },
        );
        let e = both.decide(&run).unwrap_err().to_string();
        assert!(e.contains("x0_amp_mm") && e.contains("swim"), "{e}");
        // and back: its own rest point, the sinusoid as it was left
        let own = set(
            2,
            LinkChange {
                x0: Some(RestPoint::Own),
                ..LinkChange::default()
            },
        );
        let back = own.apply_to(&new).unwrap().unwrap();
        assert_eq!(back.link[2].x0, RestPoint::Own);
        assert_eq!(on_wave.to_string(), "set link 3: x0=swim");
    }

    #[test]
    fn a_command_that_swings_a_spring_past_the_soft_limit_is_refused_unless_allowed() {
        let mut run = example();
        // the example's spring at 40 kN/m stays within beside the swim; 20 kN/m does not
        run.link[2].ks_n_per_m = 40_000.0;
        run.link[2].allow_past_soft_limit = false;
        let soft = set(
            2,
            LinkChange {
                ks_n_per_m: Some(20_000.0),
                ..LinkChange::default()
            },
        );
        let e = soft.decide(&run).map(|_| ()).unwrap_err();
        assert!(matches!(e, Rejected::PastSoftLimit(_)), "{e}");
        let text = e.to_string();
        assert!(
            text.contains("refused: link 3") && text.contains("allow_past_soft_limit = true"),
            "{text}"
        );
        run.link[2].allow_past_soft_limit = true;
        assert!(soft.decide(&run).unwrap().is_some());
    }

    #[test]
    fn a_spring_change_touches_that_link_only() {
        let run = example();
        let c = set(
            2,
            LinkChange {
                ks_n_per_m: Some(35_000.0),
                x0_mm: Some(-2.0),
                ..LinkChange::default()
            },
        );
        let new = c.apply_to(&run).unwrap().unwrap();
        assert_eq!(new.link[2].ks_n_per_m, 35_000.0);
        assert_eq!(new.link[2].x0_mm, -2.0);
        assert_eq!(new.link[2].x0_amp_mm, run.link[2].x0_amp_mm);
        let mut back = new.clone();
        back.link[2] = run.link[2];
        assert_eq!(back, run);
        let p = c.decide(&run).unwrap().unwrap();
        assert_eq!(p.links[2].spring.ks_n_per_m, 35_000.0);
    }

    #[test]
    fn out_of_bounds_values_are_named_with_the_operators_link_number() {
        let run = example();
        let e = set(
            2,
            LinkChange {
                ks_n_per_m: Some(5.0e6),
                ..LinkChange::default()
            },
        )
        .decide(&run)
        .unwrap_err();
        assert!(
            e.to_string().starts_with("link 3: ks_n_per_m = 5000000"),
            "{e}"
        );
        let e = set(
            0,
            LinkChange {
                force_n: Some(2500.0),
                ..LinkChange::default()
            },
        )
        .decide(&run)
        .unwrap_err();
        assert!(e.to_string().contains("link 1: force_n"), "{e}");
        let e = Command::Swim(SwimChange {
            freq_hz: Some(9.0),
            ..SwimChange::default()
        })
        .decide(&run)
        .unwrap_err();
        assert!(e.to_string().contains("swim.freq_hz"), "{e}");
        let e = set(
            1,
            LinkChange {
                x0_mm: Some(f64::NAN),
                ..LinkChange::default()
            },
        )
        .decide(&run)
        .unwrap_err();
        assert!(e.to_string().contains("link 2: x0_mm = NaN"), "{e}");
    }

    #[test]
    fn unknown_links_empty_changes_and_empty_resets_are_refused() {
        let run = example();
        let e = set(
            4,
            LinkChange {
                ks_n_per_m: Some(1.0),
                ..LinkChange::default()
            },
        )
        .decide(&run)
        .unwrap_err();
        assert_eq!(e, Rejected::UnknownLink { link: 5 });
        assert_eq!(
            set(0, LinkChange::default()).decide(&run),
            Err(Rejected::Empty)
        );
        assert_eq!(
            Command::Swim(SwimChange::default()).decide(&run),
            Err(Rejected::Empty)
        );
        assert!(Command::Reset { mask: 0 }.decide(&run).is_err());
        assert!(Command::Reset { mask: 0x10 }.decide(&run).is_err());
        assert_eq!(Command::Reset { mask: 0x0F }.decide(&run), Ok(None));
        assert_eq!(Command::EStop.decide(&run), Ok(None));
    }

    #[test]
    fn a_swim_change_keeps_the_other_links() {
        let run = example();
        let mut s = SwimChange {
            freq_hz: Some(0.5),
            ..SwimChange::default()
        };
        s.amp_deg[1] = Some(3.0);
        let new = Command::Swim(s).apply_to(&run).unwrap().unwrap();
        assert_eq!(new.swim.freq_hz, 0.5);
        assert_eq!(new.swim.amp_deg, [4.0, 3.0, 0.0, 12.0]);
        assert_eq!(new.swim.phase_deg, run.swim.phase_deg);
    }

    /// The example with every link but link 3 off: the bench set-up of an experiment.
    fn bench() -> Config {
        let mut c = example();
        for n in [0, 1, 3] {
            c.link[n].mode = LinkMode::Off;
        }
        c
    }

    #[test]
    fn an_experiment_is_refused_only_beside_position_links_on_the_pid() {
        let c = Command::Ident {
            link: 2,
            exp: IdentConfig::default(),
        };
        // the example's position links run the loop over arc: allowed
        assert!(c.decide(&example()).unwrap().is_some());
        let mut run = example();
        run.link[3].position_hz = 0.0;
        let e = c.decide(&run).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("link 4 holds position on the PID (position_hz = 0)"),
            "{e}"
        );
        // the link itself may hold position on the PID before
        let mut run = bench();
        run.link[2].mode = LinkMode::Position;
        run.link[2].position_hz = 0.0;
        assert!(c.decide(&run).is_ok());
        // a neighbour that returns to the PID after its own experiment counts as on it
        let mut run = bench();
        run.link[0].mode = LinkMode::Ident;
        run.link[0].position_hz = 0.0;
        run.link[0].ident = Some(IdentConfig {
            then: LinkMode::Position,
            ..IdentConfig::default()
        });
        let e = c.decide(&run).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("link 1 holds position on the PID"),
            "{e}"
        );
        // and a neighbour put on the PID while an experiment's link is in ident mode
        let mut off_on_pid = bench();
        off_on_pid.link[3].position_hz = 0.0;
        let during = c.apply_to(&off_on_pid).unwrap().unwrap();
        let to_position = Command::SetLink {
            link: 3,
            change: LinkChange {
                mode: Some(LinkMode::Position),
                ..LinkChange::default()
            },
        };
        let e = to_position.decide(&during).unwrap_err();
        assert!(
            e.to_string().contains("while link 3 is in ident mode"),
            "{e}"
        );
        // the loop over arc is allowed there
        let during = c.apply_to(&bench()).unwrap().unwrap();
        assert!(to_position.decide(&during).is_ok());
    }

    #[test]
    fn an_experiment_returns_to_the_mode_the_link_ran_and_bad_ones_are_named() {
        let run = bench();
        let exp = IdentConfig {
            then: LinkMode::Force,
            ..IdentConfig::default()
        };
        let c = Command::Ident { link: 2, exp };
        let new = c.apply_to(&run).unwrap().unwrap();
        assert_eq!(new.link[2].mode, LinkMode::Ident);
        // `then` is what the link ran (spring), not what the request said
        assert_eq!(new.link[2].ident.unwrap().then, LinkMode::Spring);
        // a second experiment while one runs still returns to the spring
        let again = c.apply_to(&new).unwrap().unwrap();
        assert_eq!(again.link[2].ident.unwrap().then, LinkMode::Spring);
        let p = c.decide(&run).unwrap().unwrap();
        assert!(p.links[2].ident.is_some());
        let bad = Command::Ident {
            link: 2,
            exp: IdentConfig::from_excitation(ExcitationConfig {
                amp: 1.5,
                ..ExcitationConfig::default()
            }),
        };
        let e = bad.decide(&run).unwrap_err();
        assert!(e.to_string().starts_with("link 3: ident.amp = 1.5"), "{e}");
        let far = Command::Ident { link: 7, exp };
        assert_eq!(far.decide(&run), Err(Rejected::UnknownLink { link: 8 }));
    }

    #[test]
    fn estimates_are_validated_whole() {
        let run = example();
        let est = LinkEstimates::hydraulic(crate::control::design::nominal_estimates(
            &crate::model::presets::vcuuv(),
            2,
        ));
        let good = LinkEstimates {
            identified: Identified {
                dead_zone: Some(0.03),
                spool_hz: Some(45.0),
                ..est.identified
            },
            ..est
        };
        let p = Command::Estimates { link: 2, est: good }
            .decide(&run)
            .unwrap()
            .unwrap();
        assert_eq!(p.config.link[2].estimates, Some(good));
        let bad = LinkEstimates {
            identified: Identified {
                spool_damping: Some(0.0),
                ..est.identified
            },
            ..est
        };
        let e = Command::Estimates { link: 2, est: bad }
            .decide(&run)
            .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("link 3: estimates.spool_damping = 0"),
            "{e}"
        );
    }

    #[test]
    fn a_mode_and_controller_change_builds() {
        let run = example();
        let p = set(
            2,
            LinkChange {
                mode: Some(LinkMode::Force),
                controller: Some(ControllerKind::Slide3),
                force_n: Some(-100.0),
                ..LinkChange::default()
            },
        )
        .decide(&run)
        .unwrap()
        .unwrap();
        assert_eq!(p.links[2].mode, LinkMode::Force);
        assert_eq!(p.links[2].kind, ControllerKind::Slide3);
        assert_eq!(p.links[2].force_wave.offset_n, -100.0);
    }
}
