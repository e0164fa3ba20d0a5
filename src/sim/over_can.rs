//! The scenario loop across a CAN bus (`finsim drive`): a client that speaks the DBC to the
//! emulator (`finsim can --lockstep`) and runs the same [`ScenarioController`] as the offline
//! `finsim run`. Per cycle: send `SYNC`, collect `SENSOR_L1..L4`, `HPU_STATUS` and
//! `VALVE_STATUS` (each decoded, CRC-, range- and alive-checked), control, send both
//! `VALVE_CMD_*`. Against a lock-step emulator with the same seed it reproduces the offline
//! run up to the codec's quantisation; the reply timeout only detects a dead emulator and
//! never decides a result.

use std::time::{Duration, Instant};

use thiserror::Error;

use super::closed_loop::{finish, Run, ScenarioController, SimError};
use super::metrics::Sample;
use super::scenario::Scenario;
use crate::can::bus::{BusError, CanBus, RxEvent};
use crate::can::codec::{self, alive_of, check_alive, EncodeError, Msg, Sync, ValveCmd};
use crate::can::{decode, RxError};
use crate::model::{Measurement, PlantParams, N_LINKS};

/// Why a run over the bus stopped.
#[derive(Debug, Error)]
pub enum DriveError {
    /// The scenario does not build.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A frame failed its checks.
    #[error("cycle {cycle}: {err}")]
    Rx {
        /// Cycle.
        cycle: usize,
        /// The failed check.
        err: RxError,
    },
    /// The nodes did not answer.
    #[error("cycle {cycle}: no {missing} within {timeout:?} of SYNC (is `finsim can` running?)")]
    Timeout {
        /// Cycle.
        cycle: usize,
        /// The first missing frame.
        missing: &'static str,
        /// How long it waited.
        timeout: Duration,
    },
    /// A command could not be encoded.
    #[error("cycle {cycle}: {err}")]
    Encode {
        /// Cycle.
        cycle: usize,
        /// Why.
        err: EncodeError,
    },
}

/// One cycle's answers.
#[derive(Default)]
struct Answers {
    force: [Option<f64>; N_LINKS],
    position: [Option<f64>; N_LINKS],
    supply: Option<f64>,
    status: bool,
}

impl Answers {
    fn missing(&self) -> Option<&'static str> {
        const NAMES: [&str; N_LINKS] = ["SENSOR_L1", "SENSOR_L2", "SENSOR_L3", "SENSOR_L4"];
        if let Some(n) = (0..N_LINKS).find(|&n| self.force[n].is_none()) {
            return Some(NAMES[n]);
        }
        if self.supply.is_none() {
            return Some("HPU_STATUS");
        }
        (!self.status).then_some("VALVE_STATUS")
    }

    fn measurement(&self) -> Measurement {
        Measurement {
            force_n: self.force.map(|f| f.unwrap_or(f64::NAN)),
            position_m: self.position.map(|x| x.unwrap_or(f64::NAN)),
            supply_pa: self.supply.unwrap_or(f64::NAN),
        }
    }
}

/// Identifiers the client listens to.
pub const LISTEN_IDS: [u16; 6] = [
    codec::id::SENSOR[0],
    codec::id::SENSOR[1],
    codec::id::SENSOR[2],
    codec::id::SENSOR[3],
    codec::id::HPU_STATUS,
    codec::id::VALVE_STATUS,
];

/// Run `scn` over `bus` against the emulated (or real) nodes of `plant`.
pub fn drive<B: CanBus>(
    scn: &Scenario,
    plant: &PlantParams,
    bus: &mut B,
    timeout: Duration,
) -> Result<Run, DriveError> {
    let mut ctl = ScenarioController::new(scn, plant)?;
    let (dt, fl) = (ctl.dt(), ctl.force_link());
    let area = plant.links[fl].area_m2;
    let steps = (scn.duration_s * scn.rate_hz).round() as usize;
    let mut samples = Vec::with_capacity(steps);
    let mut last_alive = [None::<u8>; 0x800];
    bus.drain()?;
    let started = Instant::now();
    for k in 0..steps {
        let cycle = k as u16;
        let sync = Msg::Sync(Sync {
            cycle,
            period_s: dt,
        });
        let enc = |err| DriveError::Encode { cycle: k, err };
        bus.send(&codec::encode(&sync, 0).map_err(enc)?)?;
        let ans = collect(bus, k, alive_of(cycle), &mut last_alive, timeout)?;
        let meas = ans.measurement();
        let out = ctl.step(&meas);
        for v in ValveCmd::pairs(&out.u, &[true; N_LINKS]) {
            bus.send(&codec::encode(&Msg::ValveCmd(v), alive_of(cycle)).map_err(enc)?)?;
        }
        samples.push(Sample {
            t: k as f64 * dt,
            f_ref: out.f_ref,
            force_n: meas.force_n[fl],
            force_meas_n: meas.force_n[fl],
            pu_pa: meas.force_n[fl] / area,
            x_m: meas.position_m[fl],
            v_est_m_s: out.v_est,
            u: out.u[fl],
            saturated: out.saturated,
            s_pa: out.s_pa,
            phi_pa: out.phi_pa,
            supply_pa: meas.supply_pa,
            neighbor_x_m: scn.neighbor.map_or(0.0, |nb| meas.position_m[nb.link - 1]),
            rho: out.diag.arc.map_or([0.0; 2], |a| a.rho),
            power: out.power,
        });
    }
    let wall = started.elapsed().as_secs_f64();
    Ok(finish(scn, samples, true, wall, area))
}

fn collect<B: CanBus>(
    bus: &mut B,
    k: usize,
    expected: u8,
    last_alive: &mut [Option<u8>; 0x800],
    timeout: Duration,
) -> Result<Answers, DriveError> {
    let deadline = Instant::now() + timeout;
    let mut ans = Answers::default();
    while let Some(missing) = ans.missing() {
        let Some(ev) = bus.recv(deadline)? else {
            return Err(DriveError::Timeout {
                cycle: k,
                missing,
                timeout,
            });
        };
        let RxEvent::Frame(rx) = ev else { continue };
        let id = rx.frame.id();
        let bad = |err| DriveError::Rx { cycle: k, err };
        let r = decode(&rx.frame).map_err(bad)?;
        let last = last_alive[usize::from(id)].replace(r.alive);
        check_alive(id, r.alive, expected, last).map_err(bad)?;
        match r.msg {
            Msg::Sensor(s) => {
                ans.force[s.link] = Some(s.force_n);
                ans.position[s.link] = Some(s.position_m);
            }
            Msg::Hpu(h) => ans.supply = Some(h.supply_pa),
            Msg::ValveStatus(_) => ans.status = true,
            _ => {}
        }
    }
    Ok(ans)
}
