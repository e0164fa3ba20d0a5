//! finctl: the supervisor CLI that attaches to a running finforced through iceoryx2.
//! `status`, `echo`, `hz` and `attach` (the live view, `attach.rs`) read the daemon's
//! state as its relay thread forwards it (`finforce/view`: a finctl coming and going never
//! touches the control thread); `set`, `swim`, `estop`, `reset`, `ident` (an identification
//! experiment, `ident.rs`) are requests on `finforce/command`, each answered by the daemon: exit 0 when accepted
//! (and, for `set`/`swim`, once the loop runs with it), 1 with the daemon's reason when
//! rejected, 2 when there is no daemon or no answer.

mod attach;
mod bridge;
mod ident;
mod source;
mod sweep;

use finforce::outln;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use clap::{Args, Parser, Subcommand};
use finforce::contract::LinkMode;
use finforce::control::force::ControllerKind;
use finforce::control::spring::RestPoint;
use finforce::daemon::command::{Command, LinkChange, SwimChange};
use finforce::ipc::command_service::CommandReply;
use finforce::ipc::CycleState;
use finforce::model::N_LINKS;
use finforce::view;
use source::Source;

#[derive(Parser)]
#[command(name = "finctl", version, about = "Attach to a running finforced")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
    /// Reach a vehicle over zenoh through this endpoint (tcp/HOST:PORT: its bridge, or a
    /// fleet router) instead of this machine's daemon.
    #[arg(long, global = true, value_name = "ENDPOINT")]
    remote: Option<String>,
    /// The vehicle to reach with --remote (`finctl --remote ENDPOINT list` names them); for
    /// `finctl bridge`, the vehicle it serves.
    #[arg(long, global = true)]
    vehicle: Option<String>,
    /// zenoh user, for a bridge with --users; the password comes from FINCTL_PASSWORD or
    /// --password-file, never from the command line.
    #[arg(long, global = true)]
    user: Option<String>,
    /// A file holding the zenoh password (its first line).
    #[arg(long, global = true)]
    password_file: Option<std::path::PathBuf>,
    /// With --remote tls/HOST:PORT: the CA that signed the bridge's certificate (PEM).
    #[arg(long, global = true, value_name = "FILE")]
    ca: Option<std::path::PathBuf>,
    /// With --remote tls/...: this client's certificate, for a bridge that asks for one.
    #[arg(long, global = true, value_name = "FILE")]
    cert: Option<std::path::PathBuf>,
    /// With --remote tls/...: the key of --cert.
    #[arg(long, global = true, value_name = "FILE")]
    key: Option<std::path::PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// The vehicle's zenoh bridge: publishes the state under finforce/VEHICLE/ and answers
    /// remote commands (off unless --commands). Runs beside the daemon, as its user.
    Bridge(bridge::BridgeArgs),
    /// With --remote: the vehicles whose bridge the endpoint reaches.
    List {
        /// Longest wait for the session and for the vehicles' answers, s.
        #[arg(long, default_value_t = 2.0, value_parser = parse_seconds)]
        timeout: f64,
    },
    /// Live view: links, force traces, faults, timing; keys for e-stop and reset (a status
    /// block every second when there is no terminal).
    Attach(attach::AttachArgs),
    /// One snapshot: modes, forces, faults, timing, counters.
    Status {
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Longest wait for a sample, s.
        #[arg(long, default_value_t = 2.0, value_parser = parse_seconds)]
        timeout: f64,
    },
    /// Print every state sample as a JSON line.
    Echo {
        /// Stop after this many.
        #[arg(long)]
        count: Option<u64>,
    },
    /// Rate of the state service and gaps in its cycle counter.
    Hz {
        /// Measure this long, s.
        #[arg(long, default_value_t = 2.0, value_parser = parse_seconds)]
        seconds: f64,
    },
    /// Change one link: mode, controller, spring, force or position reference.
    Set(SetArgs),
    /// Change the travelling-wave swim reference of the position-mode links.
    Swim(SwimArgs),
    /// Run an identification experiment on one link (a bounded valve excitation on a
    /// position hold), follow it to its end, and name its log segment.
    Ident(ident::IdentArgs),
    /// Step a spring link through a grid of stiffness and frequency (each step an ordinary
    /// validated set), averaging its power and tracking over whole periods at each point; the
    /// link goes back to its spring afterwards.
    Sweep(sweep::SweepArgs),
    /// Latch the e-stop: every valve neutral until `finctl reset` (of all links).
    Estop {
        /// Longest wait for the daemon's answer, s.
        #[arg(long, default_value_t = 2.0, value_parser = parse_seconds)]
        timeout: f64,
        /// Longest wait, after the answer, for a published state that shows the e-stop
        /// latched and every valve neutral, ms (10-10000; it ends as soon as one does).
        #[arg(long, default_value_t = 1000.0, value_parser = parse_confirm_ms)]
        confirm_ms: f64,
    },
    /// Reset latched faults (and, for all links, the e-stop).
    Reset {
        /// Links to reset (1..4; repeat or comma-separate); default all, which also clears
        /// the e-stop.
        #[arg(long, value_delimiter = ',')]
        link: Vec<usize>,
        /// Longest wait for the daemon's answer, s.
        #[arg(long, default_value_t = 2.0, value_parser = parse_seconds)]
        timeout: f64,
    },
}

#[derive(Args)]
struct SetArgs {
    /// Link, 1 (tail root) to 4.
    #[arg(long)]
    link: usize,
    /// off | position | force | spring.
    #[arg(long, value_parser = parse_mode)]
    mode: Option<LinkMode>,
    /// Force controller: linear | linear-vcuuv | slide2 | slide3 | arc.
    #[arg(long, value_parser = parse_controller)]
    controller: Option<ControllerKind>,
    /// Virtual spring constant, N/m.
    #[arg(long)]
    ks: Option<f64>,
    /// Spring rest position, mm; or what the rest point follows: `swim` (the link's swim
    /// wave, plus the rest position; the rest point's own sinusoid goes to 0) or `own`.
    #[arg(long, allow_hyphen_values = true, value_parser = parse_x0)]
    x0: Option<X0Arg>,
    /// Rest-position sinusoid amplitude, mm.
    #[arg(long)]
    x0_amp_mm: Option<f64>,
    /// Rest-position sinusoid frequency, Hz.
    #[arg(long)]
    x0_freq: Option<f64>,
    /// Force reference (force mode), N.
    #[arg(long, allow_hyphen_values = true)]
    force: Option<f64>,
    /// Position offset on the swim wave (position mode), mm.
    #[arg(long, allow_hyphen_values = true)]
    position: Option<f64>,
    /// The controller's estimates from a file `finsim fit` wrote (`estimates = { ... }`);
    /// alone, without the other changes.
    #[arg(long)]
    estimates: Option<std::path::PathBuf>,
    /// Longest wait for the daemon to apply it, s.
    #[arg(long, default_value_t = 2.0, value_parser = parse_seconds)]
    timeout: f64,
}

#[derive(Args)]
struct SwimArgs {
    /// Frequency, Hz.
    #[arg(long)]
    freq: Option<f64>,
    /// Amplitude of each link, deg: four values, tail root first.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    amp_deg: Option<Vec<f64>>,
    /// Phase of each link, deg: four values.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    phase_deg: Option<Vec<f64>>,
    /// Longest wait for the daemon to apply it, s.
    #[arg(long, default_value_t = 2.0, value_parser = parse_seconds)]
    timeout: f64,
}

/// A duration flag in seconds: a finite number in (0, 1 day], checked before anything is sent.
pub(crate) fn parse_seconds(s: &str) -> Result<f64, String> {
    bounded_seconds(s, 86_400.0)
}

/// Seconds in (0, `max`].
pub(crate) fn bounded_seconds(s: &str, max: f64) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a number of seconds"))?;
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(v)
    } else {
        Err(format!("{s} s: must be more than 0 and at most {max} s"))
    }
}

/// `--x0`: a rest position, or what the rest point follows.
#[derive(Debug, Clone, Copy, PartialEq)]
enum X0Arg {
    /// The rest position, mm.
    Mm(f64),
    /// What it follows.
    Rest(RestPoint),
}

fn parse_x0(s: &str) -> Result<X0Arg, String> {
    if let Some(r) = RestPoint::ALL.into_iter().find(|r| r.name() == s) {
        return Ok(X0Arg::Rest(r));
    }
    s.parse::<f64>().map(X0Arg::Mm).map_err(|_| {
        let names: Vec<&str> = RestPoint::ALL.iter().map(|r| r.name()).collect();
        format!("a rest position in mm, or one of {}", names.join(", "))
    })
}

fn parse_mode(s: &str) -> Result<LinkMode, String> {
    if s == "ident" {
        return Err("ident: start an experiment with finctl ident".into());
    }
    LinkMode::ALL
        .iter()
        .find(|(n, _, _)| *n == s)
        .map(|(_, m, _)| *m)
        .ok_or_else(|| {
            let names: Vec<&str> = LinkMode::ALL.iter().map(|(n, _, _)| *n).collect();
            format!("one of {}", names.join(", "))
        })
}

fn parse_controller(s: &str) -> Result<ControllerKind, String> {
    ControllerKind::parse(s).ok_or_else(|| {
        let names: Vec<&str> = ControllerKind::ALL.iter().map(|(n, _)| *n).collect();
        format!("one of {}", names.join(", "))
    })
}

/// The daemon said no.
#[derive(Debug)]
pub(crate) struct Refused(pub(crate) String);

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "rejected by finforced: {}", self.0)
    }
}

impl std::error::Error for Refused {}

fn main() -> ExitCode {
    let cli = match finforce::console::parse::<Cli>() {
        Ok(c) => c,
        Err(code) => return code,
    };
    let vehicle = cli.vehicle.clone();
    let link = matches!(cli.cmd, Cmd::Bridge(_))
        .then(|| credentials(&cli))
        .transpose();
    let started = remote_target(&cli).and(link);
    match started.and_then(|link| run(cli.cmd, vehicle.as_deref(), link.flatten())) {
        Ok(()) => finforce::console::exit(0),
        // the reader went away (`finctl echo | head`): stop quietly
        Err(e) if finforce::is_broken_pipe(e.as_ref()) => finforce::console::exit(0),
        Err(e) => {
            finforce::errln!("finctl: {}", finforce::console::message(e.as_ref()));
            if e.is::<Refused>() && !finforce::console::stderr_lost() {
                ExitCode::from(1)
            } else {
                ExitCode::from(2)
            }
        }
    }
}

pub(crate) fn me() -> String {
    format!("finctl-{}", std::process::id())
}

/// `--user` and its password (FINCTL_PASSWORD or `--password-file`, never the command line).
pub(crate) fn credentials(cli: &Cli) -> Result<Option<(String, String)>> {
    match &cli.user {
        None if cli.password_file.is_some() => bail!("--password-file needs --user"),
        None => Ok(None),
        Some(u) => {
            let password = match &cli.password_file {
                Some(f) => finforce::files::read_text(f)
                    .map_err(|e| anyhow::anyhow!("--password-file {}: {e}", f.display()))?
                    .lines()
                    .next()
                    .unwrap_or("")
                    .to_string(),
                None => std::env::var("FINCTL_PASSWORD").map_err(|_| {
                    anyhow::anyhow!("--user {u}: set FINCTL_PASSWORD or give --password-file")
                })?,
            };
            if password.is_empty() {
                bail!("--user {u}: the password is empty");
            }
            if password.trim() != password {
                bail!(
                    "--user {u}: the password ({}) starts or ends with spaces, which a bridge's \
                     users file never has (zenoh trims each password there): remove them",
                    cli.password_file
                        .as_ref()
                        .map_or("FINCTL_PASSWORD".to_string(), |f| format!(
                            "--password-file {}",
                            f.display()
                        ))
                );
            }
            Ok(Some((u.clone(), password)))
        }
    }
}

/// `--remote`, `--vehicle`, `--user`, the password, the TLS files: checked, and set for every
/// subcommand.
fn remote_target(cli: &Cli) -> Result<()> {
    use finforce::remote::client::RemoteOptions;
    let Some(endpoint) = &cli.remote else {
        let bridge = matches!(cli.cmd, Cmd::Bridge(_));
        for (flag, given) in [
            ("--vehicle", cli.vehicle.is_some() && !bridge),
            ("--user", cli.user.is_some() && !bridge),
            ("--password-file", cli.password_file.is_some() && !bridge),
            ("--ca", cli.ca.is_some()),
            ("--cert", cli.cert.is_some()),
            ("--key", cli.key.is_some()),
        ] {
            if given {
                bail!("{flag} is for --remote ENDPOINT");
            }
        }
        source::set_target(None);
        return Ok(());
    };
    let opts = RemoteOptions {
        endpoint: endpoint.clone(),
        credentials: credentials(cli)?,
        tls: finforce::remote::TlsFiles {
            ca: cli.ca.clone(),
            cert: cli.cert.clone(),
            key: cli.key.clone(),
        },
        open_timeout: Duration::from_secs_f64(wait_of(&cli.cmd)),
    };
    let vehicle = match (&cli.cmd, &cli.vehicle) {
        (Cmd::List { .. }, _) => String::new(),
        (Cmd::Bridge(_), _) => bail!("finctl bridge runs on the vehicle: no --remote"),
        (Cmd::Ident(_) | Cmd::Sweep(_), _) => {
            bail!("finctl ident and sweep run on the vehicle only (they follow every cycle)")
        }
        (_, Some(v)) => finforce::remote::check_vehicle(v)?.to_string(),
        (_, None) => bail!("--remote needs --vehicle NAME (finctl --remote {endpoint} list)"),
    };
    source::set_target(Some(source::RemoteTarget { opts, vehicle }));
    Ok(())
}

/// The command's own `--timeout`, s, which also bounds the opening of a remote session; the
/// commands that have none give it zenoh's own 10 s.
fn wait_of(cmd: &Cmd) -> f64 {
    match cmd {
        Cmd::List { timeout }
        | Cmd::Status { timeout, .. }
        | Cmd::Estop { timeout, .. }
        | Cmd::Reset { timeout, .. } => *timeout,
        Cmd::Set(a) => a.timeout,
        Cmd::Swim(a) => a.timeout,
        _ => 10.0,
    }
}

fn run(cmd: Cmd, vehicle: Option<&str>, link: Option<(String, String)>) -> Result<()> {
    match cmd {
        Cmd::Bridge(a) => bridge::run(&a, vehicle, link),
        Cmd::List { timeout } => match source::remote() {
            Some(t) => bridge::list(&t.opts, Duration::from_secs_f64(timeout)),
            None => bail!("finctl list is for --remote ENDPOINT"),
        },
        Cmd::Set(a) => set(&a),
        Cmd::Swim(a) => swim(a),
        Cmd::Estop {
            timeout,
            confirm_ms,
        } => estop(timeout, confirm_ms),
        Cmd::Reset { link, timeout } => reset(&link, timeout),
        Cmd::Status { json, timeout } => status(json, timeout),
        Cmd::Echo { count } => echo(count),
        Cmd::Hz { seconds } => hz(seconds),
        Cmd::Attach(a) => attach::attach(&a, &me()),
        Cmd::Ident(a) => ident::ident(&a),
        Cmd::Sweep(a) => sweep::sweep(&a),
    }
}

/// `finctl set`: the estimates alone, or the link's other changes.
fn set(a: &SetArgs) -> Result<()> {
    // unknown links go to the daemon too, which names them (1-based)
    let link = a.link.checked_sub(1).unwrap_or(usize::MAX);
    if let Some(f) = &a.estimates {
        let others = [a.ks, a.x0_amp_mm, a.x0_freq, a.force, a.position];
        let other_given = a.mode.is_some() || a.controller.is_some() || a.x0.is_some();
        if other_given || others.iter().any(Option::is_some) {
            bail!("--estimates goes alone: send the other changes with another finctl set");
        }
        let est = finforce::daemon::config::load_estimates(f)?;
        let r = command(&Command::Estimates { link, est }, a.timeout)?;
        return show_applied(&r, Some(a.link));
    }
    let change = LinkChange {
        mode: a.mode,
        controller: a.controller,
        ks_n_per_m: a.ks,
        x0_mm: match a.x0 {
            Some(X0Arg::Mm(v)) => Some(v),
            _ => None,
        },
        x0_amp_mm: a.x0_amp_mm,
        x0_freq_hz: a.x0_freq,
        force_n: a.force,
        position_mm: a.position,
        x0: match a.x0 {
            Some(X0Arg::Rest(r)) => Some(r),
            _ => None,
        },
    };
    let r = command(&Command::SetLink { link, change }, a.timeout)?;
    show_applied(&r, Some(a.link))
}

/// `finctl swim`.
fn swim(a: SwimArgs) -> Result<()> {
    let s = SwimChange {
        freq_hz: a.freq,
        amp_deg: per_link("amp-deg", a.amp_deg)?,
        phase_deg: per_link("phase-deg", a.phase_deg)?,
    };
    let r = command(&Command::Swim(s), a.timeout)?;
    show_applied(&r, None)
}

/// A flag of one value per link (tail root first), or none given.
fn per_link(what: &str, v: Option<Vec<f64>>) -> Result<[Option<f64>; N_LINKS]> {
    match v {
        None => Ok([None; N_LINKS]),
        Some(v) if v.len() == N_LINKS => Ok(std::array::from_fn(|n| Some(v[n]))),
        Some(v) => bail!("--{what} takes 4 values (tail root first), not {}", v.len()),
    }
}

/// Send one command; a rejection is a [`Refused`] error.
pub(crate) fn command(c: &Command, timeout: f64) -> Result<CommandReply> {
    let r = source::call(&me(), c, Duration::from_secs_f64(timeout))?;
    if !r.is_accepted() {
        return Err(Refused(r.reason().to_string()).into());
    }
    Ok(r)
}

/// The first state that runs with the accepted change, printed.
fn show_applied(r: &CommandReply, link: Option<usize>) -> Result<()> {
    outln!(
        "accepted: configuration generation {} from cycle {} ({})",
        r.generation,
        r.cycle,
        r.reason()
    )?;
    let s = state_where(|s| s.generation >= r.generation)?;
    for (n, l) in s.links.iter().enumerate() {
        if link.is_none_or(|k| k == n + 1) {
            outln!(
                "link {}: {} {}",
                n + 1,
                view::mode_name(l.mode),
                view::setpoint_text(l, s.swim_freq_hz)
            )?;
        }
    }
    Ok(())
}

/// Wait for a published state that satisfies `ok`.
fn state_where(ok: impl Fn(&CycleState) -> bool) -> Result<CycleState> {
    let sub = Source::open(&me())?;
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end {
        if let Some(s) = sub.wait(Duration::from_millis(100))? {
            if ok(&s) {
                return Ok(s);
            }
        }
    }
    bail!("accepted, but no state sample shows it within 2 s")
}

fn parse_confirm_ms(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a number of milliseconds"))?;
    if v.is_finite() && (10.0..=10_000.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{s} ms: must be 10 to 10000 ms"))
    }
}

/// E-stop: sent first (`source::send_estop`), then reported done only once a published
/// state shows it latched and every valve neutral.
fn estop(timeout: f64, confirm_ms: f64) -> Result<()> {
    let sent = source::send_estop(&me(), Duration::from_secs_f64(timeout))?;
    let (how, note) = match &sent {
        source::EStopSent::Command(r) if !r.is_accepted() => {
            return Err(Refused(r.reason().to_string()).into())
        }
        source::EStopSent::Command(r) => (
            format!("accepted at cycle {}", r.cycle),
            r.reason().to_string(),
        ),
        source::EStopSent::Signal(why, pids) => {
            let pids: Vec<String> = pids.iter().map(ToString::to_string).collect();
            let how = format!("sent as SIGUSR1 to finforced (pid {})", pids.join(", "));
            finforce::errln!("finctl: finforce/command unreachable ({why}): e-stop {how}");
            (how, "by signal".to_string())
        }
    };
    let sub = Source::open(&me()).map_err(|e| {
        anyhow::anyhow!(
            "e-stop {how}, but no state can confirm it ({e:#}): check `finctl status`, and \
             stop the hydraulics another way if it does not show"
        )
    })?;
    // a remote state comes decimated and across the network: at least 1 s to show it
    let confirm_ms = if source::remote().is_some() {
        confirm_ms.max(1000.0)
    } else {
        confirm_ms
    };
    let end = Instant::now() + Duration::from_secs_f64(confirm_ms * 1e-3);
    while Instant::now() < end {
        let left = end.saturating_duration_since(Instant::now());
        if let Some(s) = sub.wait(left)? {
            if s.estop == 1 && s.links.iter().all(|l| l.u == 0.0) {
                outln!(
                    "E-STOP latched ({how}): every valve neutral from cycle {} ({note})",
                    s.cycle
                )?;
                return Ok(());
            }
        }
    }
    bail!(
        "e-stop {how}, but no published state shows it latched with every valve neutral \
         within {confirm_ms} ms: check `finctl status`, and stop the hydraulics another way if \
         it does not show"
    )
}

fn reset(links: &[usize], timeout: f64) -> Result<()> {
    let mut mask = 0u8;
    for &l in links {
        if !(1..=N_LINKS).contains(&l) {
            // the daemon names it
            mask |= 0x80;
        } else {
            mask |= 1 << (l - 1);
        }
    }
    if links.is_empty() {
        mask = 0x0F;
    }
    let r = command(&Command::Reset { mask }, timeout)?;
    let s = state_where(|s| s.cycle > r.cycle)?;
    let still: Vec<String> = (0..N_LINKS)
        .filter(|n| mask & (1 << n) != 0)
        .filter_map(|n| view::fault_name(s.links[n].fault).map(|f| format!("link {} ({f})", n + 1)))
        .collect();
    if still.is_empty() {
        outln!("reset at cycle {}: the links are healthy", s.cycle)?;
        return Ok(());
    }
    Err(Refused(format!(
        "still in fault after the reset: {}; a reset clears a link only when its inputs are \
         healthy in that cycle",
        still.join(", ")
    ))
    .into())
}

fn status(json: bool, timeout: f64) -> Result<()> {
    let sub = Source::open(&me())?;
    let Some(mut s) = sub.wait(Duration::from_secs_f64(timeout))? else {
        bail!("{}", sub.silent(timeout));
    };
    // the newest queued sample
    while let Some(n) = sub.next()? {
        s = n;
    }
    if json {
        outln!("{}", serde_json::to_string_pretty(&view::to_json(&s))?)?;
    } else {
        outln!("{}", view::to_text(&s).trim_end_matches('\n'))?;
    }
    Ok(())
}

fn echo(count: Option<u64>) -> Result<()> {
    let sub = Source::open(&me())?;
    let mut n = 0;
    while count.is_none_or(|c| n < c) {
        let Some(s) = sub.wait(Duration::from_secs(5))? else {
            bail!("{}", sub.silent(5.0));
        };
        outln!("{}", view::to_json(&s))?;
        n += 1;
    }
    Ok(())
}

fn hz(seconds: f64) -> Result<()> {
    let sub = Source::open(&me())?;
    let start = Instant::now();
    let (mut n, mut gaps, mut last) = (0u64, 0u64, None::<u64>);
    while start.elapsed().as_secs_f64() < seconds {
        if let Some(s) = sub.wait(Duration::from_millis(100))? {
            if let Some(l) = last {
                gaps += s.cycle.saturating_sub(l + 1);
            }
            last = Some(s.cycle);
            n += 1;
        }
    }
    let dt = start.elapsed().as_secs_f64();
    outln!(
        "finforce/state: {:.1} Hz over {dt:.1} s, {n} samples, {gaps} missed",
        n as f64 / dt
    )?;
    Ok(())
}
