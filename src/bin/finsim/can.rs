//! `finsim can` (the plant emulator on a CAN interface) and `finsim drive` (a scenario's
//! controller across the bus against it).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use finforce::can::SocketBus;
use finforce::emu::{serve, EmuConfig, Emulator, FaultSpec, Watchdog};
use finforce::model::presets;
use finforce::sim::over_can;

/// `finsim can` flags.
#[derive(clap::Args)]
pub struct CanArgs {
    /// CAN interface.
    #[arg(long, default_value = "vcan0")]
    iface: String,
    /// Plant preset name or TOML file.
    #[arg(long, default_value = "vcuuv")]
    plant: String,
    /// Advance the plant exactly one period (the SYNC's) per SYNC, not with the wall clock.
    #[arg(long)]
    lockstep: bool,
    /// Inject a fault: KIND[:KEY=VALUE,...], e.g. drop:link=2,rate=0.1 (repeatable).
    #[arg(long = "fault", value_name = "SPEC")]
    faults: Vec<String>,
    /// Sensor noise seed (the same as `finsim run --seed` reproduces its noise).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A contact in the tail's way (repeatable; the plant's truth, never sent on the bus).
    #[arg(long = "contact", value_name = "SPEC", long_help = finforce::model::contact::SPEC_FORM)]
    contacts: Vec<finforce::model::contact::Contact>,
    /// Write every period's contact forces to this CSV file (a new file).
    #[arg(long, value_name = "FILE")]
    contact_log: Option<std::path::PathBuf>,
}

pub fn emulate(a: &CanArgs) -> Result<()> {
    let faults = a
        .faults
        .iter()
        .map(|s| s.parse::<FaultSpec>())
        .collect::<Result<Vec<_>, _>>()?;
    let mut plant = presets::load(&a.plant)?;
    plant.contacts.0.extend(a.contacts.iter().copied());
    plant.validate().context("--contact")?;
    finforce::files::check_new_outputs(&[("--contact-log", a.contact_log.as_deref())])?;
    let log = match &a.contact_log {
        Some(p) => Some(
            std::fs::File::create_new(p)
                .with_context(|| format!("--contact-log {}", p.display()))?,
        ),
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("install signal handler")?;
    }
    let mut bus = SocketBus::open(&a.iface, &serve::LISTEN_IDS)
        .with_context(|| format!("--iface {}", a.iface))?;
    let mut emu = Emulator::new(
        plant,
        EmuConfig {
            lockstep: a.lockstep,
            seed: a.seed,
            faults: faults.clone(),
            watchdog: Watchdog::DEFAULT,
        },
    );
    if let Some(f) = log {
        emu.log_contacts_to(Box::new(std::io::BufWriter::new(f)));
    }
    finforce::errln!(
        "finsim can: ready on {}: plant {}, {}, seed {}, {} fault(s), {} contact(s)",
        a.iface,
        a.plant,
        if a.lockstep { "lock-step" } else { "real time" },
        a.seed,
        faults.len(),
        a.contacts.len()
    );
    let st = serve::serve(&mut emu, &mut bus, a.lockstep, &stop);
    let e = st.emu;
    finforce::errln!(
        "finsim can: stopped at t = {:.3} s: {} SYNCs, {} valve commands applied, rejected {} crc / {} counter / {} range / {} other, {} frames sent, {} suppressed, {} altered by faults, {} watchdog trips, {} error frames, {} bus errors, {} socket reopens, {:.3} s behind real time, contact in {} periods (peak {:.1} N){}",
        emu.time(),
        e.syncs,
        e.valve_cmds,
        e.rx_crc,
        e.rx_counter,
        e.rx_range,
        e.rx_other,
        e.sent,
        e.suppressed,
        e.faulted,
        e.watchdog_trips,
        st.error_frames,
        st.bus_errors,
        st.reopened,
        e.lost_s,
        e.contact_periods,
        e.contact_peak_n,
        if e.diverged { ", PLANT DIVERGED" } else { "" }
    );
    Ok(())
}

/// Run a scenario across `iface` against `finsim can --lockstep`.
pub fn drive(
    scn: &finforce::sim::Scenario,
    iface: &str,
    timeout_s: f64,
) -> Result<finforce::sim::Run> {
    let plant = presets::load(&scn.plant)?;
    let mut bus = SocketBus::open(iface, &over_can::LISTEN_IDS)
        .with_context(|| format!("--iface {iface}"))?;
    Ok(over_can::drive(
        scn,
        &plant,
        &mut bus,
        Duration::from_secs_f64(timeout_s),
    )?)
}
