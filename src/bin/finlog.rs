//! finlog: the logger. A separate process that subscribes to finforced's
//! `finforce/state` and writes every sample to MCAP (JSON schema + JSON, chunked, zstd,
//! rotated by size) or CSV, counting gaps through the cycle counter. It starts before or after
//! the daemon and follows a restart; SIGTERM/SIGINT finish the file properly and report the
//! samples, gaps, restarts and the publish-to-receive latency. A full disk stops the writing,
//! not the logger: it says so once, counts the samples it loses, and resumes in a new file
//! when there is room again (`finforce::logger::mcap`). An identification experiment (`finctl
//! ident`) gets a file of its own, `...-ident-l<link>-g<generation>.mcap`.
//! `finlog export FILE.mcap --csv OUT.csv` converts a log. `--foxglove [IP:PORT]` also serves
//! the state live to Foxglove (`finforce::logger::foxglove`), decimated to `--foxglove-hz`; with it
//! `--out` may be left out (a live view without files).

use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, bail, Context, Result};
use clap::{Parser, Subcommand};
use finforce::csv;
use finforce::daemon::rt::{monotonic_now_ns, process_cpu_ns};
use finforce::ipc::audit::AuditSubscriber;
use finforce::ipc::config_feed::ConfigSubscriber;
use finforce::ipc::latency::LatencyHist;
use finforce::ipc::progress::ProgressReporter;
use finforce::ipc::{Feed, Receive, StateSubscriber};
use finforce::logger::foxglove::{self, LiveView};
use finforce::logger::mcap::{flatten, McapLog};
use finforce::view;

#[derive(Parser)]
#[command(name = "finlog", version, about = "Log every finforced state sample")]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    /// Directory for the log files.
    #[arg(long)]
    out: Option<PathBuf>,
    /// mcap (default) or csv.
    #[arg(long, default_value = "mcap")]
    format: String,
    /// Start a new file after this many MB (0: never).
    #[arg(long, default_value_t = 256)]
    rotate_mb: u64,
    /// How to wait for the next sample: `paced` (sleep until just before the daemon's next
    /// publish, learned from the samples' stamps, and poll around it; the event otherwise),
    /// `event` (wait on the event finforced raises with each sample), `poll` (sleep --poll-us
    /// between polls).
    #[arg(long, default_value = "paced", value_parser = ["paced", "event", "poll"])]
    receive: String,
    /// paced: start polling this long before the expected publish, us (10 to 2000; default
    /// 100).
    #[arg(long, value_parser = clap::value_parser!(u64).range(10..=2000))]
    lead_us: Option<u64>,
    /// paced: a publish later than this after the daemon's deadline counts against the
    /// learned schedule, us (10 to 2000; default 500).
    #[arg(long, value_parser = clap::value_parser!(u64).range(10..=2000))]
    hold_us: Option<u64>,
    /// poll: sleep between polls when nothing is queued, us (10 to 100000; default 500).
    #[arg(long, value_parser = clap::value_parser!(u64).range(10..=100_000))]
    poll_us: Option<u64>,
    /// Also serve the state live to Foxglove (WebSocket, "Open connection" in Foxglove) on
    /// IP:PORT; alone, on 127.0.0.1:8765 (this machine only). Another address only when given,
    /// with --foxglove-unauthenticated (0.0.0.0:8765: every interface, no authentication).
    #[arg(long, value_name = "IP:PORT", num_args = 0..=1, default_missing_value = foxglove::DEFAULT_BIND)]
    foxglove: Option<String>,
    /// Let --foxglove listen beyond loopback: anyone who reaches the port reads the state.
    #[arg(long)]
    foxglove_unauthenticated: bool,
    /// The live view's rate, Hz (default 50; the daemon's rate or more: every sample).
    #[arg(long, value_name = "HZ")]
    foxglove_hz: Option<f64>,
    /// A browser origin the live view admits (repeatable; e.g. https://app.foxglove.dev).
    /// A request with any other Origin is refused: a web page may not read the state.
    #[arg(long, value_name = "URL")]
    foxglove_origin: Vec<String>,
    /// Foxglove clients at once (1 to 64; default 4); one more is refused.
    #[arg(long, value_name = "N")]
    foxglove_max_clients: Option<usize>,
}

impl Cli {
    fn receive(&self) -> Result<Receive> {
        let mode = self.receive.as_str();
        let given = [
            ("lead-us", self.lead_us, "paced"),
            ("hold-us", self.hold_us, "paced"),
            ("poll-us", self.poll_us, "poll"),
        ];
        if let Some((flag, _, owner)) = given.iter().find(|(_, v, o)| v.is_some() && *o != mode) {
            bail!("--{flag} is for --receive {owner}, not --receive {mode}");
        }
        let us = |v: Option<u64>, d: Duration| v.map_or(d, Duration::from_micros);
        Ok(match mode {
            "paced" => Receive::Paced {
                lead: us(self.lead_us, Receive::LEAD),
                hold: us(self.hold_us, Receive::HOLD),
            },
            "event" => Receive::Event,
            _ => Receive::Poll(us(self.poll_us, Duration::from_micros(500))),
        })
    }

    /// The live view, started, when `--foxglove` asks for one.
    fn live(&self) -> Result<Option<LiveView>> {
        let Some(addr) = &self.foxglove else {
            if let Some(hz) = self.foxglove_hz {
                bail!("--foxglove-hz {hz} is for the live view: add --foxglove");
            }
            if self.foxglove_unauthenticated {
                bail!("--foxglove-unauthenticated is for the live view: add --foxglove IP:PORT");
            }
            if let Some(o) = self.foxglove_origin.first() {
                bail!("--foxglove-origin {o} is for the live view: add --foxglove");
            }
            if let Some(n) = self.foxglove_max_clients {
                bail!("--foxglove-max-clients {n} is for the live view: add --foxglove");
            }
            return Ok(None);
        };
        let policy = foxglove::policy(&self.foxglove_origin, self.foxglove_max_clients)?;
        let addr = foxglove::parse_addr(addr)?;
        if !addr.ip().is_loopback() && !self.foxglove_unauthenticated {
            bail!(
                "--foxglove {addr}: beyond loopback anyone who reaches the port reads the \
                 vehicle's state, without authentication: add --foxglove-unauthenticated to \
                 mean it, or reach 127.0.0.1 through an SSH tunnel"
            );
        }
        let hz = self.foxglove_hz.unwrap_or(foxglove::DEFAULT_HZ);
        let view = LiveView::start(addr, hz, policy)?;
        let reach = if addr.ip().is_loopback() {
            "this machine only"
        } else {
            "the network, without authentication"
        };
        finforce::errln!(
            "finlog: Foxglove live view on ws://{} ({reach}): {} at {hz} Hz",
            view.addr(),
            foxglove::TOPIC
        );
        Ok(Some(view))
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Convert an MCAP log to a new CSV (never over an existing file): chunk CRCs are
    /// checked; what is damaged is reported and the sound samples before it exported, exit 1.
    Export {
        /// The MCAP file.
        file: PathBuf,
        /// The CSV to write.
        #[arg(long)]
        csv: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = match finforce::console::parse::<Cli>() {
        Ok(c) => c,
        Err(code) => return code,
    };
    let r = match (&cli.cmd, &cli.out) {
        (Some(Cmd::Export { file, csv }), _) => export(file, csv),
        (None, None) if cli.foxglove.is_none() => Err(anyhow!(
            "--out DIR is required (or --foxglove for a live view only, or: finlog export)"
        )),
        (None, out) => cli
            .receive()
            .and_then(|r| Ok((r, cli.live()?)))
            .and_then(|(r, live)| log(out.as_deref(), &cli.format, cli.rotate_mb, r, live))
            .map(|()| true),
    };
    match r {
        Ok(true) => finforce::console::exit(0),
        // an export that lost samples to damage
        Ok(false) => finforce::console::exit(1),
        Err(e) => {
            finforce::errln!("finlog: {}", finforce::console::message(e.as_ref()));
            ExitCode::from(2)
        }
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Where samples go.
enum Sink {
    Mcap(Box<McapLog>),
    Csv {
        w: std::io::BufWriter<std::fs::File>,
        path: PathBuf,
        header: bool,
        written: u64,
    },
}

impl Sink {
    /// The configurations published since the last call (MCAP only: a CSV has no place for
    /// them, and `finsim replay` reads MCAP).
    fn write_configs(&mut self, configs: &ConfigSubscriber) -> Result<()> {
        let (got, bad) = configs.drain()?;
        if bad > 0 {
            finforce::errln!("finlog: {bad} configuration sample(s) not UTF-8: not logged");
        }
        if let Sink::Mcap(l) = self {
            for (g, toml) in got {
                l.write_config(g, &toml, now_ns())?;
            }
        }
        Ok(())
    }

    /// The audit records published since the last call (MCAP only, as the configurations).
    fn write_audits(&mut self, audits: &AuditSubscriber) -> Result<()> {
        let (got, bad) = audits.drain()?;
        if bad > 0 {
            finforce::errln!("finlog: {bad} audit sample(s) not UTF-8: not logged");
        }
        if let Sink::Mcap(l) = self {
            for a in got {
                l.write_audit(&a, now_ns())?;
            }
        }
        Ok(())
    }

    fn write(&mut self, s: &finforce::ipc::CycleState) -> Result<()> {
        match self {
            Sink::Mcap(l) => {
                l.write(s, now_ns())?;
                if let Some(n) = l.take_notice() {
                    finforce::errln!("finlog: {n}");
                }
                for p in l.take_segments() {
                    finforce::errln!(
                        "finlog: identification experiment logged in {}",
                        p.display()
                    );
                }
                Ok(())
            }
            Sink::Csv {
                w, header, written, ..
            } => {
                let mut cols = vec![];
                flatten(&view::to_json(s), "", &mut cols);
                if !*header {
                    writeln!(w, "{}", csv::line(cols.iter().map(|(k, _)| k.as_str())))?;
                    *header = true;
                }
                writeln!(w, "{}", csv::line(cols.iter().map(|(_, v)| v.as_str())))?;
                *written += 1;
                Ok(())
            }
        }
    }

    fn finish(&mut self) -> Result<String> {
        match self {
            Sink::Mcap(l) => {
                l.finish_file()?;
                let s = l.stats;
                let audits = match s.lost_audits {
                    0 => String::new(),
                    n => format!(", {n} audit record(s) lost to refused writes"),
                };
                Ok(format!(
                    "{} samples in {} file(s) ({}), {} missed cycles, {} daemon restart(s), \
                     {} lost to refused writes ({} stop(s)){audits}",
                    s.written,
                    s.files,
                    match l.paths.as_slice() {
                        [] => String::new(),
                        [one] => one.display().to_string(),
                        [first, .., last] => format!("{} .. {}", first.display(), last.display()),
                    },
                    s.gaps,
                    s.restarts,
                    s.lost,
                    s.stops
                ))
            }
            Sink::Csv {
                w, path, written, ..
            } => {
                w.flush()?;
                Ok(format!("{written} samples in {}", path.display()))
            }
        }
    }
}

fn log(
    out: Option<&Path>,
    format: &str,
    rotate_mb: u64,
    receive: Receive,
    mut live: Option<LiveView>,
) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("signal handler")?;
    }
    let mut sink = match out {
        Some(out) => Some(open_sink(out, format, rotate_mb)?),
        None => None,
    };
    let feeds = Feeds::open(receive)?;
    // what it has taken, so that a lock-step daemon never outruns it (`ipc::progress`)
    let progress = Progress(
        ProgressReporter::create(&format!("finlog-progress-{}", std::process::id()))
            .map_err(|e| Progress::off(&e))
            .ok(),
    );
    finforce::errln!(
        "finlog: subscribed to finforce/state, receiving {}; waiting for finforced",
        receive.describe()
    );
    let start = (process_cpu_ns(), monotonic_now_ns());
    let mut tally = Tally {
        progress,
        gaps: Gaps::default(),
        latency: LatencyHist::default(),
    };
    feeds.follow(&stop, &mut tally, &mut sink, &mut live)?;
    feeds.drain(&mut tally, &mut sink)?;
    tally.progress.leave();
    let written = match &mut sink {
        Some(sink) => {
            sink.write_configs(&feeds.configs)?;
            sink.write_audits(&feeds.audits)?;
            sink.finish()?
        }
        None => "no files (live view only)".to_string(),
    };
    report_stop(&written, &tally, live.as_ref(), &feeds.sub, start);
    Ok(())
}

/// finforced's services the logger reads: the state, the configurations, the audit records.
struct Feeds {
    // in this order they close (fields drop first to last): the audits, the configurations,
    // the state
    audits: AuditSubscriber,
    configs: ConfigSubscriber,
    sub: StateSubscriber,
}

impl Feeds {
    /// Subscribe to the three, the state received as `receive` says.
    fn open(receive: Receive) -> Result<Feeds> {
        // the subscriber holds the service open: it exists before the daemon's first cycle and
        // across a daemon restart, so every cycle of every run is received
        let mut sub = StateSubscriber::open_or_create(
            &format!("finlog-{}", std::process::id()),
            Feed::Direct,
        )?;
        sub.set_receive(receive);
        let configs =
            ConfigSubscriber::open_or_create(&format!("finlog-config-{}", std::process::id()))?;
        let audits =
            AuditSubscriber::open_or_create(&format!("finlog-audit-{}", std::process::id()))?;
        Ok(Feeds {
            audits,
            configs,
            sub,
        })
    }

    /// Every sample until `stop`: counted, written with the configurations and audit
    /// records before it, offered to the live view; saying when the daemon comes and goes.
    fn follow(
        &self,
        stop: &AtomicBool,
        tally: &mut Tally,
        sink: &mut Option<Sink>,
        live: &mut Option<LiveView>,
    ) -> Result<()> {
        let mut attached = false;
        let mut last = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            match self.sub.wait(Duration::from_millis(100))? {
                Some(s) => {
                    tally.took(&s);
                    if !attached {
                        finforce::errln!("finlog: attached: receiving from cycle {}", s.cycle);
                        attached = true;
                    }
                    if let Some(sink) = sink {
                        sink.write_configs(&self.configs)?;
                        sink.write_audits(&self.audits)?;
                        sink.write(&s)?;
                    }
                    if let Some(v) = live {
                        v.offer(&s, now_ns());
                    }
                    last = Instant::now();
                }
                None => {
                    if attached && last.elapsed() > Duration::from_secs(1) {
                        finforce::errln!("finlog: no sample for 1 s: waiting for finforced");
                        attached = false;
                    }
                }
            }
        }
        Ok(())
    }

    /// What was queued when the signal came, counted and written too.
    fn drain(&self, tally: &mut Tally, sink: &mut Option<Sink>) -> Result<()> {
        // a daemon that stopped just before (its final, neutral cycle last) leaves its last
        // samples in the queue. Bounded by the queue's size, so a daemon still running cannot
        // keep finlog from stopping.
        let mut drained = 0;
        while drained < finforce::ipc::STATE_BUFFER {
            let Some(s) = self.sub.next()? else { break };
            tally.took(&s);
            if let Some(sink) = sink {
                sink.write(&s)?;
            }
            drained += 1;
        }
        Ok(())
    }
}

/// What the logger counts of every sample it takes.
struct Tally {
    progress: Progress,
    gaps: Gaps,
    latency: LatencyHist,
}

impl Tally {
    /// Count sample `s`: its progress reported, its gap said, its receive latency recorded.
    fn took(&mut self, s: &finforce::ipc::CycleState) {
        self.progress.took(s.cycle);
        self.gaps.saw(s.cycle);
        self.latency.record_since(s.published_mono_ns);
    }
}

/// The stop line: what was `written`, the receive latency, the CPU used since `start`
/// (process CPU and monotonic wall clock, ns), how samples were waited for, the live view.
fn report_stop(
    written: &str,
    tally: &Tally,
    live: Option<&LiveView>,
    sub: &StateSubscriber,
    (cpu0, wall0): (u64, u64),
) {
    let shown = live.map_or(String::new(), |v| {
        format!(
            "; live view: {} samples sent, {} client(s) at the end, {} refused",
            v.sent,
            v.clients(),
            v.refused()
        )
    });
    let cpu = (process_cpu_ns() - cpu0) as f64 / (monotonic_now_ns() - wall0).max(1) as f64;
    let st = sub.stats();
    finforce::errln!(
        "finlog: stopped: {}; receive latency {}; cpu {:.1} % of one core; {} in a paced window, \
         {} windows missed, {} event waits{shown}",
        written,
        tally.latency.summary(),
        100.0 * cpu,
        st.in_window,
        st.windows_missed,
        st.event_waits
    );
}

/// The file sink in `out`.
/// Says when cycles go missing, as it happens (the first gap at once, then at most every
/// [`Gaps::EVERY`] with what went missing since): a logger that falls past its buffer is seen
/// in the journal when it does, not only in the stop line's count.
#[derive(Default)]
struct Gaps {
    last: Option<u64>,
    unsaid: u64,
    total: u64,
    said: Option<Instant>,
}

impl Gaps {
    const EVERY: Duration = Duration::from_secs(10);

    fn saw(&mut self, cycle: u64) {
        // a smaller cycle is a daemon that restarted (counted by the sink), not a gap
        if let Some(missed) = self.last.and_then(|l| cycle.checked_sub(l + 1)) {
            self.unsaid += missed;
            self.total += missed;
        }
        self.last = Some(cycle);
        if self.unsaid > 0 && self.said.is_none_or(|t| t.elapsed() >= Self::EVERY) {
            finforce::errln!(
                "finlog: {} cycle(s) missed before cycle {cycle} ({} in all): this logger fell \
                 more than its {} samples behind finforced (a starved CPU or a slow disk)",
                self.unsaid,
                self.total,
                finforce::ipc::STATE_BUFFER
            );
            self.unsaid = 0;
            self.said = Some(Instant::now());
        }
    }
}

/// The progress reports, off (said once) when they fail: the log goes on without them.
struct Progress(Option<ProgressReporter>);

impl Progress {
    fn off(e: &finforce::ipc::IpcError) {
        finforce::errln!(
            "finlog: not reporting progress on finforce/log-progress ({e}): a lock-step daemon \
             may outrun this logger (it counts the missed cycles)"
        );
    }

    fn took(&mut self, cycle: u64) {
        if let Some(Err(e)) = self.0.as_mut().map(|p| p.took(cycle)) {
            Self::off(&e);
            self.0 = None;
        }
    }

    fn leave(&mut self) {
        if let Some(Err(e)) = self.0.as_mut().map(ProgressReporter::leave) {
            Self::off(&e);
        }
        self.0 = None;
    }
}

fn open_sink(out: &Path, format: &str, rotate_mb: u64) -> Result<Sink> {
    finforce::files::out_dir("--out", out)?;
    let sink = match format {
        "mcap" => Sink::Mcap(Box::new(McapLog::new(out, rotate_mb)?)),
        "csv" => {
            let path = out.join(format!(
                "finforce-{}-{}.csv",
                now_ns() / 1_000_000_000,
                std::process::id()
            ));
            let f = std::fs::File::create_new(&path).with_context(|| path.display().to_string())?;
            Sink::Csv {
                w: std::io::BufWriter::new(f),
                path,
                header: false,
                written: 0,
            }
        }
        f => bail!("--format {f}: mcap or csv"),
    };
    finforce::errln!("finlog: logging to {}", out.display());
    Ok(sink)
}

/// Export the sound samples of `file` to a new CSV `csv`; `Ok(false)` when part of the file
/// was damaged (the sound part is exported, the damage reported).
fn export(file: &Path, csv: &Path) -> Result<bool> {
    let mut out = CsvExport {
        w: std::io::BufWriter::new(create_csv(file, csv)?),
        header: vec![],
        reshaped: 0,
        first_new: None,
        cycles: CycleGaps::default(),
    };
    let mut failed = None;
    // sample by sample: a long run's file never sits in memory as JSON
    let report = finforce::logger::mcap::scan(file, |m| match out.sample(&m) {
        Ok(()) => ControlFlow::Continue(()),
        Err(e) => {
            failed = Some(e);
            ControlFlow::Break(())
        }
    });
    let report = report.inspect_err(|_| drop(std::fs::remove_file(csv)))?;
    if let Some(e) = failed {
        bail!("--csv {}: {e}", csv.display());
    }
    if report.samples == 0 && report.damage.is_none() {
        drop(std::fs::remove_file(csv));
        bail!(
            "{}: no state sample ({}) in it; its topics: {}",
            file.display(),
            finforce::logger::mcap::TOPIC,
            if report.topics.is_empty() {
                "none".to_string()
            } else {
                report.topics.join(", ")
            }
        );
    }
    out.w
        .flush()
        .map_err(|e| anyhow!("--csv {}: {e}", csv.display()))?;
    finforce::errln!("finlog: {} samples to {}", report.samples, csv.display());
    if let Some(first) = out.cycles.first_after {
        finforce::errln!(
            "finlog: the cycle counter skips {} cycle(s) in {} gap(s), the first after cycle \
             {first} (samples the logger missed, or a part of the file lost)",
            out.cycles.missing,
            out.cycles.gaps
        );
    }
    let (reshaped, first_new) = (out.reshaped, out.first_new);
    if reshaped > 0 {
        finforce::errln!(
            "finlog: {reshaped} sample(s) had other columns than the header's (the first \
             sample's){}: written in the header's columns",
            first_new.map_or(String::new(), |k| format!(
                "; columns the header lacks, such as {k}, are not in the CSV"
            ))
        );
    }
    if let Some(d) = &report.damage {
        finforce::errln!(
            "finlog: {}: {d}; the samples before it were exported",
            file.display()
        );
    }
    Ok(report.damage.is_none() && reshaped == 0)
}

/// The new file an export writes `csv` to: never the input `file`, never over a file.
fn create_csv(file: &Path, csv: &Path) -> Result<std::fs::File> {
    let same = match (std::fs::canonicalize(file), std::fs::canonicalize(csv)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        bail!(
            "--csv {} is the input file: refusing to write over it",
            csv.display()
        );
    }
    std::fs::File::create_new(csv).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            anyhow!(
                "--csv {}: exists; remove it or name another file (nothing is overwritten)",
                csv.display()
            )
        } else {
            anyhow!("--csv {}: {e}", csv.display())
        }
    })
}

/// An export's CSV as it is written: one header, the first sample's columns; every later
/// sample in that order (a column it lacks empty), and a column the header lacks counted and
/// reported, never silently lost.
struct CsvExport {
    w: std::io::BufWriter<std::fs::File>,
    header: Vec<String>,
    /// Samples whose columns were not the header's.
    reshaped: usize,
    /// The first column seen that the header lacks.
    first_new: Option<String>,
    cycles: CycleGaps,
}

/// Gaps in the exported samples' cycle counter.
#[derive(Default)]
struct CycleGaps {
    last: Option<u64>,
    missing: u64,
    gaps: u64,
    first_after: Option<u64>,
}

/// A flattened key that is layout padding (`_pad` at any depth).
fn is_padding(key: &str) -> bool {
    key.split('.').any(|part| part == "_pad")
}

impl CycleGaps {
    /// Note sample cycle `c` (a counter that goes back is a restart, not a gap).
    fn saw(&mut self, c: u64) {
        if let Some(l) = self.last {
            if c > l.saturating_add(1) {
                self.missing += c - l - 1;
                self.gaps += 1;
                self.first_after.get_or_insert(l);
            }
        }
        self.last = Some(c);
    }
}

impl CsvExport {
    /// Write sample `m`'s line (the header first, from the first sample).
    fn sample(&mut self, m: &serde_json::Value) -> std::io::Result<()> {
        if let Some(c) = m["cycle"].as_u64() {
            self.cycles.saw(c);
        }
        let mut cols = vec![];
        flatten(m, "", &mut cols);
        // the shared-memory layout's padding is no column of the record
        cols.retain(|(k, _)| !is_padding(k));
        let (w, header) = (&mut self.w, &mut self.header);
        if header.is_empty() {
            *header = cols.iter().map(|(k, _)| k.clone()).collect();
            writeln!(w, "{}", csv::line(header.iter().map(String::as_str)))?;
        }
        if cols.len() == header.len() && cols.iter().zip(header.iter()).all(|((k, _), h)| k == h) {
            return writeln!(w, "{}", csv::line(cols.iter().map(|(_, v)| v.as_str())));
        }
        self.reshaped += 1;
        if let Some((k, _)) = cols.iter().find(|(k, _)| !header.contains(k)) {
            self.first_new.get_or_insert_with(|| k.clone());
        }
        let value = |h: &String| {
            cols.iter()
                .find(|(k, _)| k == h)
                .map_or("", |(_, v)| v.as_str())
        };
        writeln!(w, "{}", csv::line(header.iter().map(value)))
    }
}
