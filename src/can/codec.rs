//! The one conversion layer between frames and SI quantities (`can-dbc/finforce.dbc`).
//!
//! Encoding rounds SI values to the DBC's resolution, rejects values outside the DBC's range,
//! packs through the generated raw setters ([`super::messages`]) and fills the CRC-8
//! ([`super::crc`]). Decoding checks the identifier, the length, the CRC and every signal's
//! range, each failure a [`RxError`] variant; [`check_alive`] checks the alive counter against
//! the cycle. No allocation; safe on the control thread.

use thiserror::Error;

use super::crc::frame_crc;
use super::frame::Frame;
use super::messages as m;
use crate::model::N_LINKS;

/// `SENSOR_L*.Force` resolution, N.
pub const FORCE_LSB_N: f64 = 0.25;
/// `SENSOR_L*.Position` resolution, m (0.001 mm).
pub const POSITION_LSB_M: f64 = 1.0e-6;
/// `VALVE_CMD_*.Spool*`: raw = round(u * 32767).
pub const SPOOL_FULL_SCALE: f64 = 32767.0;
/// `HPU_STATUS.SupplyPressure` resolution, Pa (1 kPa).
pub const SUPPLY_LSB_PA: f64 = 1000.0;

/// Identifiers, as in the DBC.
pub mod id {
    /// SYNC.
    pub const SYNC: u16 = 0x080;
    /// VALVE_CMD_12, VALVE_CMD_34.
    pub const VALVE_CMD: [u16; 2] = [0x0A0, 0x0A1];
    /// VALVE_STATUS.
    pub const VALVE_STATUS: u16 = 0x0B0;
    /// SENSOR_L1 .. SENSOR_L4.
    pub const SENSOR: [u16; 4] = [0x101, 0x102, 0x103, 0x104];
    /// HPU_STATUS.
    pub const HPU_STATUS: u16 = 0x110;
    /// FINFORCED_STATUS.
    pub const FINFORCED_STATUS: u16 = 0x701;
    /// Every identifier of the protocol.
    pub const ALL: [u16; 10] = [
        SYNC,
        VALVE_CMD[0],
        VALVE_CMD[1],
        VALVE_STATUS,
        SENSOR[0],
        SENSOR[1],
        SENSOR[2],
        SENSOR[3],
        HPU_STATUS,
        FINFORCED_STATUS,
    ];
}

/// `SYNC`: starts cycle `cycle`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sync {
    /// Cycle counter (wraps).
    pub cycle: u16,
    /// Control period, s (sent in whole microseconds).
    pub period_s: f64,
}

/// `SENSOR_L*` status bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SensorStatus {
    /// Load cell reading valid.
    pub force_valid: bool,
    /// DVRT reading valid.
    pub position_valid: bool,
    /// Load cell beyond its range.
    pub force_overload: bool,
    /// DVRT beyond its range.
    pub position_overload: bool,
}

impl SensorStatus {
    /// Both readings valid, no overload.
    pub const OK: Self = Self {
        force_valid: true,
        position_valid: true,
        force_overload: false,
        position_overload: false,
    };
}

/// `SENSOR_L1` .. `SENSOR_L4`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    /// Link index, 0-based (`SENSOR_L1` is 0).
    pub link: usize,
    /// Load-cell force, N.
    pub force_n: f64,
    /// Piston extension, m.
    pub position_m: f64,
    /// Status bits.
    pub status: SensorStatus,
}

/// `HPU_STATUS`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hpu {
    /// Supply pressure, Pa.
    pub supply_pa: f64,
    /// Pump running.
    pub pump_on: bool,
    /// Pressure reading valid.
    pub pressure_valid: bool,
}

/// `VALVE_CMD_12` (`pair` 0, links 1 and 2) or `VALVE_CMD_34` (`pair` 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValveCmd {
    /// 0 or 1.
    pub pair: usize,
    /// Spool commands in [-1, 1].
    pub spool: [f64; 2],
    /// Spool enabled (otherwise held neutral).
    pub enable: [bool; 2],
}

impl ValveCmd {
    /// Both frames for four spool commands.
    pub fn pairs(spool: &[f64; N_LINKS], enable: &[bool; N_LINKS]) -> [ValveCmd; 2] {
        std::array::from_fn(|p| ValveCmd {
            pair: p,
            spool: [spool[2 * p], spool[2 * p + 1]],
            enable: [enable[2 * p], enable[2 * p + 1]],
        })
    }
}

/// `VALVE_STATUS`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ValveStatus {
    /// Watchdog tripped, per spool.
    pub wd_tripped: [bool; N_LINKS],
    /// Spool follows its command.
    pub active: [bool; N_LINKS],
}

/// `FINFORCED_STATUS.State` (value table in the DBC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum DaemonState {
    /// Starting up.
    Init = 0,
    /// Closing the loops.
    Running = 1,
    /// At least one link faulted.
    Fault = 2,
    /// Emergency stop latched.
    EStop = 3,
    /// Shutting down.
    Stopping = 4,
}

/// `FINFORCED_STATUS.Mode1..4` (value table in the DBC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum WireMode {
    /// Valve neutral.
    Off = 0,
    /// Position control.
    Position = 1,
    /// Direct force reference.
    Force = 2,
    /// Virtual spring.
    Spring = 3,
    /// Identification experiment.
    Ident = 4,
}

/// `FINFORCED_STATUS`, the daemon heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    /// Daemon state.
    pub state: DaemonState,
    /// First latched fault (`FaultCode` value table), 0 when none.
    pub fault_code: u8,
    /// Per-link mode.
    pub modes: [WireMode; N_LINKS],
    /// Per-link fault latched.
    pub link_fault: [bool; N_LINKS],
    /// Per-link contact latched.
    pub contact: [bool; N_LINKS],
}

/// Any message of the protocol, in SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Msg {
    /// `SYNC`.
    Sync(Sync),
    /// `SENSOR_L*`.
    Sensor(Sensor),
    /// `HPU_STATUS`.
    Hpu(Hpu),
    /// `VALVE_CMD_*`.
    ValveCmd(ValveCmd),
    /// `VALVE_STATUS`.
    ValveStatus(ValveStatus),
    /// `FINFORCED_STATUS`.
    Heartbeat(Heartbeat),
}

/// A decoded, CRC- and range-checked frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rx {
    /// The message.
    pub msg: Msg,
    /// Its alive counter (for `SYNC`, the low 4 bits of its cycle).
    pub alive: u8,
}

/// Why a value cannot be sent.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum EncodeError {
    /// Outside the DBC's range for the signal (never clamped).
    #[error("{message}.{signal} = {value} is outside the DBC range [{min}, {max}]")]
    OutOfRange {
        /// DBC message name.
        message: &'static str,
        /// DBC signal name.
        signal: &'static str,
        /// Offending SI value, in the DBC's unit.
        value: f64,
        /// DBC minimum.
        min: f64,
        /// DBC maximum.
        max: f64,
    },
    /// No such link or valve pair.
    #[error("{message}: no link/pair index {index}")]
    BadIndex {
        /// DBC message name.
        message: &'static str,
        /// Offending index.
        index: usize,
    },
}

/// Why a received frame is rejected; one variant per check.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum RxError {
    /// Not one of the DBC's identifiers.
    #[error("unknown identifier 0x{id:03X}")]
    UnknownId {
        /// Identifier.
        id: u16,
    },
    /// Wrong data length.
    #[error("0x{id:03X}: {len} data bytes, the DBC says {expected}")]
    Length {
        /// Identifier.
        id: u16,
        /// Received length.
        len: usize,
        /// DBC length.
        expected: usize,
    },
    /// CRC mismatch.
    #[error("0x{id:03X}: CRC 0x{received:02X}, computed 0x{computed:02X}")]
    Crc {
        /// Identifier.
        id: u16,
        /// CRC in the frame.
        received: u8,
        /// CRC over its identifier and payload.
        computed: u8,
    },
    /// A signal outside its DBC range.
    #[error("0x{id:03X}: {signal} = {value} outside the DBC range [{min}, {max}]")]
    OutOfRange {
        /// Identifier.
        id: u16,
        /// DBC signal name.
        signal: &'static str,
        /// Decoded value in the DBC's unit.
        value: f64,
        /// DBC minimum.
        min: f64,
        /// DBC maximum.
        max: f64,
    },
    /// The alive counter repeats the previous frame's.
    #[error("0x{id:03X}: alive counter frozen at {alive}")]
    CounterFrozen {
        /// Identifier.
        id: u16,
        /// The repeated value.
        alive: u8,
    },
    /// The alive counter is not this cycle's.
    #[error("0x{id:03X}: alive counter {got}, expected {expected}")]
    CounterUnexpected {
        /// Identifier.
        id: u16,
        /// This cycle's counter.
        expected: u8,
        /// Received counter.
        got: u8,
    },
}

/// The alive counter every frame of cycle `cycle` carries.
pub fn alive_of(cycle: u16) -> u8 {
    (cycle & 0x0F) as u8
}

/// Check a frame's alive counter: it must be this cycle's (`expected`) and must differ from the
/// previous frame's of the same identifier (`last`).
pub fn check_alive(id: u16, got: u8, expected: u8, last: Option<u8>) -> Result<(), RxError> {
    if last == Some(got) {
        return Err(RxError::CounterFrozen { id, alive: got });
    }
    if got != expected {
        return Err(RxError::CounterUnexpected { id, expected, got });
    }
    Ok(())
}

/// Compute the CRC over the packed payload (all but its last byte), set it through the
/// generated setter, and make the frame.
macro_rules! seal {
    ($id:expr, $f:ident) => {{
        let n = $f.raw().len();
        let crc = frame_crc($id, &$f.raw()[..n - 1]);
        $f.set_crc_raw_val(crc);
        Frame::new($id, $f.raw()).expect("DBC messages are standard and at most 8 bytes")
    }};
}

/// Encode with range checks and CRC.
pub fn encode(msg: &Msg, alive: u8) -> Result<Frame, EncodeError> {
    encode_with(msg, alive, true)
}

/// Encode without range checks (values saturate at the raw type's limits). Only for fault
/// injection: the emulator's out-of-range sensor.
pub fn encode_unchecked(msg: &Msg, alive: u8) -> Frame {
    encode_with(msg, alive, false).expect("unchecked encoding only fails on a bad index")
}

/// Encode any message, with range checks when `check`; the alive counter cut to 4 bits.
fn encode_with(msg: &Msg, alive: u8, check: bool) -> Result<Frame, EncodeError> {
    let alive = alive & 0x0F;
    let r = Ranger { check };
    match msg {
        Msg::Sync(s) => encode_sync(s, r),
        Msg::Sensor(s) => encode_sensor(s, alive, r),
        Msg::Hpu(h) => encode_hpu(h, alive, r),
        Msg::ValveCmd(v) => encode_valve_cmd(v, alive, r),
        Msg::ValveStatus(s) => Ok(encode_valve_status(s, alive)),
        Msg::Heartbeat(h) => Ok(encode_heartbeat(h, alive)),
    }
}

/// `SYNC`: the cycle and the period in microseconds.
fn encode_sync(s: &Sync, r: Ranger) -> Result<Frame, EncodeError> {
    let mut f = m::Sync::try_from(&[0u8; m::Sync::MESSAGE_SIZE][..]).expect("size");
    let us = r.check(
        "SYNC",
        "PeriodUs",
        (s.period_s * 1e6).round(),
        f64::from(m::Sync::PERIOD_US_MIN),
        f64::from(m::Sync::PERIOD_US_MAX),
    )?;
    f.set_cycle_raw_val(s.cycle);
    f.set_period_us_raw_val(us as u16);
    Ok(seal!(id::SYNC, f))
}

/// `HPU_STATUS`: the supply pressure, the pump and the pressure's validity.
fn encode_hpu(h: &Hpu, alive: u8, r: Ranger) -> Result<Frame, EncodeError> {
    let mut f = m::HpuStatus::try_from(&[0u8; m::HpuStatus::MESSAGE_SIZE][..]).expect("size");
    let kpa = r.check(
        "HPU_STATUS",
        "SupplyPressure",
        (h.supply_pa / SUPPLY_LSB_PA).round(),
        f64::from(m::HpuStatus::SUPPLY_PRESSURE_MIN),
        f64::from(m::HpuStatus::SUPPLY_PRESSURE_MAX),
    )?;
    f.set_supply_pressure_raw_val(kpa.clamp(0.0, 65535.0) as u16);
    f.set_pump_on_raw_val(u8::from(h.pump_on));
    f.set_pressure_valid_raw_val(u8::from(h.pressure_valid));
    f.set_alive_raw_val(alive);
    Ok(seal!(id::HPU_STATUS, f))
}

/// `VALVE_STATUS`: each spool's watchdog and activity flags (nothing to range-check).
fn encode_valve_status(s: &ValveStatus, alive: u8) -> Frame {
    let mut f = m::ValveStatus::try_from(&[0u8; m::ValveStatus::MESSAGE_SIZE][..]).expect("size");
    let w = s.wd_tripped.map(u8::from);
    let a = s.active.map(u8::from);
    f.set_wd_tripped1_raw_val(w[0]);
    f.set_wd_tripped2_raw_val(w[1]);
    f.set_wd_tripped3_raw_val(w[2]);
    f.set_wd_tripped4_raw_val(w[3]);
    f.set_active1_raw_val(a[0]);
    f.set_active2_raw_val(a[1]);
    f.set_active3_raw_val(a[2]);
    f.set_active4_raw_val(a[3]);
    f.set_alive_raw_val(alive);
    seal!(id::VALVE_STATUS, f)
}

/// `FINFORCED_STATUS`: the daemon's state, fault code, and each link's mode, fault and contact
/// flags (nothing to range-check).
fn encode_heartbeat(h: &Heartbeat, alive: u8) -> Frame {
    let mut f =
        m::FinforcedStatus::try_from(&[0u8; m::FinforcedStatus::MESSAGE_SIZE][..]).expect("size");
    let md = h.modes.map(|x| x as u8);
    let lf = h.link_fault.map(u8::from);
    f.set_state_raw_val(h.state as u8);
    f.set_fault_code_raw_val(h.fault_code);
    f.set_mode1_raw_val(md[0]);
    f.set_mode2_raw_val(md[1]);
    f.set_mode3_raw_val(md[2]);
    f.set_mode4_raw_val(md[3]);
    f.set_link_fault1_raw_val(lf[0]);
    f.set_link_fault2_raw_val(lf[1]);
    f.set_link_fault3_raw_val(lf[2]);
    f.set_link_fault4_raw_val(lf[3]);
    let ct = h.contact.map(u8::from);
    f.set_contact1_raw_val(ct[0]);
    f.set_contact2_raw_val(ct[1]);
    f.set_contact3_raw_val(ct[2]);
    f.set_contact4_raw_val(ct[3]);
    f.set_alive_raw_val(alive);
    seal!(id::FINFORCED_STATUS, f)
}

/// Range checks on encode (or none, for fault injection).
#[derive(Clone, Copy)]
struct Ranger {
    check: bool,
}

impl Ranger {
    /// `raw_or_value` in the DBC's unit, checked against [min, max].
    fn check(
        self,
        message: &'static str,
        signal: &'static str,
        value: f64,
        min: f64,
        max: f64,
    ) -> Result<f64, EncodeError> {
        if self.check && !(min..=max).contains(&value) {
            return Err(EncodeError::OutOfRange {
                message,
                signal,
                value,
                min,
                max,
            });
        }
        Ok(value)
    }
}

fn to_i16(x: f64) -> i16 {
    x.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

macro_rules! sensor_codec {
    ($($n:literal => $ty:ident, $name:literal);* $(;)?) => {
        fn encode_sensor(s: &Sensor, alive: u8, r: Ranger) -> Result<Frame, EncodeError> {
            match s.link {
                $($n => {
                    let mut f = m::$ty::try_from(&[0u8; m::$ty::MESSAGE_SIZE][..]).expect("size");
                    let force = r.check($name, "Force", s.force_n,
                        f64::from(m::$ty::FORCE_MIN), f64::from(m::$ty::FORCE_MAX))?;
                    let mm = r.check($name, "Position", s.position_m * 1e3,
                        f64::from(m::$ty::POSITION_MIN), f64::from(m::$ty::POSITION_MAX))?;
                    f.set_force_raw_val(to_i16(force / FORCE_LSB_N));
                    f.set_position_raw_val(to_i16(mm * 1e-3 / POSITION_LSB_M));
                    f.set_force_valid_raw_val(u8::from(s.status.force_valid));
                    f.set_position_valid_raw_val(u8::from(s.status.position_valid));
                    f.set_force_overload_raw_val(u8::from(s.status.force_overload));
                    f.set_position_overload_raw_val(u8::from(s.status.position_overload));
                    f.set_alive_raw_val(alive);
                    Ok(seal!(id::SENSOR[$n], f))
                })*
                index => Err(EncodeError::BadIndex { message: "SENSOR_L*", index }),
            }
        }

        fn decode_sensor(link: usize, data: &[u8]) -> Result<Rx, RxError> {
            match link {
                $($n => {
                    let f = m::$ty::try_from(data).expect("length checked");
                    let id = id::SENSOR[$n];
                    let force = f64::from(f.force_raw_val()) * FORCE_LSB_N;
                    let pos = f64::from(f.position_raw_val()) * POSITION_LSB_M;
                    in_range(id, "Force", force,
                        f64::from(m::$ty::FORCE_MIN), f64::from(m::$ty::FORCE_MAX))?;
                    in_range(id, "Position", pos * 1e3,
                        f64::from(m::$ty::POSITION_MIN), f64::from(m::$ty::POSITION_MAX))?;
                    let status = SensorStatus {
                        force_valid: f.force_valid(),
                        position_valid: f.position_valid(),
                        force_overload: f.force_overload(),
                        position_overload: f.position_overload(),
                    };
                    Ok(Rx {
                        msg: Msg::Sensor(Sensor { link, force_n: force, position_m: pos, status }),
                        alive: f.alive(),
                    })
                })*
                _ => unreachable!("sensor index from id::SENSOR"),
            }
        }
    };
}

sensor_codec! {
    0 => SensorL1, "SENSOR_L1";
    1 => SensorL2, "SENSOR_L2";
    2 => SensorL3, "SENSOR_L3";
    3 => SensorL4, "SENSOR_L4";
}

macro_rules! valve_codec {
    ($($n:literal => $ty:ident, $name:literal, $sa:ident, $sb:ident, $ea:ident, $eb:ident,
       $gsa:ident, $gsb:ident, $gea:ident, $geb:ident, $min:ident, $max:ident);* $(;)?) => {
        fn encode_valve_cmd(v: &ValveCmd, alive: u8, r: Ranger) -> Result<Frame, EncodeError> {
            match v.pair {
                $($n => {
                    let mut f = m::$ty::try_from(&[0u8; m::$ty::MESSAGE_SIZE][..]).expect("size");
                    let (lo, hi) = (f64::from(m::$ty::$min), f64::from(m::$ty::$max));
                    let a = r.check($name, "Spool", v.spool[0], lo, hi)?;
                    let b = r.check($name, "Spool", v.spool[1], lo, hi)?;
                    f.$sa(to_i16(a * SPOOL_FULL_SCALE));
                    f.$sb(to_i16(b * SPOOL_FULL_SCALE));
                    f.$ea(u8::from(v.enable[0]));
                    f.$eb(u8::from(v.enable[1]));
                    f.set_alive_raw_val(alive);
                    Ok(seal!(id::VALVE_CMD[$n], f))
                })*
                index => Err(EncodeError::BadIndex { message: "VALVE_CMD_*", index }),
            }
        }

        fn decode_valve_cmd(pair: usize, data: &[u8]) -> Result<Rx, RxError> {
            match pair {
                $($n => {
                    let f = m::$ty::try_from(data).expect("length checked");
                    let id = id::VALVE_CMD[$n];
                    let (lo, hi) = (f64::from(m::$ty::$min), f64::from(m::$ty::$max));
                    let a = f64::from(f.$gsa()) / SPOOL_FULL_SCALE;
                    let b = f64::from(f.$gsb()) / SPOOL_FULL_SCALE;
                    in_range(id, "Spool", a, lo, hi)?;
                    in_range(id, "Spool", b, lo, hi)?;
                    Ok(Rx {
                        msg: Msg::ValveCmd(ValveCmd { pair, spool: [a, b], enable: [f.$gea(), f.$geb()] }),
                        alive: f.alive(),
                    })
                })*
                _ => unreachable!("pair index from id::VALVE_CMD"),
            }
        }
    };
}

valve_codec! {
    0 => ValveCmd12, "VALVE_CMD_12", set_spool1_raw_val, set_spool2_raw_val,
        set_enable1_raw_val, set_enable2_raw_val, spool1_raw_val, spool2_raw_val,
        enable1, enable2, SPOOL1_MIN, SPOOL1_MAX;
    1 => ValveCmd34, "VALVE_CMD_34", set_spool3_raw_val, set_spool4_raw_val,
        set_enable3_raw_val, set_enable4_raw_val, spool3_raw_val, spool4_raw_val,
        enable3, enable4, SPOOL3_MIN, SPOOL3_MAX;
}

fn in_range(id: u16, signal: &'static str, value: f64, min: f64, max: f64) -> Result<(), RxError> {
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(RxError::OutOfRange {
            id,
            signal,
            value,
            min,
            max,
        })
    }
}

/// The DBC length of identifier `id`, if it is ours.
pub fn dlc_of(id: u16) -> Option<usize> {
    Some(match id {
        id::SYNC => m::Sync::MESSAGE_SIZE,
        0x0A0 => m::ValveCmd12::MESSAGE_SIZE,
        0x0A1 => m::ValveCmd34::MESSAGE_SIZE,
        id::VALVE_STATUS => m::ValveStatus::MESSAGE_SIZE,
        0x101..=0x104 => m::SensorL1::MESSAGE_SIZE,
        id::HPU_STATUS => m::HpuStatus::MESSAGE_SIZE,
        id::FINFORCED_STATUS => m::FinforcedStatus::MESSAGE_SIZE,
        _ => return None,
    })
}

/// Decode a frame: identifier, length, CRC, then every signal's range.
pub fn decode(frame: &Frame) -> Result<Rx, RxError> {
    let id = frame.id();
    let data = frame.data();
    let expected = dlc_of(id).ok_or(RxError::UnknownId { id })?;
    if data.len() != expected {
        return Err(RxError::Length {
            id,
            len: data.len(),
            expected,
        });
    }
    let (body, crc) = data.split_at(expected - 1);
    let computed = frame_crc(id, body);
    if crc[0] != computed {
        return Err(RxError::Crc {
            id,
            received: crc[0],
            computed,
        });
    }
    decode_checked(id, data)
}

fn decode_checked(id: u16, data: &[u8]) -> Result<Rx, RxError> {
    match id {
        id::SYNC => {
            let f = m::Sync::try_from(data).expect("length checked");
            let us = f64::from(f.period_us());
            in_range(
                id,
                "PeriodUs",
                us,
                f64::from(m::Sync::PERIOD_US_MIN),
                f64::from(m::Sync::PERIOD_US_MAX),
            )?;
            Ok(Rx {
                msg: Msg::Sync(Sync {
                    cycle: f.cycle(),
                    period_s: us * 1e-6,
                }),
                alive: alive_of(f.cycle()),
            })
        }
        0x0A0 => decode_valve_cmd(0, data),
        0x0A1 => decode_valve_cmd(1, data),
        0x101..=0x104 => decode_sensor(usize::from(id - 0x101), data),
        id::HPU_STATUS => {
            let f = m::HpuStatus::try_from(data).expect("length checked");
            let kpa = f64::from(f.supply_pressure_raw_val());
            in_range(
                id,
                "SupplyPressure",
                kpa,
                f64::from(m::HpuStatus::SUPPLY_PRESSURE_MIN),
                f64::from(m::HpuStatus::SUPPLY_PRESSURE_MAX),
            )?;
            Ok(Rx {
                msg: Msg::Hpu(Hpu {
                    supply_pa: kpa * SUPPLY_LSB_PA,
                    pump_on: f.pump_on(),
                    pressure_valid: f.pressure_valid(),
                }),
                alive: f.alive(),
            })
        }
        id::VALVE_STATUS => {
            let f = m::ValveStatus::try_from(data).expect("length checked");
            Ok(Rx {
                msg: Msg::ValveStatus(ValveStatus {
                    wd_tripped: [
                        f.wd_tripped1(),
                        f.wd_tripped2(),
                        f.wd_tripped3(),
                        f.wd_tripped4(),
                    ],
                    active: [f.active1(), f.active2(), f.active3(), f.active4()],
                }),
                alive: f.alive(),
            })
        }
        _ => decode_heartbeat(id, data),
    }
}

fn decode_heartbeat(id: u16, data: &[u8]) -> Result<Rx, RxError> {
    let f = m::FinforcedStatus::try_from(data).expect("length checked");
    let state = match f.state_raw_val() {
        0 => DaemonState::Init,
        1 => DaemonState::Running,
        2 => DaemonState::Fault,
        3 => DaemonState::EStop,
        4 => DaemonState::Stopping,
        v => return Err(out_of_table(id, "State", v, 4)),
    };
    let mode = |v: u8| match v {
        0 => Ok(WireMode::Off),
        1 => Ok(WireMode::Position),
        2 => Ok(WireMode::Force),
        3 => Ok(WireMode::Spring),
        4 => Ok(WireMode::Ident),
        v => Err(out_of_table(id, "Mode", v, 4)),
    };
    Ok(Rx {
        msg: Msg::Heartbeat(Heartbeat {
            state,
            fault_code: f.fault_code_raw_val(),
            modes: [
                mode(f.mode1_raw_val())?,
                mode(f.mode2_raw_val())?,
                mode(f.mode3_raw_val())?,
                mode(f.mode4_raw_val())?,
            ],
            link_fault: [
                f.link_fault1(),
                f.link_fault2(),
                f.link_fault3(),
                f.link_fault4(),
            ],
            contact: [f.contact1(), f.contact2(), f.contact3(), f.contact4()],
        }),
        alive: f.alive(),
    })
}

fn out_of_table(id: u16, signal: &'static str, v: u8, max: u8) -> RxError {
    RxError::OutOfRange {
        id,
        signal,
        value: f64::from(v),
        min: 0.0,
        max: f64::from(max),
    }
}
