//! The state of one control cycle as the daemon hands it over (to the publisher of issue #5,
//! and to tests): fixed-size, `#[repr(C)]`, `Copy`, SI units. Versioned by
//! [`SCHEMA_VERSION`].

use iceoryx2::prelude::ZeroCopySend;

use super::config::LinkMode;
use super::inputs::CheckCounts;
use crate::control::force::ControllerKind;
use crate::model::N_LINKS;

/// Bumped on every layout change.
///
/// 2: the setpoints in force per link ([`LinkSetpoint`]), the swim frequency, the
/// configuration generation (issue #5's commands) and the publish time on CLOCK_MONOTONIC.
/// 3: `arc`'s diagnostics per link ([`ArcSample`]).
pub const SCHEMA_VERSION: u32 = 3;

/// `arc`'s diagnostics of one link in one cycle (zero for the other controllers).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize)]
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
    /// Force reference of force mode, N.
    pub force_n: f64,
    /// Position offset of position mode, m.
    pub position_m: f64,
    /// Swim amplitude, rad.
    pub swim_amp_rad: f64,
    /// Swim phase, rad.
    pub swim_phase_rad: f64,
}

/// One link in one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize)]
#[repr(C)]
pub struct LinkSample {
    /// Mode (0 off, 1 position, 2 force, 3 spring: the DBC's `Mode` table).
    pub mode: u8,
    /// Controller (index in `ControllerKind::ALL`).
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
}

/// One control cycle: the payload of the `finforce/state` service (`src/ipc`).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize)]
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
    /// Padding.
    pub _pad: u8,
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
    /// Wake-up latency this cycle, ns.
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
    /// Configuration generation in force (0 at start, +1 per reload or accepted command).
    pub generation: u64,
    /// Swim frequency, Hz.
    pub swim_freq_hz: f64,
    /// CLOCK_MONOTONIC when the publisher sent it, ns (0 when not published): a subscriber's
    /// receive latency is its own CLOCK_MONOTONIC minus this.
    pub published_mono_ns: u64,
}

/// The wire code of a mode.
pub fn mode_code(m: LinkMode) -> u8 {
    match m {
        LinkMode::Off => 0,
        LinkMode::Position => 1,
        LinkMode::Force => 2,
        LinkMode::Spring => 3,
    }
}

/// The index of a controller kind.
pub fn controller_code(k: ControllerKind) -> u8 {
    ControllerKind::ALL
        .iter()
        .position(|(_, c)| *c == k)
        .unwrap_or(0) as u8
}
