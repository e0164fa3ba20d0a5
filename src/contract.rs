//! The published contract between finforced and its clients: the `finforce/state` payload
//! ([`CycleState`], `#[repr(C)]`, versioned by [`SCHEMA_VERSION`]) and the one table of the codes
//! it carries and their names: link mode, controller, fault, daemon state (the DBC's value
//! tables, `can-dbc/finforce.dbc`; the controller index is [`ControllerKind::ALL`]'s). The
//! daemon fills it, `ipc` publishes it, finlog and finctl read it; nothing here does I/O.

use iceoryx2::prelude::ZeroCopySend;

use crate::control::power::PowerSample;
use serde::{Deserialize, Serialize};

use crate::can::codec::{DaemonState, WireMode};
pub use crate::control::force::ControllerKind;
use crate::model::N_LINKS;

/// What a link does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LinkMode {
    /// Valve neutral.
    Off,
    /// Position control on the travelling-wave swim reference (plus `position_mm`).
    Position,
    /// Force control on a direct reference `force_n`.
    Force,
    /// Force control on a virtual spring `-Ks (x - x0(t))`.
    Spring,
    /// An identification experiment: a bounded valve excitation on a position hold
    /// (`[link.ident]`, `finctl ident`), then the mode in its `then`.
    Ident,
}

impl LinkMode {
    /// Every mode: its name (as in the configuration) and its DBC code.
    pub const ALL: [(&'static str, LinkMode, WireMode); 5] = [
        ("off", LinkMode::Off, WireMode::Off),
        ("position", LinkMode::Position, WireMode::Position),
        ("force", LinkMode::Force, WireMode::Force),
        ("spring", LinkMode::Spring, WireMode::Spring),
        ("ident", LinkMode::Ident, WireMode::Ident),
    ];

    /// The DBC's `Mode` value.
    pub fn wire(self) -> WireMode {
        Self::ALL
            .iter()
            .find(|(_, m, _)| *m == self)
            .map_or(WireMode::Off, |(_, _, w)| *w)
    }

    /// Its code in the state and on the wire.
    pub fn code(self) -> u8 {
        self.wire() as u8
    }

    /// The mode of a code.
    pub fn from_code(c: u8) -> Option<Self> {
        Self::ALL
            .iter()
            .find(|(_, _, w)| *w as u8 == c)
            .map(|(_, m, _)| *m)
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(_, m, _)| *m == self)
            .map_or("?", |(n, _, _)| n)
    }
}

/// Where a link's identification experiment is (`LinkSample::ident.status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum IdentStatus {
    /// No experiment since start.
    #[default]
    Idle = 0,
    /// Exciting the valve.
    Running = 1,
    /// Ran its whole duration.
    Done = 2,
    /// Stopped: the rod came near its soft position limit or left the allowed excursion.
    AbortedPosition = 3,
    /// Stopped: the link faulted or the e-stop latched.
    AbortedFault = 4,
    /// Stopped: the operator changed the link's mode.
    AbortedOperator = 5,
}

impl IdentStatus {
    /// Every status, in code order, with its name.
    pub const ALL: [(&'static str, IdentStatus); 6] = [
        ("idle", Self::Idle),
        ("running", Self::Running),
        ("done", Self::Done),
        ("aborted: position limit", Self::AbortedPosition),
        ("aborted: link fault or e-stop", Self::AbortedFault),
        ("aborted: mode changed", Self::AbortedOperator),
    ];

    /// The status of a code.
    pub fn from_code(c: u8) -> Option<Self> {
        Self::ALL.get(usize::from(c)).map(|(_, s)| *s)
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        Self::ALL[self as usize].0
    }

    /// The experiment is over (done or aborted).
    pub fn ended(self) -> bool {
        !matches!(self, Self::Idle | Self::Running)
    }
}

/// Why a link is faulted (the `FaultCode` value table of `FINFORCED_STATUS` in the DBC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum FaultCode {
    /// A node frame did not come.
    SensorMissing = 1,
    /// A node frame came after the receive deadline or belongs to an earlier cycle.
    SensorLate = 2,
    /// CRC mismatch.
    BadCrc = 3,
    /// Alive counter not advancing.
    CounterStuck = 4,
    /// A value outside its DBC range, or flagged invalid/overloaded by the node.
    OutOfRange = 5,
    /// Supply pressure below the threshold (or no valid HPU frame).
    HpuLowPressure = 6,
    /// The valve driver's watchdog tripped.
    ValveWatchdog = 7,
    /// Force limit (reserved: the gate limits, it does not fault).
    ForceLimit = 8,
    /// Position limit (reserved: the gate limits, it does not fault).
    PositionLimit = 9,
    /// Reference and measured force too far apart for too long.
    TrackingLimit = 10,
    /// Emergency stop.
    EStop = 11,
    /// Control-cycle overrun (counted; reserved).
    Overrun = 12,
    /// Force and position readings bit-identical for too many cycles (a frozen sensor whose
    /// counter still advances).
    SensorStuck = 13,
    /// The valve driver's status frame missing, corrupt or stale for `input_fail_cycles`:
    /// nothing says the spools follow their commands.
    ValveDriverSilent = 14,
    /// The valve driver reports the spool inactive while the daemon enables it.
    SpoolInactive = 15,
    /// A non-finite number (NaN, infinity) in the link's computation: reading, estimate,
    /// reference or command. The valve goes neutral at once.
    NonFinite = 16,
}

impl FaultCode {
    /// The fault of a code (`None` for 0 and unknown codes).
    pub fn from_code(c: u8) -> Option<Self> {
        Self::ALL.iter().copied().find(|f| *f as u8 == c)
    }

    /// Every code, in DBC order.
    pub const ALL: [FaultCode; 16] = [
        Self::SensorMissing,
        Self::SensorLate,
        Self::BadCrc,
        Self::CounterStuck,
        Self::OutOfRange,
        Self::HpuLowPressure,
        Self::ValveWatchdog,
        Self::ForceLimit,
        Self::PositionLimit,
        Self::TrackingLimit,
        Self::EStop,
        Self::Overrun,
        Self::SensorStuck,
        Self::ValveDriverSilent,
        Self::SpoolInactive,
        Self::NonFinite,
    ];

    /// What an operator does about it, before `finctl reset`.
    pub fn remedy(self) -> &'static str {
        match self {
            Self::SensorMissing => {
                "Check the link's sensor node: power, its CAN connector and the bus \
                 termination; `candump` should show its `SENSOR_Ln` frame after every SYNC."
            }
            Self::SensorLate => {
                "The node answers too late for the receive deadline: check the bus load and \
                 the node's firmware, or raise `receive_deadline_us` (it must stay below the \
                 period)."
            }
            Self::BadCrc => {
                "Frames are corrupted on the wire: check the cabling, the termination and \
                 the node's firmware version against can-dbc/finforce.dbc."
            }
            Self::CounterStuck => {
                "The node repeats an old frame: its firmware has stopped updating; power-cycle \
                 the node."
            }
            Self::OutOfRange => {
                "The load cell or position sensor reads outside its range or flags itself \
                 invalid: check the transducer, its amplifier and its calibration."
            }
            Self::HpuLowPressure => {
                "The supply pressure is below `faults.hpu_min_mpa` (or the HPU node is \
                 silent): check the pump, the accumulator and the HPU node; reset once the \
                 pressure is back."
            }
            Self::ValveWatchdog => {
                "The valve driver stopped seeing commands in time and put its spools to \
                 neutral: look for overruns (`finctl status`) and bus errors; reset once the \
                 commands flow again."
            }
            Self::ForceLimit | Self::PositionLimit => {
                "Reserved: not raised (the output gate limits the command instead and shows \
                 it in the link's gate flags)."
            }
            Self::Overrun => {
                "Reserved: not raised (overruns are counted in `finctl status`; many of them \
                 mean the control thread is not real-time: see its start-up warning)."
            }
            Self::TrackingLimit => {
                "The force followed its reference worse than `safety.tracking_limit_n` for \
                 `safety.tracking_cycles`: the link may be blocked or the estimates far off; \
                 check the link moves freely, identify it again (`finctl ident`) before a \
                 stiffer spring."
            }
            Self::EStop => {
                "Someone pressed the e-stop: make the tail safe, then `finctl reset` (all \
                 links) clears it."
            }
            Self::SensorStuck => {
                "Force and position readings frozen while the node's counter advances: the \
                 transducer or its amplifier has failed; check them."
            }
            Self::ValveDriverSilent => {
                "The valve driver's `VALVE_STATUS` frame is missing or corrupt: check its \
                 power and connector; nothing confirms the spools follow their commands."
            }
            Self::SpoolInactive => {
                "The driver reports the spool inactive although enabled: check the valve's \
                 enable line, its coil and the driver."
            }
            Self::NonFinite => {
                "A computation gave NaN or infinity: keep the log (finlog) and report it; \
                 check the link's estimates for absurd values before a reset."
            }
        }
    }

    /// Lower-case name for logs and the supervisor.
    pub fn name(self) -> &'static str {
        match self {
            Self::SensorMissing => "sensor-missing",
            Self::SensorLate => "sensor-late",
            Self::BadCrc => "bad-crc",
            Self::CounterStuck => "counter-stuck",
            Self::OutOfRange => "out-of-range",
            Self::HpuLowPressure => "hpu-low-pressure",
            Self::ValveWatchdog => "valve-watchdog",
            Self::ForceLimit => "force-limit",
            Self::PositionLimit => "position-limit",
            Self::TrackingLimit => "tracking-limit",
            Self::EStop => "e-stop",
            Self::Overrun => "overrun",
            Self::SensorStuck => "sensor-stuck",
            Self::ValveDriverSilent => "valve-driver-silent",
            Self::SpoolInactive => "spool-inactive",
            Self::NonFinite => "non-finite",
        }
    }
}

/// The daemon states of `FINFORCED_STATUS.State`, with their names.
pub const DAEMON_STATES: [(&str, DaemonState); 5] = [
    ("init", DaemonState::Init),
    ("running", DaemonState::Running),
    ("fault", DaemonState::Fault),
    ("e-stop", DaemonState::EStop),
    ("stopping", DaemonState::Stopping),
];

/// Name of a mode code.
pub fn mode_name(c: u8) -> &'static str {
    LinkMode::from_code(c).map_or("?", LinkMode::name)
}

/// Name of a fault code (`None` for 0 and unknown codes).
pub fn fault_name(c: u8) -> Option<&'static str> {
    FaultCode::from_code(c).map(FaultCode::name)
}

/// Name of a daemon state code.
pub fn state_name(c: u8) -> &'static str {
    DAEMON_STATES
        .iter()
        .find(|(_, s)| *s as u8 == c)
        .map_or("?", |(n, _)| n)
}

/// The published controller codes (`LinkSample::controller`, a command's controller field):
/// fixed, whatever order the controllers are listed in elsewhere; a new controller takes a
/// new code, and a code is never reused.
pub const CONTROLLER_CODES: [(u8, ControllerKind); 5] = [
    (0, ControllerKind::Linear),
    (1, ControllerKind::LinearVcuuv),
    (2, ControllerKind::Slide2),
    (3, ControllerKind::Slide3),
    (4, ControllerKind::Arc),
];

/// The code of a controller kind ([`CONTROLLER_CODES`]).
pub fn controller_code(k: ControllerKind) -> u8 {
    match k {
        ControllerKind::Linear => 0,
        ControllerKind::LinearVcuuv => 1,
        ControllerKind::Slide2 => 2,
        ControllerKind::Slide3 => 3,
        ControllerKind::Arc => 4,
    }
}

/// The controller kind of a code.
pub fn controller_of(c: u8) -> Option<ControllerKind> {
    CONTROLLER_CODES
        .iter()
        .find(|(code, _)| *code == c)
        .map(|(_, k)| *k)
}

/// Name of a controller code.
pub fn controller_name(c: u8) -> &'static str {
    controller_of(c).map_or("?", ControllerKind::name)
}

/// Failed checks of one source, cumulative (a stuck reading counts under `range`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct CheckCounts {
    /// Not received by the deadline.
    pub missing: u32,
    /// From an earlier cycle, or older than the deadline.
    pub late: u32,
    /// CRC mismatch or malformed.
    pub crc: u32,
    /// Alive counter frozen or wrong.
    pub counter: u32,
    /// Outside the DBC range, or flagged invalid by the node.
    pub range: u32,
    /// Received and good.
    pub ok: u32,
    /// Cycles whose computation on this link's inputs went non-finite (links only).
    pub non_finite: u32,
}

/// Bus errors so far, per kind, and the socket's state (a bus error never ends the
/// loop; it is counted, the cycle's missing inputs go through the fault logic, and a socket
/// whose interface went down or away is reopened about once a second).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct BusCounts {
    /// Sends refused with `ENOBUFS` (transmit queue full: nobody acknowledges).
    pub tx_queue_full: u32,
    /// Sends or receives refused with `ENETDOWN` (interface down).
    pub interface_down: u32,
    /// Sends or receives refused with `ENODEV`/`ENXIO` (interface gone).
    pub no_interface: u32,
    /// Any other send or receive error.
    pub other: u32,
    /// Times the socket was reopened.
    pub reopened: u32,
    /// Reopen attempts that failed (the interface still down or gone).
    pub reopen_failed: u32,
    /// 1 while the socket is broken (an interface-down, gone or other error, not yet cleared
    /// by a cycle without one).
    pub broken: u8,
    /// Padding.
    pub _pad: [u8; 7],
}

impl BusCounts {
    /// Every error counted.
    pub fn errors(&self) -> u64 {
        [
            self.tx_queue_full,
            self.interface_down,
            self.no_interface,
            self.other,
        ]
        .iter()
        .map(|&c| u64::from(c))
        .sum()
    }
}

/// Bumped on every layout change.
///
/// 2: the setpoints in force per link ([`LinkSetpoint`]), the swim frequency, the
/// configuration generation (the commands) and the publish time on CLOCK_MONOTONIC.
/// 3: `arc`'s diagnostics per link ([`ArcSample`]).
/// 4: force mode's wave (`force_amp_n`, `force_freq_hz`, `force_wave` in [`LinkSetpoint`]);
/// bus errors per kind and the socket's state ([`BusCounts`]).
/// 5: the identification experiment per link ([`IdentSample`]).
/// 6: everything the cycle's control read ([`InputSample`]) and the valve enables sent
/// (`valve_enable`, where a padding byte was): what replay needs (`finsim replay`); power and
/// energy per link ([`PowerSample`]).
/// 7: the identification experiment's gain from the rod's room (`IdentSample::gain`).
/// 8: contact detection per link ([`ContactSample`]).
pub const SCHEMA_VERSION: u32 = 8;

/// `CycleState::wake_latency_ns` of a lock-step cycle: no schedule, no latency.
pub const NO_SCHEDULE: u64 = u64::MAX;

/// Everything one cycle's control read from outside the daemon (`daemon::cycle::CycleInput`),
/// as it read it: a logged run replays through the daemon's own code from these alone (with
/// the configuration of each generation, `finforce/config`).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct InputSample {
    /// Per link: the sensor frame's force, N, when it passed its checks (0 otherwise).
    pub force_n: [f64; N_LINKS],
    /// Per link: the sensor frame's position, m, when it passed its checks (0 otherwise).
    pub position_m: [f64; N_LINKS],
    /// The HPU frame's supply pressure, Pa, when it passed (0 otherwise).
    pub supply_pa: f64,
    /// Periods skipped before this cycle (an overrun).
    pub gap: u32,
    /// Which frames passed their checks: bit n link n's sensor frame, bit 4 the HPU's, bit 5
    /// the valve driver's status.
    pub present: u8,
    /// The valve driver's status bits: bit n link n's spool active, bit 4 + n its watchdog
    /// tripped.
    pub valve_bits: u8,
    /// Per link: the first failed check of its sensor frame ([`FaultCode`], 0 none).
    pub link_check: [u8; N_LINKS],
    /// The HPU frame's failed check or low pressure ([`FaultCode`], 0 none).
    pub hpu_check: u8,
    /// The valve status frame's failed check ([`FaultCode`], 0 none).
    pub valve_check: u8,
    /// The operator's requests: bit 0 e-stop, bits 4-7 the reset mask (link n at 4 + n).
    pub requests: u8,
    /// 1 in the final cycle (every valve neutral).
    pub neutral: u8,
    /// Padding.
    pub _pad: [u8; 2],
}

/// `arc`'s diagnostics of one link in one cycle (zero for the other controllers).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct ArcSample {
    /// Observer velocity, m/s.
    pub v_obs_m_s: f64,
    /// Disturbance-observer force rate, N/s.
    pub disturbance_n_s: f64,
    /// Adapted factor on the flow gain `th1`.
    pub rho1: f64,
    /// Adapted factor on the velocity gain `th2`.
    pub rho2: f64,
    /// Adapted Coulomb friction, N.
    pub coulomb_n: f64,
    /// The coupling force fed forward from the neighbours, N.
    pub coupling_n: f64,
    /// Feedforward part of the command.
    pub u_ff: f64,
    /// Feedback part of the command.
    pub u_fb: f64,
}

/// What a link was told to do: the parameters in force this cycle, SI.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct LinkSetpoint {
    /// Virtual spring constant, N/m.
    pub ks_n_per_m: f64,
    /// Spring rest position, m.
    pub x0_m: f64,
    /// Rest-position sinusoid amplitude, m.
    pub x0_amp_m: f64,
    /// Rest-position sinusoid frequency, Hz.
    pub x0_freq_hz: f64,
    /// Force reference of force mode (its constant part), N.
    pub force_n: f64,
    /// Force mode's wave amplitude, N.
    pub force_amp_n: f64,
    /// Force mode's wave frequency, Hz.
    pub force_freq_hz: f64,
    /// Position offset of position mode, m.
    pub position_m: f64,
    /// Swim amplitude, rad.
    pub swim_amp_rad: f64,
    /// Swim phase, rad.
    pub swim_phase_rad: f64,
    /// Force mode's wave shape (index in [`crate::control::waveform::WaveShape::ALL`]: 0 sine, 1 square).
    pub force_wave: u8,
}

/// A link's identification experiment in one cycle (all zero when none ran).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct IdentSample {
    /// [`IdentStatus`] code.
    pub status: u8,
    /// Signal (index in `control::excitation::Signal::ALL`).
    pub signal: u8,
    /// Padding.
    pub _pad: [u8; 6],
    /// The configuration generation that started it.
    pub generation: u64,
    /// Time into the experiment, s.
    pub elapsed_s: f64,
    /// Its length, s.
    pub duration_s: f64,
    /// The excitation in this cycle's valve command.
    pub excitation: f64,
    /// The position held under it, m.
    pub hold_m: f64,
    /// The excitation's gain from the room the rod has (1: the full excitation).
    pub gain: f64,
}

/// A link's contact detection in one cycle.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct ContactSample {
    /// The external force estimated at the rod, N (0 while a reading is missing).
    pub force_n: f64,
    /// The threshold it is compared with, N (0 without detection).
    pub threshold_n: f64,
    /// 1 when the estimate is beyond the threshold this cycle.
    pub beyond: u8,
    /// 1 when a contact was found on this link this cycle.
    pub found: u8,
    /// 1 while the contact is latched (until a reset of the link).
    pub latched: u8,
    /// 1 when a contact could be declared (the readings whole long enough, every rod clear
    /// of its end stops).
    pub armed: u8,
    /// Padding.
    pub _pad: [u8; 4],
}

/// One link in one cycle.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
pub struct LinkSample {
    /// Mode (0 off, 1 position, 2 force, 3 spring, 4 ident: the DBC's `Mode` table).
    pub mode: u8,
    /// Controller code (`CONTROLLER_CODES`).
    pub controller: u8,
    /// Latched fault code (the DBC's `FaultCode` table), 0 when none.
    pub fault: u8,
    /// Gate flags (`GateFlags::bits`).
    pub gate: u8,
    /// Sensor frame good this cycle.
    pub input_ok: u8,
    /// Padding.
    pub _pad: [u8; 3],
    /// Measured force, N.
    pub force_n: f64,
    /// Measured piston position, m.
    pub position_m: f64,
    /// Estimated velocity, m/s.
    pub velocity_m_s: f64,
    /// Load pressure, force / estimated area, Pa.
    pub load_pressure_pa: f64,
    /// Reference: force (N) in force/spring mode, position (m) in position mode.
    pub reference: f64,
    /// Reference minus measured (force modes), N.
    pub error_n: f64,
    /// Valve command sent.
    pub u: f64,
    /// Sliding surface (or -error/A for the linear controller), Pa.
    pub s_pa: f64,
    /// Boundary layer, Pa.
    pub phi_pa: f64,
    /// Input-check counters of its sensor frame.
    pub checks: CheckCounts,
    /// The setpoints in force.
    pub setpoint: LinkSetpoint,
    /// `arc`'s diagnostics.
    pub arc: ArcSample,
    /// The identification experiment.
    pub ident: IdentSample,
    /// Power and energy.
    pub power: PowerSample,
    /// Contact detection.
    pub contact: ContactSample,
}

/// One control cycle: the payload of the `finforce/state` service (`src/ipc`).
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("finforce::CycleState")]
pub struct CycleState {
    /// [`SCHEMA_VERSION`].
    pub schema: u32,
    /// Daemon state (the DBC's `State` table).
    pub state: u8,
    /// E-stop latched.
    pub estop: u8,
    /// HPU frame good this cycle.
    pub hpu_ok: u8,
    /// The valve enables sent this cycle, bit n for link n (`VALVE_CMD_*`).
    pub valve_enable: u8,
    /// Cycle counter since start.
    pub cycle: u64,
    /// Monotonic time of the wake-up, ns since the daemon's start.
    pub t_wake_ns: u64,
    /// Monotonic time the last node frame came (or the deadline passed), ns.
    pub t_inputs_ns: u64,
    /// Monotonic time the valve commands were sent, ns.
    pub t_sent_ns: u64,
    /// Per link.
    pub links: [LinkSample; N_LINKS],
    /// Supply pressure, Pa (last good).
    pub supply_pa: f64,
    /// Wake-up latency this cycle, ns; [`NO_SCHEDULE`] in lock-step, where cycles run back to
    /// back and no deadline exists to be late for.
    pub wake_latency_ns: u64,
    /// Compute time this cycle, ns.
    pub compute_ns: u64,
    /// Overruns so far.
    pub overruns: u64,
    /// HPU frame check counters.
    pub hpu_checks: CheckCounts,
    /// Error frames so far.
    pub error_frames: u32,
    /// Valve-driver status frames good so far.
    pub valve_status_ok: u32,
    /// Bus errors so far.
    pub bus: BusCounts,
    /// Configuration generation in force (0 at start, +1 per reload or accepted command).
    pub generation: u64,
    /// Swim frequency, Hz.
    pub swim_freq_hz: f64,
    /// Control period, s.
    pub period_s: f64,
    /// What this cycle's control read.
    pub inputs: InputSample,
    /// CLOCK_MONOTONIC when the publisher sent it, ns (0 when not published): a subscriber's
    /// receive latency is its own CLOCK_MONOTONIC minus this.
    pub published_mono_ns: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_round_trips_through_its_name() {
        for (name, m, w) in LinkMode::ALL {
            assert_eq!(LinkMode::from_code(m.code()), Some(m));
            assert_eq!(mode_name(w as u8), name);
        }
        assert_eq!(mode_name(9), "?");
        for (name, k) in ControllerKind::ALL {
            assert_eq!(controller_of(controller_code(k)), Some(k));
            assert_eq!(controller_name(controller_code(k)), name);
        }
        for (code, k) in CONTROLLER_CODES {
            assert_eq!(controller_code(k), code);
        }
        assert_eq!(controller_of(5), None);
        assert_eq!(state_name(DaemonState::EStop as u8), "e-stop");
        assert_eq!(fault_name(FaultCode::SensorLate as u8), Some("sensor-late"));
        assert_eq!(fault_name(0), None);
    }
}
