//! finlog when the disk fills, on a 4 MB tmpfs filled up but for a few
//! hundred kB, under a running lock-step pair: finlog says once that writing stopped, every
//! finished file reads back sound and the stopped one up to its last chunk, the samples
//! received meanwhile are counted as lost, and once the filler is removed logging resumes in a
//! new file that reads back sound. The daemon is unaffected. Every wait is for a line.

use std::path::{Path, PathBuf};
use std::process::Command;

use finforce::logger::mcap::read_checked;

use super::daemon::{finlog, lockstep_pair, log_files};
use super::vcan;

/// Unmounts the tmpfs when the test ends, passed or not.
struct Mounted(PathBuf);

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

fn mount_tmpfs(dir: &Path, size: &str) -> Option<Mounted> {
    std::fs::create_dir_all(dir).unwrap();
    let ok = Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(dir)
        .status()
        .is_ok_and(|s| s.success());
    ok.then(|| Mounted(dir.into()))
}

#[test]
fn finlog_on_a_full_disk_stops_cleanly_counts_what_it_lost_and_resumes() {
    let Some(_bus) = vcan() else { return };
    let required = std::env::var("FINFORCE_VCAN").as_deref() == Ok("require");
    let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("full-disk");
    let Some(_mounted) = mount_tmpfs(&root, "4m") else {
        assert!(
            !required,
            "FINFORCE_VCAN=require but mounting a tmpfs failed"
        );
        eprintln!("cannot mount a tmpfs here: not checked");
        return;
    };
    // leave about 600 kB: two or three compressed chunks
    let free = finforce::files::free_bytes(&root).unwrap();
    let filler = root.join("filler");
    std::fs::write(&filler, vec![0u8; (free - 600 * 1024) as usize]).unwrap();

    let (emu, d, _cfg) = lockstep_pair("still-disk.toml");
    let (dir, log) = finlog("full-disk/logs", &["--rotate-mb", "1"]);
    let stopped = log.expect_line("stopped writing");
    assert!(stopped.contains("refused"), "{stopped}");
    // what is on the disk reads back: finished files whole, the stopped one up to a chunk
    let files = log_files(&dir);
    assert!(!files.is_empty());
    let (last, finished) = files.split_last().unwrap();
    let mut on_disk = 0;
    for f in finished {
        let r = read_checked(f).unwrap();
        assert_eq!(r.damage, None, "{}", f.display());
        assert!(!r.samples.is_empty(), "{}", f.display());
        on_disk += r.samples.len();
    }
    // the stopped file opens as MCAP and gives its complete chunks (none when the disk filled
    // during its first)
    let r = read_checked(last).unwrap_or_else(|e| panic!("{}: {e}", last.display()));
    on_disk += r.samples.len();
    assert!(on_disk > 0);

    std::fs::remove_file(&filler).unwrap();
    let resumed = log.expect_line("logging resumes");
    assert!(resumed.contains("samples lost so far"), "{resumed}");
    // once the new file has a chunk on the disk, stop everything
    let end = std::time::Instant::now() + super::WAIT;
    while !log_files(&dir)
        .iter()
        .any(|f| !files.contains(f) && std::fs::metadata(f).is_ok_and(|m| m.len() > 64 * 1024))
    {
        assert!(
            std::time::Instant::now() < end,
            "nothing written after resuming"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    log.signal(libc::SIGTERM);
    let summary = log.expect_line("finlog: stopped");
    log.wait_success();
    d.signal(libc::SIGTERM);
    let daemon_end = d.expect_line("stopped after");
    d.wait_success();
    emu.stop();
    eprintln!("{stopped}\n{resumed}\n{summary}");
    assert!(summary.contains("(1 stop(s))"), "{summary}");
    assert!(!summary.contains(" 0 lost to refused writes"), "{summary}");
    assert!(daemon_end.contains(" 0 overruns"), "{daemon_end}");
    // the file after the stop is whole
    for f in log_files(&dir).iter().filter(|f| !files.contains(f)) {
        let r = read_checked(f).unwrap();
        assert_eq!(r.damage, None, "{}", f.display());
        assert!(!r.samples.is_empty(), "{}", f.display());
    }
    // what finlog says it wrote is what the files hold: the chunk the refused write cut off
    // counts as lost, not written
    let readable: usize = log_files(&dir)
        .iter()
        .map(|f| read_checked(f).map_or(0, |r| r.samples.len()))
        .sum();
    let said: usize = summary
        .split("stopped: ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no sample count in {summary:?}"));
    assert_eq!(said, readable, "{summary}");
}
