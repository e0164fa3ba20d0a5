//! finlog's file side: every [`CycleState`] as one JSON message in MCAP (`jsonschema` schema
//! plus `json` messages, which Foxglove and PlotJuggler open without ROS), chunked and
//! zstd-compressed, rotated by size, with gaps in the cycle counter counted. Not real time:
//! the logger is its own process and allocates freely.
//!
//! A full disk (or any write the file system refuses) stops the writing, not the logger: the
//! file in progress is left readable up to its last complete chunk, every sample received
//! meanwhile is counted as lost, and once the directory has room for [`RESUME_BYTES`] again
//! (checked at most once a second) logging resumes in a new file. [`McapLog::take_notice`]
//! hands the caller one line for each change.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::{Duration, Instant};

use serde_json::{json, Map, Value};
use thiserror::Error;

use crate::contract::IdentStatus;
use crate::ipc::CycleState;
use crate::view;

/// The MCAP topic of the state samples.
pub const TOPIC: &str = "/finforce/state";
/// The MCAP topic of the configurations, one message per generation (`{generation, toml}`,
/// from `finforce/config`); every file carries the ones it needs, written when it opens.
pub const CONFIG_TOPIC: &str = "/finforce/config";
/// The MCAP topic of the command audit, one message per command the daemon decided on (an
/// `ipc::audit::AuditRecord` as JSON, from `finforce/audit`).
pub const AUDIT_TOPIC: &str = "/finforce/audit";
/// Audit records kept while no file is open (writing stopped), written into the next one.
const AUDITS_KEPT: usize = 1024;
/// Configurations kept for the next file (the newest generations).
const CONFIGS_KEPT: usize = 16;
/// Chunk size, bytes: with a flush per chunk, a killed logger loses at most the last one.
pub const CHUNK_BYTES: u64 = 256 * 1024;
/// Free space a full directory needs before logging resumes, bytes (a few compressed chunks).
pub const RESUME_BYTES: u64 = 4 * CHUNK_BYTES;
/// The longest record (a chunk, compressed or not; a message) a reader takes: far above
/// finlog's own (a chunk is `CHUNK_BYTES` and one message), far below what a crafted length
/// could make it reserve.
pub const MAX_RECORD_BYTES: usize = 64 * CHUNK_BYTES as usize;
/// How often a full directory is checked for space.
const RETRY_EVERY: Duration = Duration::from_secs(1);

/// The file under the MCAP writer: the first error the file system gives is kept and every
/// later write is dropped (the position still advancing, as the writer expects), so that the
/// writer never fails half way through a record and the file keeps what was written before.
struct Guarded {
    file: File,
    pos: u64,
    failed: Rc<RefCell<Option<std::io::Error>>>,
}

impl Write for Guarded {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.failed.borrow().is_none() {
            match self.file.write(buf) {
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => return Err(e),
                Err(e) => *self.failed.borrow_mut() = Some(e),
                Ok(n) => {
                    self.pos += n as u64;
                    return Ok(n);
                }
            }
        }
        self.pos += buf.len() as u64;
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if self.failed.borrow().is_none() {
            if let Err(e) = self.file.flush() {
                *self.failed.borrow_mut() = Some(e);
            }
        }
        Ok(())
    }
}

impl Seek for Guarded {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        if self.failed.borrow().is_none() {
            self.pos = self.file.seek(pos)?;
            return Ok(self.pos);
        }
        // writing into the void: only the position the writer believes in
        self.pos = match pos {
            SeekFrom::Start(p) => p,
            SeekFrom::Current(d) => self.pos.saturating_add_signed(d),
            SeekFrom::End(d) => self.pos.saturating_add_signed(d),
        };
        Ok(self.pos)
    }
}

type Writer = mcap::Writer<BufWriter<Guarded>>;

/// Why logging failed.
#[derive(Debug, Error)]
pub enum LogError {
    /// File system.
    #[error("{path}: {err}")]
    Io {
        /// File or directory.
        path: PathBuf,
        /// OS error.
        err: std::io::Error,
    },
    /// The MCAP library.
    #[error("{path}: mcap: {err}")]
    Mcap {
        /// File.
        path: PathBuf,
        /// Its error.
        err: mcap::McapError,
    },
    /// The file does not start with the MCAP magic.
    #[error("{path}: not an MCAP file (no MCAP magic at its start)")]
    NotMcap {
        /// File.
        path: PathBuf,
    },
}

/// What [`read_checked`] found in a file.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadReport {
    /// Every sound state message, in order.
    pub samples: Vec<Value>,
    /// Every configuration message (`/finforce/config`), in order: (generation, TOML).
    pub configs: Vec<(u64, String)>,
    /// Every audit record (`/finforce/audit`), in order.
    pub audits: Vec<Value>,
    /// What is damaged and where (a chunk whose CRC fails, a truncated end, a sample that is
    /// not JSON); `None` for a sound, finished file.
    pub damage: Option<String>,
}

/// A JSON schema (draft 2020-12 subset) describing `v`'s shape.
pub fn schema_of(v: &Value) -> Value {
    match v {
        Value::Object(m) => {
            let props: Map<String, Value> =
                m.iter().map(|(k, x)| (k.clone(), schema_of(x))).collect();
            json!({ "type": "object", "properties": props })
        }
        Value::Array(a) => {
            json!({ "type": "array", "items": a.first().map_or(json!({}), schema_of) })
        }
        Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
        Value::Number(_) => json!({ "type": "integer" }),
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Null => json!({ "type": ["null", "string"] }),
    }
}

/// The JSON schema of every `/finforce/state` message, in the MCAP files and on finlog's live
/// view alike: the shape of a [`CycleState`], from the default state, so that it never
/// depends on which sample came first (a link's `fault_name` is `null` or a string; every
/// float a `number`: a non-finite one is written as `null`, which only a fault produces).
pub fn state_schema() -> Value {
    schema_of(&view::to_json(&CycleState::default()))
}

/// Counters of a logging run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LogStats {
    /// Samples written.
    pub written: u64,
    /// Cycles missing between consecutive samples.
    pub gaps: u64,
    /// Times the cycle counter went back (a daemon restart).
    pub restarts: u64,
    /// Files finished.
    pub files: u32,
    /// Samples received while the disk refused writes (not in any file).
    pub lost: u64,
    /// Times writing stopped on a refused write.
    pub stops: u32,
    /// Audit records dropped while writing stopped (past what is kept for the next file).
    pub lost_audits: u64,
}

/// A rotating MCAP writer.
pub struct McapLog {
    dir: PathBuf,
    stem: String,
    rotate_bytes: u64,
    /// The file being written, its writer and its channels (state, configuration, audit).
    current: Option<(PathBuf, Writer, [u16; 3])>,
    /// Audit records not yet in a file (none open, or writing stopped).
    audits: Vec<String>,
    /// The newest configurations by generation, for the files still to open.
    configs: BTreeMap<u64, String>,
    bytes: u64,
    failed: Rc<RefCell<Option<std::io::Error>>>,
    /// Writing stopped (a refused write): since when we last checked for space.
    stopped: Option<Instant>,
    notice: Option<String>,
    last_cycle: Option<u64>,
    /// Samples handed to the current file's writer.
    file_written: u64,
    /// Counters.
    pub stats: LogStats,
    /// Every file written, in order.
    pub paths: Vec<PathBuf>,
    /// The identification experiment (link, generation) the current file holds alone.
    experiment: Option<(usize, u64)>,
    /// Finished files that hold one experiment each, not yet taken.
    segments: Vec<PathBuf>,
}

impl McapLog {
    /// Log into `dir` (created), new files after `rotate_mb` MB of messages (0: never).
    pub fn new(dir: &Path, rotate_mb: u64) -> Result<Self, LogError> {
        std::fs::create_dir_all(dir).map_err(|err| LogError::Io {
            path: dir.into(),
            err,
        })?;
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        Ok(Self {
            dir: dir.into(),
            // two loggers started in the same second must not share a name
            stem: format!("finforce-{stamp}-{}", std::process::id()),
            rotate_bytes: rotate_mb.saturating_mul(1 << 20),
            current: None,
            audits: Vec::new(),
            configs: BTreeMap::new(),
            bytes: 0,
            failed: Rc::new(RefCell::new(None)),
            stopped: None,
            notice: None,
            last_cycle: None,
            file_written: 0,
            stats: LogStats::default(),
            paths: vec![],
            experiment: None,
            segments: vec![],
        })
    }

    /// Open the next file (never over an existing one) with its channels, and write into it
    /// the configurations kept and the audit records waiting.
    fn open(&mut self, log_time_ns: u64) -> Result<(), LogError> {
        let path = self.next_path();
        let mk = |err| LogError::Io {
            path: path.clone(),
            err,
        };
        // never over an existing file
        let file = File::create_new(&path).map_err(mk)?;
        let mcap_err = |err| LogError::Mcap {
            path: path.clone(),
            err,
        };
        *self.failed.borrow_mut() = None;
        let file = Guarded {
            file,
            pos: 0,
            failed: self.failed.clone(),
        };
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let cids = add_channels(&mut w).map_err(mcap_err)?;
        self.paths.push(path.clone());
        self.current = Some((path, w, cids));
        self.write_kept(log_time_ns)?;
        self.bytes = 0;
        self.file_written = 0;
        Ok(())
    }

    /// The next file's path: the run's stem, its number, and the experiment it holds alone.
    fn next_path(&self) -> PathBuf {
        let label = self
            .experiment
            .map_or(String::new(), |(n, g)| format!("-ident-l{}-g{g}", n + 1));
        self.dir
            .join(format!("{}-{:03}{label}.mcap", self.stem, self.paths.len()))
    }

    /// Into the file just opened: every configuration kept, then the audit records that
    /// waited for a file.
    fn write_kept(&mut self, log_time_ns: u64) -> Result<(), LogError> {
        let known: Vec<(u64, String)> = self.configs.iter().map(|(g, t)| (*g, t.clone())).collect();
        for (g, t) in known {
            // a refused write closes the file: the rest waits for the next one
            if self.current.is_none() {
                return Ok(());
            }
            self.write_config_message(g, &t, log_time_ns)?;
        }
        let mut into_file = 0;
        while self.current.is_some() && !self.audits.is_empty() {
            let a = self.audits.remove(0);
            self.put(2, 0, [log_time_ns; 2], a.as_bytes())?;
            if self.refused() {
                // this one is kept for the next file; the ones before it in the same chunk
                // never reached the disk
                self.audits.insert(0, a);
                self.stats.lost_audits += into_file;
            } else {
                into_file += 1;
            }
        }
        Ok(())
    }

    /// Log generation `generation`'s configuration (TOML) into the current file, and keep it
    /// for the files still to come. A generation at or below one kept is a restarted daemon's:
    /// the ones kept from that generation on are dropped.
    pub fn write_config(
        &mut self,
        generation: u64,
        toml: &str,
        log_time_ns: u64,
    ) -> Result<(), LogError> {
        self.configs.retain(|g, _| *g < generation);
        self.configs.insert(generation, toml.to_string());
        while self.configs.len() > CONFIGS_KEPT {
            self.configs.pop_first();
        }
        if self.stopped.is_some() {
            return Ok(()); // written at the next file's start
        }
        self.write_config_message(generation, toml, log_time_ns)
    }

    fn write_config_message(
        &mut self,
        generation: u64,
        toml: &str,
        log_time_ns: u64,
    ) -> Result<(), LogError> {
        if self.current.is_none() {
            return Ok(()); // written when the first file opens
        }
        let data = serde_json::to_vec(&json!({ "generation": generation, "toml": toml }))
            .expect("a JSON value serialises");
        self.put(1, generation as u32, [log_time_ns; 2], &data)?;
        self.refused();
        Ok(())
    }

    /// Log one audit record (JSON) into the current file; kept for the next file while none
    /// is open or writing stopped (the oldest dropped past a bound, counted as lost).
    pub fn write_audit(&mut self, json: &str, log_time_ns: u64) -> Result<(), LogError> {
        if self.current.is_none() || self.stopped.is_some() {
            if self.audits.len() >= AUDITS_KEPT {
                self.audits.remove(0);
                self.stats.lost_audits += 1;
            }
            self.audits.push(json.to_string());
            return Ok(());
        }
        self.put(2, 0, [log_time_ns; 2], json.as_bytes())?;
        self.refused();
        Ok(())
    }

    /// One message on channel `which` (0 state, 1 configuration, 2 audit) of the open file.
    fn put(
        &mut self,
        which: usize,
        sequence: u32,
        [log_time, publish_time]: [u64; 2],
        data: &[u8],
    ) -> Result<(), LogError> {
        let (path, w, cids) = self.current.as_mut().expect("a file is open");
        let header = mcap::records::MessageHeader {
            channel_id: cids[which],
            sequence,
            log_time,
            publish_time,
        };
        w.write_to_known_channel(&header, data)
            .map_err(|err| LogError::Mcap {
                path: path.clone(),
                err,
            })?;
        self.bytes += data.len() as u64;
        Ok(())
    }

    /// What changed since the last call, once: writing stopped (and why), or resumed.
    pub fn take_notice(&mut self) -> Option<String> {
        self.notice.take()
    }

    /// Append one sample (`log_time_ns`: wall clock at receipt, ns since the epoch). A write
    /// the file system refuses is not an error: the sample counts as lost
    /// ([`LogStats::lost`]) until there is room again.
    pub fn write(&mut self, s: &CycleState, log_time_ns: u64) -> Result<(), LogError> {
        self.follow_experiment(s)?;
        self.write_sample(s, log_time_ns)?;
        // the experiment's last sample is in: its file is finished, the next one is not its
        if let Some((n, g)) = self.experiment {
            let e = &s.links[n].ident;
            let ended = IdentStatus::from_code(e.status).is_none_or(IdentStatus::ended);
            if e.generation != g || ended {
                // the experiment's own file (a refused, empty one is gone from `paths`)
                let own = self.current.as_ref().map(|(p, _, _)| p.clone());
                self.finish_file()?;
                if let Some(p) = own.filter(|p| self.paths.contains(p)) {
                    self.segments.push(p);
                }
                self.experiment = None;
            }
        }
        Ok(())
    }

    /// An identification experiment starting in `s` starts a file of its own, named
    /// `...-ident-l<link>-g<generation>.mcap` (`finctl ident` waits for it).
    fn follow_experiment(&mut self, s: &CycleState) -> Result<(), LogError> {
        if self.experiment.is_some() {
            return Ok(());
        }
        let running = s
            .links
            .iter()
            .position(|l| l.ident.status == IdentStatus::Running as u8);
        if let Some(n) = running {
            self.finish_file()?;
            self.experiment = Some((n, s.links[n].ident.generation));
        }
        Ok(())
    }

    /// Files finished since the last call that each hold one whole experiment.
    pub fn take_segments(&mut self) -> Vec<PathBuf> {
        std::mem::take(&mut self.segments)
    }

    fn write_sample(&mut self, s: &CycleState, log_time_ns: u64) -> Result<(), LogError> {
        if let Some(l) = self.last_cycle {
            if s.cycle <= l {
                self.stats.restarts += 1;
            } else {
                self.stats.gaps += s.cycle - l - 1;
            }
        }
        self.last_cycle = Some(s.cycle);
        if self.stopped.is_some() && !self.room_again() {
            self.stats.lost += 1;
            return Ok(());
        }
        let v = view::to_json(s);
        if self.current.is_none() || (self.rotate_bytes > 0 && self.bytes >= self.rotate_bytes) {
            self.finish_file()?;
            if self.stopped.is_some() {
                self.stats.lost += 1;
                return Ok(());
            }
            match self.open(log_time_ns) {
                Err(LogError::Io { err, .. }) if no_space(&err) => {
                    *self.failed.borrow_mut() = Some(err);
                    self.refused();
                    self.stats.lost += 1;
                    return Ok(());
                }
                r => r?,
            }
            // a write refused while the kept configurations and audits went in closed it
            if self.current.is_none() {
                self.stats.lost += 1;
                return Ok(());
            }
        }
        let data = serde_json::to_vec(&v).expect("a JSON value serialises");
        self.put(0, s.cycle as u32, [log_time_ns, s.t_wake_ns], &data)?;
        if self.refused() {
            self.stats.lost += 1;
        } else {
            self.stats.written += 1;
            self.file_written += 1;
        }
        Ok(())
    }

    /// The file system refused a write of the current file: stop writing there, leaving it
    /// readable up to its last complete chunk.
    fn refused(&mut self) -> bool {
        let Some(err) = self.failed.borrow_mut().take() else {
            return false;
        };
        let path = self.current.take().map(|(p, w, _)| {
            drop(w); // finishes into the void: what is on disk stays as it is
            p
        });
        // a file that got nothing onto the disk holds nothing to read: not left behind
        if let Some(p) = &path {
            if std::fs::metadata(p).is_ok_and(|m| m.len() < 8) && std::fs::remove_file(p).is_ok() {
                self.paths.retain(|q| q != p);
            }
            // the samples of the chunk that did not reach the disk were counted as written:
            // what the file holds is what is readable (read back once, on this rare path)
            let on_disk = read_checked(p).map_or(0, |r| r.samples.len() as u64);
            let unwritten = self.file_written.saturating_sub(on_disk);
            self.stats.written -= unwritten.min(self.stats.written);
            self.stats.lost += unwritten;
            self.file_written = 0;
        }
        self.stopped = Some(Instant::now());
        self.stats.stops += 1;
        let file = path.map_or_else(String::new, |p| format!(" {}", p.display()));
        self.notice = Some(format!(
            "writing{file} refused ({err}): stopped writing, the file readable up to its last \
             chunk; counting the samples lost until {} free in {}",
            human(RESUME_BYTES),
            self.dir.display()
        ));
        true
    }

    /// Stopped: is there room again (checked at most once a second)?
    fn room_again(&mut self) -> bool {
        let Some(since) = self.stopped else {
            return true;
        };
        if since.elapsed() < RETRY_EVERY {
            return false;
        }
        self.stopped = Some(Instant::now());
        let free = crate::files::free_bytes(&self.dir).unwrap_or(0);
        if free < RESUME_BYTES {
            return false;
        }
        self.stopped = None;
        self.notice = Some(format!(
            "{} free in {} again: logging resumes in a new file, {} samples lost so far",
            human(free),
            self.dir.display(),
            self.stats.lost
        ));
        true
    }

    /// Finish the current file (summary, index, footer). A refused write there stops writing
    /// as in [`McapLog::write`].
    pub fn finish_file(&mut self) -> Result<(), LogError> {
        if let Some((path, mut w, cid)) = self.current.take() {
            let r = w.finish();
            if self.failed.borrow().is_some() {
                self.current = Some((path, w, cid));
                self.refused();
                return Ok(());
            }
            r.map_err(|err| LogError::Mcap { path, err })?;
            self.stats.files += 1;
        }
        Ok(())
    }
}

/// The schemas and channels of a new file, in the order of [`McapLog`]'s channel ids: state,
/// configuration, audit.
fn add_channels(w: &mut Writer) -> Result<[u16; 3], mcap::McapError> {
    let schema = serde_json::to_vec(&state_schema()).expect("a JSON value serialises");
    let sid = w.add_schema("finforce.CycleState", "jsonschema", &schema)?;
    let mut meta = BTreeMap::new();
    meta.insert(
        "schema_version".into(),
        crate::ipc::SCHEMA_VERSION.to_string(),
    );
    let cid = w.add_channel(sid, TOPIC, "json", &meta)?;
    let config_schema = json!({
        "type": "object",
        "properties": { "generation": { "type": "integer" }, "toml": { "type": "string" } }
    });
    let csid = w.add_schema(
        "finforce.Config",
        "jsonschema",
        &serde_json::to_vec(&config_schema).expect("a JSON value serialises"),
    )?;
    let ccid = w.add_channel(csid, CONFIG_TOPIC, "json", &BTreeMap::new())?;
    let asid = w.add_schema(
        "finforce.AuditRecord",
        "jsonschema",
        b"{\"type\": \"object\"}",
    )?;
    let acid = w.add_channel(asid, AUDIT_TOPIC, "json", &BTreeMap::new())?;
    Ok([cid, ccid, acid])
}

fn no_space(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
    )
}

fn human(bytes: u64) -> String {
    format!("{:.1} MB", bytes as f64 / (1u64 << 20) as f64)
}

/// Every state message of an MCAP file, as JSON, in order (the readable part of a file
/// whose writer was killed, too).
pub fn read(path: &Path) -> Result<Vec<Value>, LogError> {
    Ok(read_checked(path)?.samples)
}

/// Every sound state message of an MCAP file, with chunk CRCs checked, and what is damaged:
/// reading stops at the first damaged chunk or the truncated end.
pub fn read_checked(path: &Path) -> Result<ReadReport, LogError> {
    let mut samples = vec![];
    let r = scan(path, |v| {
        samples.push(v);
        ControlFlow::Continue(())
    })?;
    Ok(ReadReport {
        samples,
        configs: r.configs,
        audits: r.audits,
        damage: r.damage,
    })
}

/// What [`scan`] found besides the samples it handed over.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanReport {
    /// How many sound state messages went to the caller.
    pub samples: usize,
    /// Every configuration message read, in order: (generation, TOML).
    pub configs: Vec<(u64, String)>,
    /// Every audit record read, in order.
    pub audits: Vec<Value>,
    /// As [`ReadReport::damage`]; also set when the file's summary counts more state
    /// messages than were read (a chunk cut out cleanly leaves no other trace).
    pub damage: Option<String>,
    /// Every topic of the file's channels.
    pub topics: Vec<String>,
}

/// [`read_checked`] one sample at a time: `each` gets every sound state message in order and
/// may stop the reading (`Break`). Memory is the file's bytes and one chunk, never every
/// sample as JSON.
pub fn scan(
    path: &Path,
    mut each: impl FnMut(Value) -> ControlFlow<()>,
) -> Result<ScanReport, LogError> {
    let bytes = read_mcap_bytes(path)?;
    // every chunk's CRC checked before any of its messages is read: a damaged chunk gives
    // nothing, never a flipped number that still parses; no record may claim more than
    // MAX_RECORD_BYTES, so a crafted length reserves nothing
    let opts = mcap::sans_io::LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(MAX_RECORD_BYTES);
    let mut reader = mcap::sans_io::LinearReader::new_with_options(opts);
    let mut rest: &[u8] = &bytes;
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut out = ScanReport {
        samples: 0,
        configs: vec![],
        audits: vec![],
        damage: None,
        topics: vec![],
    };
    let mut stated = None;
    while let Some(event) = reader.next_event() {
        let record = match event {
            Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
                continue;
            }
            Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => {
                mcap::parse_record(opcode, data)
            }
            Err(e) => Err(e),
        };
        if let Ok(mcap::records::Record::Statistics(st)) = &record {
            stated = Some(st.channel_message_counts.clone());
        }
        if take_record(record, &mut topics, &mut out, &mut each).is_break() {
            break;
        }
    }
    out.topics = topics.values().cloned().collect();
    if let (None, Some(counts)) = (&out.damage, stated) {
        out.damage = missing_samples(&topics, &counts, out.samples);
    }
    Ok(out)
}

/// The samples the file's summary counts on the state topic beyond the `read` ones, as damage.
fn missing_samples(
    topics: &BTreeMap<u16, String>,
    counts: &BTreeMap<u16, u64>,
    read: usize,
) -> Option<String> {
    let stated: u64 = topics
        .iter()
        .filter(|(_, t)| t.as_str() == TOPIC)
        .filter_map(|(id, _)| counts.get(id))
        .sum();
    (stated > read as u64).then(|| {
        format!(
            "its summary counts {stated} samples but {read} were read: {} missing (a part of \
             the file cut out)",
            stated - read as u64
        )
    })
}

/// The whole of file `path`, once it is a regular file that starts with the MCAP magic.
fn read_mcap_bytes(path: &Path) -> Result<Vec<u8>, LogError> {
    let io = |err| LogError::Io {
        path: path.into(),
        err,
    };
    let bytes = crate::files::read_regular(path, crate::files::MAX_LOG_BYTES).map_err(io)?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(LogError::NotMcap { path: path.into() });
    }
    Ok(bytes)
}

/// One record read: a channel's topic noted, a message handed to `each` or kept in `out`;
/// `Break` when `each` stops the reading or the record (or its message) is damaged.
fn take_record(
    record: Result<mcap::records::Record<'_>, mcap::McapError>,
    topics: &mut BTreeMap<u16, String>,
    out: &mut ScanReport,
    each: &mut impl FnMut(Value) -> ControlFlow<()>,
) -> ControlFlow<()> {
    match record {
        Ok(mcap::records::Record::Channel(c)) => {
            topics.insert(c.id, c.topic);
        }
        Ok(mcap::records::Record::Message { header, data }) => {
            let topic = topics.get(&header.channel_id).map(String::as_str);
            match take_message(topic, &data, out) {
                Ok(Some(v)) => {
                    out.samples += 1;
                    return each(v);
                }
                Ok(None) => {}
                Err(d) => {
                    out.damage = Some(d);
                    return ControlFlow::Break(());
                }
            }
        }
        Ok(_) => {}
        Err(e) => {
            out.damage = Some(format!("damaged after sample {}: {e}", out.samples));
            return ControlFlow::Break(());
        }
    }
    ControlFlow::Continue(())
}

/// A state message (returned) or a configuration message (into `out`); what is wrong with
/// it otherwise.
fn take_message(
    topic: Option<&str>,
    data: &[u8],
    out: &mut ScanReport,
) -> Result<Option<Value>, String> {
    match topic {
        Some(TOPIC) => serde_json::from_slice(data)
            .map(Some)
            .map_err(|e| format!("the sample after sample {} is not JSON ({e})", out.samples)),
        Some(CONFIG_TOPIC) => {
            let v: Value = serde_json::from_slice(data).unwrap_or(Value::Null);
            match (v["generation"].as_u64(), v["toml"].as_str()) {
                (Some(g), Some(t)) => {
                    out.configs.push((g, t.to_string()));
                    Ok(None)
                }
                _ => Err(format!(
                    "the configuration message after sample {} is not {{generation, toml}}",
                    out.samples
                )),
            }
        }
        Some(AUDIT_TOPIC) => match serde_json::from_slice::<Value>(data) {
            Ok(v) if v.is_object() => {
                out.audits.push(v);
                Ok(None)
            }
            _ => Err(format!(
                "the audit record after sample {} is not a JSON object",
                out.samples
            )),
        },
        _ => Ok(None),
    }
}

/// Flatten a JSON sample into `(column, value)` pairs: `links.2.force_n` and so on.
pub fn flatten(v: &Value, prefix: &str, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(x, &p, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                flatten(x, &format!("{prefix}.{i}"), out);
            }
        }
        Value::String(s) => out.push((prefix.into(), s.clone())),
        Value::Null => out.push((prefix.into(), String::new())),
        x => out.push((prefix.into(), x.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(cycle: u64) -> CycleState {
        let mut s = CycleState {
            cycle,
            t_wake_ns: cycle * 2_500_000,
            ..CycleState::default()
        };
        s.links[2].force_n = cycle as f64 * 0.25;
        s
    }

    #[test]
    fn every_sample_is_read_back_with_gaps_and_rotation() {
        let dir = std::env::temp_dir().join(format!("finlog-unit-{}", std::process::id()));
        let mut log = McapLog::new(&dir, 1).unwrap();
        for k in (0..6000).filter(|&k| k != 100) {
            log.write(&sample(k), k).unwrap();
        }
        log.finish_file().unwrap();
        assert_eq!(log.stats.gaps, 1);
        assert!(log.paths.len() >= 2, "rotated at 1 MB: {:?}", log.paths);
        let mut all = vec![];
        for p in &log.paths {
            all.extend(read(p).unwrap());
        }
        assert_eq!(all.len(), 5999);
        assert_eq!(all[200]["cycle"], 201);
        assert_eq!(all[200]["links"][2]["force_n"], 50.25);
        assert_eq!(all[0]["links"][0]["mode_name"], "off");
        // scan hands over the same samples one by one, and stops when told
        let mut cycles = vec![];
        let r = scan(&log.paths[0], |v| {
            cycles.push(v["cycle"].as_u64().unwrap());
            ControlFlow::Continue(())
        })
        .unwrap();
        let first = read(&log.paths[0]).unwrap();
        assert_eq!((r.samples, r.damage), (first.len(), None));
        assert!(cycles.iter().zip(&first).all(|(c, v)| v["cycle"] == *c));
        let mut n = 0;
        let r = scan(&log.paths[0], |_| {
            n += 1;
            if n == 3 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
        assert_eq!(r.unwrap().samples, 3);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_chunk_that_claims_a_terabyte_is_damage_not_an_allocation() {
        let dir = std::env::temp_dir().join(format!("finlog-huge-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut log = McapLog::new(&dir, 1).unwrap();
        for k in 0..50 {
            log.write(&sample(k), k).unwrap();
        }
        log.finish_file().unwrap();
        let path = log.paths[0].clone();
        let mut bytes = std::fs::read(&path).unwrap();
        // records after the magic: opcode, u64 length, content; the first chunk (0x06)
        // holds start, end, then its uncompressed size
        let mut at = mcap::MAGIC.len();
        while bytes[at] != 0x06 {
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap());
            at += 9 + len as usize;
        }
        let size = at + 9 + 16;
        bytes[size..size + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let r = scan(&path, |_| ControlFlow::Continue(())).unwrap();
        assert_eq!(r.samples, 0);
        assert!(r.damage.is_some(), "{r:?}");
        let e = scan(Path::new("/dev/zero"), |_| ControlFlow::Continue(()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a regular file"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_second_log_never_writes_over_the_first() {
        let dir = std::env::temp_dir().join(format!("finlog-twice-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut a = McapLog::new(&dir, 0).unwrap();
        a.write(&sample(1), 1).unwrap();
        a.finish_file().unwrap();
        // the same process in the same second: the same name, refused rather than truncated
        let mut b = McapLog::new(&dir, 0).unwrap();
        if b.stem == a.stem {
            assert!(b.write(&sample(2), 2).is_err());
        }
        assert_eq!(read(&a.paths[0]).unwrap().len(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_state_schema_is_the_shape_of_every_sample_and_has_no_null() {
        let schema = state_schema();
        assert_eq!(schema_of(&view::to_json(&sample(7))), schema);
        // the one field that may be null: a link's fault name, when it has none
        let text = schema.to_string();
        assert_eq!(text.matches("null").count(), 1, "{text}");
        let link = &schema["properties"]["links"]["items"]["properties"];
        assert_eq!(link["fault_name"]["type"], json!(["null", "string"]));
        assert_eq!(schema["properties"]["state_name"]["type"], "string");
    }

    #[test]
    fn the_schema_follows_the_sample() {
        let v = view::to_json(&sample(3));
        let s = schema_of(&v);
        assert_eq!(s["properties"]["cycle"]["type"], "integer");
        assert_eq!(
            s["properties"]["links"]["items"]["properties"]["force_n"]["type"],
            "number"
        );
    }
}
