//! `finctl bridge`: the vehicle's zenoh bridge as a process (`finforce::remote::bridge`), and
//! `finctl --remote ENDPOINT list`: the vehicles a remote finctl reaches.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Result;
use clap::Args;
use finforce::outln;
use finforce::remote::bridge::{self, BridgeOptions};
use finforce::remote::{client, DEFAULT_LISTEN};

#[derive(Args)]
pub struct BridgeArgs {
    /// zenoh endpoint to listen on (repeatable); loopback unless given.
    #[arg(long, default_value = DEFAULT_LISTEN)]
    listen: Vec<String>,
    /// Another zenoh router to link to, a fleet's (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// The rate the state goes out at, Hz (default 50; the daemon's rate or more: every state).
    #[arg(long, default_value_t = 50.0)]
    hz: f64,
    /// Forward remote commands other than the e-stop (needs --users and --operators).
    #[arg(long)]
    commands: bool,
    /// zenoh's user/password dictionary (`user:password` lines, the file readable by the
    /// service user only): every client must authenticate.
    #[arg(long)]
    users: Option<PathBuf>,
    /// The users of --users who may command (comma-separated); the others watch and e-stop.
    #[arg(long, value_delimiter = ',')]
    operators: Vec<String>,
    /// The linked routers that relay other vehicles (comma-separated): the users of --users
    /// they log in with, or the common names of their certificates. Nobody else may speak
    /// for another vehicle here.
    #[arg(long, value_delimiter = ',')]
    fleet: Vec<String>,
    /// The bridge's TLS certificate (PEM), for tls/ listeners (and links).
    #[arg(long, value_name = "FILE")]
    tls_cert: Option<PathBuf>,
    /// The key of --tls-cert (PEM).
    #[arg(long, value_name = "FILE")]
    tls_key: Option<PathBuf>,
    /// The CA of this bridge's peers (PEM): clients on a tls/ listener must show a certificate
    /// it signed (mutual TLS), and a tls/ --connect router's certificate is checked against it.
    #[arg(long, value_name = "FILE")]
    tls_ca: Option<PathBuf>,
}

/// Run the bridge for `vehicle` (finctl's --vehicle: its keys are finforce/NAME/...) until
/// SIGTERM/SIGINT; `link`: finctl's --user and its password, presented on --connect links.
pub fn run(a: &BridgeArgs, vehicle: Option<&str>, link: Option<(String, String)>) -> Result<()> {
    let Some(vehicle) = vehicle else {
        anyhow::bail!("finctl bridge needs --vehicle NAME (letters, digits, '-', '_')");
    };
    let o = BridgeOptions {
        vehicle: vehicle.to_string(),
        listen: a.listen.clone(),
        connect: a.connect.clone(),
        hz: a.hz,
        commands: a.commands,
        users: a.users.clone(),
        operators: a.operators.clone(),
        tls: finforce::remote::TlsFiles {
            ca: a.tls_ca.clone(),
            cert: a.tls_cert.clone(),
            key: a.tls_key.clone(),
        },
        link_credentials: link,
        fleet: a.fleet.clone(),
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let st = bridge::run(&o, &stop, &mut |l| finforce::errln!("finctl: {l}"))?;
    finforce::errln!(
        "finctl: bridge stopped: {} states forwarded, {} requests answered ({} refused by the bridge)",
        st.forwarded, st.answered, st.refused
    );
    Ok(())
}

/// `finctl --remote ENDPOINT list`.
pub fn list(opts: &client::RemoteOptions, timeout: Duration) -> Result<()> {
    let vehicles = client::list(opts, timeout)?;
    if vehicles.is_empty() {
        outln!("no vehicle reachable through {}", opts.endpoint)?;
    }
    for (name, beat) in vehicles {
        match beat {
            Some(h) => outln!(
                "{name}: bridge up, finforced {}, last cycle {}, state at {} Hz, remote commands {}",
                if h.daemon_running { "running" } else { "NOT running" },
                h.last_cycle.map_or("-".into(), |c| c.to_string()),
                h.hz,
                if h.commands { "on" } else { "off" }
            )?,
            None => outln!("{name}: bridge up, no heartbeat yet")?,
        }
    }
    Ok(())
}
