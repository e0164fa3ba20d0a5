//! What one fault run left behind, cycle by cycle: the frames on vcan0 (from the tap) and the
//! daemon's published states (from finlog's MCAP files), and the questions the fault matrix
//! asks of them. Everything here reads records; nothing is timed.

use std::collections::BTreeMap;
use std::path::Path;

use finforce::can::codec::{self, Heartbeat, Msg};
use finforce::can::{decode, Frame, Rx};
use serde_json::Value;

/// A node frame as the wire had it in one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Seen {
    /// Not sent.
    Missing,
    /// Sent, but it does not decode (CRC, range, length).
    Bad,
    /// Sent and sound: its alive counter and its readings.
    Good { alive: u8, a: f64, b: f64 },
}

/// One cycle on the wire: from a SYNC to the next.
#[derive(Debug, Clone, Copy)]
pub struct WireCycle {
    /// `SENSOR_L1..4` (force, position).
    pub sensor: [Seen; 4],
    /// `HPU_STATUS` (supply, 0).
    pub hpu: Seen,
    /// `VALVE_STATUS` seen.
    pub valve_status: bool,
    /// `VALVE_STATUS` says a watchdog tripped.
    pub wd_tripped: bool,
    /// Both `VALVE_CMD_*` frames seen.
    pub valve_cmd: bool,
    /// Spool commands (0 when no frame).
    pub spool: [f64; 4],
    /// Enable bits.
    pub enable: [bool; 4],
    /// The heartbeat, in the cycles that carry one.
    pub heartbeat: Option<Heartbeat>,
}

impl WireCycle {
    fn new() -> Self {
        Self {
            sensor: [Seen::Missing; 4],
            hpu: Seen::Missing,
            valve_status: false,
            wd_tripped: false,
            valve_cmd: false,
            spool: [0.0; 4],
            enable: [false; 4],
            heartbeat: None,
        }
    }

    /// Every link of `links` neutral: spool 0 and not enabled (a cycle without a valve frame
    /// is not neutral: the driver still holds the last command).
    pub fn neutral(&self, links: &[usize]) -> bool {
        self.valve_cmd
            && links
                .iter()
                .all(|&n| self.spool[n] == 0.0 && !self.enable[n])
    }
}

/// One daemon's cycles on the wire, by cycle number (the SYNC's 16 bits unwrapped).
pub type WireRun = BTreeMap<u64, WireCycle>;

/// The tap's frames as cycles, from the first SYNC on, one run per daemon (a SYNC cycle
/// number that goes back, but for a 16-bit wrap, starts the next run).
pub fn wire(frames: &[Frame]) -> Vec<WireRun> {
    let mut runs: Vec<WireRun> = vec![];
    let mut at: Option<u64> = None;
    let mut cmds = 0u8;
    for f in frames {
        let id = f.id();
        let r = decode(f);
        if let Ok(Rx {
            msg: Msg::Sync(s), ..
        }) = r
        {
            let k = u64::from(s.cycle);
            let next = match at {
                Some(prev) if k + (prev & !0xFFFF) >= prev => k + (prev & !0xFFFF),
                Some(prev) if prev & 0xFFFF > 0xFF00 && k < 0x100 => {
                    k + (prev & !0xFFFF) + 0x1_0000
                }
                _ => {
                    runs.push(BTreeMap::new());
                    k
                }
            };
            at = Some(next);
            runs.last_mut().unwrap().insert(next, WireCycle::new());
            cmds = 0;
            continue;
        }
        let Some(c) = at.and_then(|k| runs.last_mut()?.get_mut(&k)) else {
            continue;
        };
        if let Some(n) = codec::id::SENSOR.iter().position(|&s| s == id) {
            c.sensor[n] = match r {
                Ok(Rx {
                    msg: Msg::Sensor(s),
                    alive,
                }) => Seen::Good {
                    alive,
                    a: s.force_n,
                    b: s.position_m,
                },
                _ => Seen::Bad,
            };
            continue;
        }
        match r {
            Ok(Rx {
                msg: Msg::Hpu(h),
                alive,
            }) => {
                c.hpu = Seen::Good {
                    alive,
                    a: h.supply_pa,
                    b: 0.0,
                }
            }
            Err(_) if id == codec::id::HPU_STATUS => c.hpu = Seen::Bad,
            Ok(Rx {
                msg: Msg::ValveStatus(v),
                ..
            }) => {
                c.valve_status = true;
                c.wd_tripped = v.wd_tripped.iter().any(|&t| t);
            }
            Ok(Rx {
                msg: Msg::ValveCmd(v),
                ..
            }) => {
                c.spool[2 * v.pair..2 * v.pair + 2].copy_from_slice(&v.spool);
                c.enable[2 * v.pair..2 * v.pair + 2].copy_from_slice(&v.enable);
                cmds |= 1 << v.pair;
                c.valve_cmd = cmds == 3;
            }
            Ok(Rx {
                msg: Msg::Heartbeat(h),
                ..
            }) => c.heartbeat = Some(h),
            _ => {}
        }
    }
    runs
}

/// One published state, the fields the matrix asks about.
#[derive(Debug, Clone, Copy, Default)]
pub struct LogCycle {
    /// E-stop latched.
    pub estop: bool,
    /// Per-link latched fault code, 0 when none.
    pub fault: [u8; 4],
    /// Bus errors so far (every kind).
    pub bus_errors: u64,
    /// Configuration generation.
    pub generation: u64,
}

/// The published states in every MCAP file of `dir`, by cycle (a restarted daemon's cycles
/// overwrite the first one's: the matrix reads one daemon's run at a time).
pub fn log(dir: &Path) -> BTreeMap<u64, LogCycle> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.retain(|p| p.extension().is_some_and(|e| e == "mcap"));
    files.sort();
    let mut out = BTreeMap::new();
    for f in files {
        // a file cut short by a kill or a full disk: its sound samples count
        let Ok(report) = finforce::logger::mcap::read_checked(&f) else {
            continue;
        };
        for v in report.samples {
            if let Some((k, c)) = log_cycle(&v) {
                out.insert(k, c);
            }
        }
    }
    out
}

fn log_cycle(v: &Value) -> Option<(u64, LogCycle)> {
    let u = |v: &Value| v.as_u64().unwrap_or(0);
    let links = v["links"].as_array()?;
    let mut fault = [0u8; 4];
    for (f, l) in fault.iter_mut().zip(links) {
        *f = u(&l["fault"]) as u8;
    }
    let bus = &v["bus"];
    let bus_errors = ["tx_queue_full", "interface_down", "no_interface", "other"]
        .iter()
        .map(|k| u(&bus[k]))
        .sum();
    Some((
        v["cycle"].as_u64()?,
        LogCycle {
            estop: u(&v["estop"]) != 0,
            fault,
            bus_errors,
            generation: u(&v["generation"]),
        },
    ))
}

/// Cycles of `from..to` that are not in the log.
pub fn lost(log: &BTreeMap<u64, LogCycle>, from: u64, to: u64) -> u64 {
    (from..to).filter(|k| !log.contains_key(k)).count() as u64
}

/// The first cycle from `from` on where `f` holds in the log.
pub fn first_log(
    log: &BTreeMap<u64, LogCycle>,
    from: u64,
    f: impl Fn(&LogCycle) -> bool,
) -> Option<u64> {
    log.range(from..).find(|(_, c)| f(c)).map(|(&k, _)| k)
}

/// The first cycle from `from` on where `f` holds on the wire.
pub fn first_wire(w: &WireRun, from: u64, f: impl Fn(&WireCycle) -> bool) -> Option<u64> {
    w.range(from..).find(|(_, c)| f(c)).map(|(&k, _)| k)
}

/// The first cycle from `from` on where one of `links` carries a fault in the log, and the
/// name of its code.
pub fn first_fault(
    log: &BTreeMap<u64, LogCycle>,
    links: &[usize],
    from: u64,
) -> Option<(u64, String)> {
    let k = first_log(log, from, |c| links.iter().any(|&n| c.fault[n] != 0))?;
    let c = log[&k];
    let code = links
        .iter()
        .map(|&n| c.fault[n])
        .find(|&f| f != 0)
        .unwrap_or(0);
    Some((k, code_name(code)))
}

/// The DBC name of a fault code.
pub fn code_name(code: u8) -> String {
    finforce::contract::fault_name(code)
        .map(str::to_owned)
        .unwrap_or_else(|| format!("code {code}"))
}

/// The runs as text, a line per cycle: run, cycle, node frames (`.` good, `x` bad, `-`
/// missing: links 1-4, HPU), valve status, spools and enables.
pub fn dump(runs: &[WireRun]) -> String {
    let mut s = String::new();
    for (r, run) in runs.iter().enumerate() {
        for (k, c) in run {
            let node = |n: Seen| match n {
                Seen::Missing => '-',
                Seen::Bad => 'x',
                Seen::Good { .. } => '.',
            };
            let nodes: String = c
                .sensor
                .iter()
                .map(|&n| node(n))
                .chain([node(c.hpu)])
                .collect();
            s += &format!(
                "{r} {k} {nodes} status {} wd {} cmd {} u {:?} en {:?}\n",
                u8::from(c.valve_status),
                u8::from(c.wd_tripped),
                u8::from(c.valve_cmd),
                c.spool,
                c.enable.map(u8::from)
            );
        }
    }
    s
}
