//! finforce: force control of the VCUUV robotic tuna's electro-hydraulic tail.
//!
//! Built on J. T. Peskin, *Force Control of Electro-Hydraulic Actuators in an Underwater
//! Fish-Like Vehicle*, MIT M.Eng thesis, 1999. Layers, from the inside out (each uses only the
//! ones before it):
//! - [`model`]: the plant's physics (pure, SI, allocation-free stepping);
//! - [`control`]: references, observers and force/position controllers (pure, `step` per
//!   period);
//! - [`can`]: the DBC's frames in SI, the bus trait and SocketCAN;
//! - [`daemon`]: finforced's library: configuration, fault logic, the tail controller
//!   ([`daemon::tail::TailController`]) and the cycle's I/O around it;
//! - [`emu`]: the vehicle's CAN nodes around the plant (`finsim can`);
//! - [`ipc`]: the iceoryx2 services (state, commands, configuration, audit) and the start-up;
//! - [`logger`], [`monitor`], [`view`], [`remote`]: finlog's files and live view, finctl's
//!   attach and views, the zenoh bridge;
//! - [`sim`]: the offline studies (scenarios, sweeps, identification, fits, replay), all
//!   through the daemon's tail controller.
//!
//! The binaries (`finforced`, `finlog`, `finctl`, `finsim`) are thin wiring over these.

// Physics and control index arrays by link number on purpose: `u[n]`, `links[n]`.
#![allow(clippy::needless_range_loop)]

pub mod can;
pub mod console;
pub mod contract;
pub mod control;
pub mod csv;
pub mod daemon;
pub mod emu;
pub mod files;
pub mod flat;
pub mod ipc;
pub mod logger;
pub mod model;
pub mod monitor;
pub mod remote;
pub mod sim;
pub mod units;
pub mod validate;
pub mod view;

/// `println!` for the binaries' standard output that returns the write's `io::Result` instead
/// of panicking: a closed pipe (`finctl echo | head`) or a full disk (`> /dev/full`) becomes
/// an error the caller handles ([`is_broken_pipe`] tells the quiet case).
#[macro_export]
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($t)*)
    }};
}

/// `eprintln!` for the binaries' standard error that never panics: a line that cannot be
/// written is noted, and [`console::exit`] exits 2 instead of 0.
#[macro_export]
macro_rules! errln {
    () => {
        $crate::console::err_line(format_args!(""))
    };
    ($($t:tt)*) => {
        $crate::console::err_line(format_args!($($t)*))
    };
}

/// Whether an error (or anything in its source chain) is a write to a closed pipe: the reader
/// went away, which a command-line tool answers by stopping quietly.
pub fn is_broken_pipe(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = cur {
        if let Some(io) = err.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::BrokenPipe {
                return true;
            }
        }
        cur = err.source();
    }
    false
}
