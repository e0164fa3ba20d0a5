//! Fault injection for the plant emulator (`finsim can --fault SPEC`), so that fault tests can
//! make the vehicle's nodes misbehave on purpose.
//!
//! `SPEC` is `KIND[:KEY=VALUE,...]`. Kinds: `drop` (sensor/status frames lost, `rate=P` per
//! frame or a burst of `count=N`), `bad-crc`, `frozen-counter`, `stuck` (a link's readings
//! freeze, counter still advancing), `out-of-range` (a reading beyond the DBC range), `silence`
//! (the nodes stop sending), `hpu-loss` (supply pressure falls to `to-mpa=` with time constant
//! `tau=`), `delay` (frames sent `ms=` late). Keys: `link=1..4` or `frame=hpu|valve-status`
//! (the target), `at=S` (start, emulator time from the first SYNC), `for=S` (duration, default
//! to the end), `count=N` (frames affected, then the fault ends). Times are emulator time, so a
//! lock-step run is deterministic.

use std::str::FromStr;

use thiserror::Error;

use crate::model::N_LINKS;

/// Which frame a fault hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// `SENSOR_L<n+1>`.
    Link(usize),
    /// `HPU_STATUS`.
    Hpu,
    /// `VALVE_STATUS`.
    ValveStatus,
}

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// Frames not sent: each with probability `rate`, or all of them (a burst, with `count`).
    Drop {
        /// Probability per frame, 1 for a burst.
        rate: f64,
    },
    /// CRC byte corrupted.
    BadCrc,
    /// Alive counter stays at its value when the fault starts.
    FrozenCounter,
    /// Readings stay at their value when the fault starts.
    Stuck,
    /// A reading beyond the DBC range (force 5 kN, supply 25 MPa).
    OutOfRange,
    /// No node sends anything.
    Silence,
    /// Supply pressure decays to `to_pa` with time constant `tau_s`.
    HpuLoss {
        /// Final pressure, Pa.
        to_pa: f64,
        /// Time constant, s.
        tau_s: f64,
    },
    /// Frames sent this late.
    Delay {
        /// Delay, s.
        delay_s: f64,
    },
}

/// One `--fault` flag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    /// What.
    pub kind: FaultKind,
    /// Whose frames (`None` for `silence` and `hpu-loss`).
    pub target: Option<Target>,
    /// Start, s of emulator time.
    pub at_s: f64,
    /// Duration, s (`None`: to the end).
    pub for_s: Option<f64>,
    /// Frames affected (`None`: no limit).
    pub count: Option<u32>,
}

/// A spec that does not parse; says which part.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("--fault {spec:?}: {what}")]
pub struct FaultParseError {
    /// The whole spec.
    pub spec: String,
    /// What is wrong.
    pub what: String,
}

const KINDS: &str = "drop, bad-crc, frozen-counter, stuck, out-of-range, silence, hpu-loss, delay";

impl FaultSpec {
    /// Is it active at emulator time `t`?
    pub fn window_contains(&self, t: f64) -> bool {
        t >= self.at_s && self.for_s.is_none_or(|d| t < self.at_s + d)
    }

    /// Does it hit frames of `target`?
    pub fn hits(&self, target: Target) -> bool {
        self.target == Some(target)
    }
}

impl FromStr for FaultSpec {
    type Err = FaultParseError;

    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let err = |what: String| FaultParseError {
            spec: spec.to_string(),
            what,
        };
        let (kind, args) = spec.split_once(':').unwrap_or((spec, ""));
        let mut p = Parsed::default();
        for kv in args.split(',').filter(|s| !s.is_empty()) {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| err(format!("{kv:?} is not KEY=VALUE")))?;
            p.set(k, v).map_err(err)?;
        }
        let needs_target = !matches!(kind, "silence" | "hpu-loss");
        if needs_target && p.target.is_none() {
            return Err(err("needs link=1..4 or frame=hpu|valve-status".into()));
        }
        if !needs_target && p.target.is_some() {
            return Err(err(format!("{kind} hits every frame: no link= or frame=")));
        }
        let only_link = matches!(kind, "stuck" | "out-of-range")
            && matches!(p.target, Some(Target::ValveStatus));
        if only_link {
            return Err(err(format!("{kind} applies to link=N or frame=hpu")));
        }
        let kind = match kind {
            "drop" => match (p.rate, p.count) {
                (Some(_), Some(_)) => {
                    return Err(err("drop takes rate= or count=, not both".into()))
                }
                (Some(rate), None) => FaultKind::Drop { rate },
                (None, _) => FaultKind::Drop { rate: 1.0 },
            },
            "bad-crc" => FaultKind::BadCrc,
            "frozen-counter" => FaultKind::FrozenCounter,
            "stuck" => FaultKind::Stuck,
            "out-of-range" => FaultKind::OutOfRange,
            "silence" => FaultKind::Silence,
            "hpu-loss" => FaultKind::HpuLoss {
                to_pa: p.to_mpa.unwrap_or(1.0) * 1e6,
                tau_s: p.tau.unwrap_or(0.1),
            },
            "delay" => FaultKind::Delay {
                delay_s: p.ms.ok_or_else(|| err("delay needs ms=".into()))? * 1e-3,
            },
            other => return Err(err(format!("unknown kind {other:?} (one of {KINDS})"))),
        };
        Ok(FaultSpec {
            kind,
            target: p.target,
            at_s: p.at.unwrap_or(0.0),
            for_s: p.for_s,
            count: p.count,
        })
    }
}

#[derive(Default)]
struct Parsed {
    target: Option<Target>,
    at: Option<f64>,
    for_s: Option<f64>,
    count: Option<u32>,
    rate: Option<f64>,
    ms: Option<f64>,
    to_mpa: Option<f64>,
    tau: Option<f64>,
}

impl Parsed {
    fn set(&mut self, k: &str, v: &str) -> Result<(), String> {
        let num = |lo: f64, hi: f64| -> Result<f64, String> {
            let x: f64 = v
                .parse()
                .map_err(|_| format!("{k}={v:?} is not a number"))?;
            if (lo..=hi).contains(&x) {
                Ok(x)
            } else {
                Err(format!("{k}={x} outside [{lo}, {hi}]"))
            }
        };
        match k {
            "link" => {
                let n = num(1.0, N_LINKS as f64)?;
                if n.fract() != 0.0 {
                    return Err(format!("link={v} is not 1..4"));
                }
                self.target = Some(Target::Link(n as usize - 1));
            }
            "frame" => {
                self.target = Some(match v {
                    "hpu" => Target::Hpu,
                    "valve-status" => Target::ValveStatus,
                    _ => return Err(format!("frame={v:?}: hpu or valve-status")),
                })
            }
            "at" => self.at = Some(num(0.0, 1e6)?),
            "for" => self.for_s = Some(num(0.0, 1e6)?),
            "count" => self.count = Some(num(1.0, 1e9)? as u32),
            "rate" => self.rate = Some(num(0.0, 1.0)?),
            "ms" => self.ms = Some(num(0.0, 1000.0)?),
            "to-mpa" => self.to_mpa = Some(num(0.0, 35.0)?),
            "tau" => self.tau = Some(num(1e-3, 100.0)?),
            _ => {
                return Err(format!(
                    "unknown key {k:?} (link, frame, at, for, count, rate, ms, to-mpa, tau)"
                ))
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_kind() {
        let f: FaultSpec = "drop:link=2,rate=0.1".parse().unwrap();
        assert_eq!(f.kind, FaultKind::Drop { rate: 0.1 });
        assert_eq!(f.target, Some(Target::Link(1)));
        let f: FaultSpec = "drop:link=3,at=1.5,count=5".parse().unwrap();
        assert_eq!(
            (f.kind, f.at_s, f.count),
            (FaultKind::Drop { rate: 1.0 }, 1.5, Some(5))
        );
        let f: FaultSpec = "bad-crc:frame=hpu,at=0.5,for=0.1".parse().unwrap();
        assert_eq!((f.target, f.for_s), (Some(Target::Hpu), Some(0.1)));
        assert!(f.window_contains(0.55) && !f.window_contains(0.6) && !f.window_contains(0.4));
        for s in [
            "frozen-counter:link=1",
            "stuck:link=4",
            "out-of-range:frame=hpu",
        ] {
            s.parse::<FaultSpec>().unwrap();
        }
        let f: FaultSpec = "hpu-loss:at=3,to-mpa=2,tau=0.2".parse().unwrap();
        assert_eq!(
            f.kind,
            FaultKind::HpuLoss {
                to_pa: 2e6,
                tau_s: 0.2
            }
        );
        let f: FaultSpec = "silence:at=2".parse().unwrap();
        assert_eq!((f.kind, f.target), (FaultKind::Silence, None));
        let f: FaultSpec = "delay:link=2,ms=3".parse().unwrap();
        assert_eq!(f.kind, FaultKind::Delay { delay_s: 3e-3 });
    }

    #[test]
    fn errors_name_the_part() {
        let e = |s: &str| s.parse::<FaultSpec>().unwrap_err().what;
        assert!(e("explode:link=1").contains("unknown kind"));
        assert!(e("drop").contains("needs link="));
        assert!(e("drop:link=5").contains("link=5 outside"));
        assert!(e("drop:link=1,rate=2").contains("rate=2 outside"));
        assert!(e("drop:link=1,rate=0.5,count=2").contains("not both"));
        assert!(e("silence:link=1").contains("no link="));
        assert!(e("stuck:frame=valve-status").contains("applies to"));
        assert!(e("delay:link=1").contains("needs ms="));
        assert!(e("drop:link=1,when=3").contains("unknown key \"when\""));
        assert!(e("drop:link=1,at").contains("not KEY=VALUE"));
    }
}
