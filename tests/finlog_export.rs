//! `finlog export` on bad input: a file that is not MCAP, a CSV target that
//! is the input or already exists, a flipped bit in a chunk, a truncated file. It never writes
//! over anything, exports what is sound, says what is damaged and where, and exits non-zero
//! when anything was lost. And finlog's receive flags: a bad one is an error naming it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use finforce::contract::CycleState;
use finforce::logger::mcap::McapLog;

const FINLOG: &str = env!("CARGO_BIN_EXE_finlog");

fn dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("export-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A finished log of `n` cycles in `d`, one file; its files.
fn log(d: &Path, n: u64) -> Vec<PathBuf> {
    let mut l = McapLog::new(&d.join("log"), 0).unwrap();
    for k in 0..n {
        let s = CycleState {
            cycle: k,
            ..CycleState::default()
        };
        l.write(&s, k).unwrap();
    }
    l.finish_file().unwrap();
    l.paths.clone()
}

fn export(file: &Path, csv: &Path) -> (Output, String) {
    let o = Command::new(FINLOG)
        .args([
            "export",
            file.to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!err.contains("panicked"), "{err}");
    (o, err)
}

#[test]
fn a_file_that_is_not_mcap_is_an_error_and_writes_nothing() {
    let d = dir("not-mcap");
    let f = d.join("notes.mcap");
    std::fs::write(&f, "just text\n").unwrap();
    let csv = d.join("out.csv");
    let (o, err) = export(&f, &csv);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("not an MCAP file"), "{err}");
    assert!(!csv.exists());
}

#[test]
fn it_never_writes_over_its_input_or_an_existing_file() {
    let d = dir("overwrite");
    let f = &log(&d, 100)[0];
    let before = std::fs::read(f).unwrap();
    let (o, err) = export(f, f);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("is the input file"), "{err}");
    assert_eq!(std::fs::read(f).unwrap(), before, "the log is intact");
    let csv = d.join("there.csv");
    std::fs::write(&csv, "keep me").unwrap();
    let (o, err) = export(f, &csv);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("exists"), "{err}");
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), "keep me");
}

/// Export `bytes` saved as `name.mcap` in `d`: it must exit 1 naming the damage; the number
/// of samples exported.
fn damaged(d: &Path, name: &str, bytes: &[u8]) -> usize {
    let file = d.join(format!("{name}.mcap"));
    std::fs::write(&file, bytes).unwrap();
    let csv = d.join(format!("{name}.csv"));
    let (o, err) = export(&file, &csv);
    assert_eq!(o.status.code(), Some(1), "{name}: {err}");
    assert!(err.contains("damaged after sample"), "{name}: {err}");
    std::fs::read_to_string(&csv)
        .unwrap()
        .lines()
        .count()
        .saturating_sub(1)
}

#[test]
fn a_flipped_bit_or_a_cut_file_is_reported_and_the_sound_part_exported() {
    let d = dir("damaged");
    let f = &log(&d, 4000)[0];
    let good = std::fs::read(f).unwrap();
    let sound = export(f, &d.join("sound.csv"));
    assert!(sound.0.status.success(), "{}", sound.1);
    let all = std::fs::read_to_string(d.join("sound.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert_eq!(all, 4000);
    // the columns are the record's: no shared-memory padding
    let header = std::fs::read_to_string(d.join("sound.csv")).unwrap();
    let header = header.lines().next().unwrap();
    assert!(
        header.starts_with("bus.") && !header.contains("_pad"),
        "{header}"
    );

    // one bit flipped in the middle of the middle chunk's compressed records (CRC mismatch)
    let summary = mcap::Summary::read(&good)
        .unwrap()
        .expect("a finished file");
    let chunks = &summary.chunk_indexes;
    assert!(chunks.len() > 1, "{} chunk(s)", chunks.len());
    let c = &chunks[chunks.len() / 2];
    let mut bad = good.clone();
    let mid = (c.chunk_start_offset + c.chunk_length / 2) as usize;
    bad[mid] ^= 0x10;
    let n = damaged(&d, "flipped", &bad);
    assert!(n < 4000, "{n} samples exported from a damaged file");
    // cut at two thirds: the chunks before the cut are exported
    let n = damaged(&d, "cut", &good[..good.len() * 2 / 3]);
    assert!(n > 0 && n < 4000, "{n}");
}

#[test]
fn a_chunk_cut_out_cleanly_is_counted_against_the_summary_and_reported() {
    let d = dir("chunk-out");
    let f = &log(&d, 4000)[0];
    let good = std::fs::read(f).unwrap();
    let summary = mcap::Summary::read(&good)
        .unwrap()
        .expect("a finished file");
    let c = &summary.chunk_indexes[summary.chunk_indexes.len() / 2];
    // the whole chunk record and the message index records after it, up to the next chunk
    let start = c.chunk_start_offset as usize;
    let end = start + (c.chunk_length + c.message_index_length) as usize;
    let mut cut = good[..start].to_vec();
    cut.extend_from_slice(&good[end..]);
    let file = d.join("chunk-out.mcap");
    std::fs::write(&file, &cut).unwrap();
    let csv = d.join("chunk-out.csv");
    let (o, err) = export(&file, &csv);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("its summary counts 4000 samples"), "{err}");
    assert!(err.contains("the cycle counter skips"), "{err}");
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count() - 1;
    assert!(rows > 0 && rows < 4000, "{rows}");
}

#[test]
fn a_file_of_other_topics_exports_nothing_and_says_what_it_holds() {
    let d = dir("other-topics");
    let file = d.join("other.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&file).unwrap(),
    ))
    .unwrap();
    let ch = w
        .add_channel(0, "/camera/notes", "json", &Default::default())
        .unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        },
        b"{}",
    )
    .unwrap();
    w.finish().unwrap();
    drop(w);
    let csv = d.join("other.csv");
    let (o, err) = export(&file, &csv);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("no state sample (/finforce/state)") && err.contains("/camera/notes"),
        "{err}"
    );
    assert!(!csv.exists());
}

/// finlog's receive flags: each bad one is an error naming it, before anything is created.
#[test]
fn bad_receive_flags_name_the_flag_and_create_nothing() {
    let d = dir("receive-flags");
    let out = d.join("logs");
    for (args, want) in [
        (
            vec!["--receive", "event", "--lead-us", "50"],
            "--lead-us is for --receive paced",
        ),
        (
            vec!["--receive", "poll", "--hold-us", "50"],
            "--hold-us is for --receive paced",
        ),
        (vec!["--poll-us", "100"], "--poll-us is for --receive poll"),
        (vec!["--receive", "sometimes"], "sometimes"),
        (vec!["--lead-us", "5"], "--lead-us"),
        (vec!["--hold-us", "5000"], "--hold-us"),
        (vec!["--receive", "poll", "--poll-us", "0"], "--poll-us"),
    ] {
        let o = Command::new(FINLOG)
            .args(["--out", out.to_str().unwrap()])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} was accepted");
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} created {}", out.display());
    }
}
