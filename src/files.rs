//! Reading the small text files a user names (configuration, plant description): only regular
//! files, and at most a bound, so that `/dev/zero`, a FIFO or a huge file is an error naming
//! it instead of an unbounded read or a blocked thread (a SIGHUP reload reads on the thread
//! that feeds the watchdog). And the space left on a file system (finlog's disk-full check).

use std::io::{Error, ErrorKind, Read};
use std::os::unix::ffi::OsStrExt;
use std::path::Path;

/// Bytes an unprivileged user may still write on the file system holding `path`.
pub fn free_bytes(path: &Path) -> Result<u64, Error> {
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())
        .map_err(|_| Error::new(ErrorKind::InvalidInput, "a NUL byte in the path"))?;
    let mut st = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: `c` is a NUL-terminated path and `st` points to writable memory the size of a
    // `statvfs`, which the call fills when it returns 0.
    let rc = unsafe { libc::statvfs(c.as_ptr(), st.as_mut_ptr()) };
    if rc != 0 {
        return Err(Error::last_os_error());
    }
    // SAFETY: statvfs returned 0: it filled the struct.
    let st = unsafe { st.assume_init() };
    #[allow(clippy::useless_conversion)] // c_ulong is u64 here, not everywhere
    Ok(u64::from(st.f_bavail).saturating_mul(u64::from(st.f_frsize)))
}

/// The largest configuration or plant file read, bytes.
pub const MAX_TEXT_BYTES: u64 = 1 << 20;

/// The largest log (one MCAP file, one CSV export) read whole, bytes: finlog rotates its
/// files far below this.
pub const MAX_LOG_BYTES: u64 = 4 << 30;

/// The bytes of the regular file `path`, at most `max`: a FIFO, a device (`/dev/zero`) or a
/// directory is an error, never a blocked or unbounded read.
pub fn read_regular(path: &Path, max: u64) -> Result<Vec<u8>, Error> {
    check_regular(path, max)?;
    let mut bytes = vec![];
    std::fs::File::open(path)?
        .take(max + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("larger than {max} bytes"),
        ));
    }
    Ok(bytes)
}

/// `path` is a regular file of at most `max` bytes (stat first: opening a FIFO for reading
/// would block until a writer comes).
fn check_regular(path: &Path, max: u64) -> Result<(), Error> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(Error::new(ErrorKind::InvalidInput, "not a regular file"));
    }
    if meta.len() > max {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("{} bytes: larger than {max}", meta.len()),
        ));
    }
    Ok(())
}

/// The text of the regular file `path`, at most [`MAX_TEXT_BYTES`].
pub fn read_text(path: &Path) -> Result<String, Error> {
    check_regular(path, MAX_TEXT_BYTES)?;
    let mut text = String::new();
    std::fs::File::open(path)?
        .take(MAX_TEXT_BYTES + 1)
        .read_to_string(&mut text)?;
    if text.len() as u64 > MAX_TEXT_BYTES {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("larger than {MAX_TEXT_BYTES} bytes"),
        ));
    }
    Ok(text)
}

/// Check a program's output files before it writes any: each is a new file (none exists, so
/// nothing is overwritten) and no two flags name the same file. `outs` pairs each flag with
/// its path, if given; the error names the flag.
pub fn check_new_outputs(outs: &[(&str, Option<&Path>)]) -> Result<(), Error> {
    let mut seen: Vec<(&str, std::path::PathBuf)> = vec![];
    for (flag, path) in outs.iter().filter_map(|&(f, p)| Some((f, p?))) {
        if path.exists() || path.is_symlink() {
            return Err(Error::new(
                ErrorKind::AlreadyExists,
                format!(
                    "{flag} {}: exists; remove it or name another file (nothing is overwritten)",
                    path.display()
                ),
            ));
        }
        let key = where_it_goes(path);
        if let Some((other, _)) = seen.iter().find(|(_, k)| *k == key) {
            return Err(Error::new(
                ErrorKind::InvalidInput,
                format!(
                    "{flag} {}: the same file as {other}; name two files",
                    path.display()
                ),
            ));
        }
        seen.push((flag, key));
    }
    Ok(())
}

/// The output directory `path` of option `flag`, created when missing; a path that is there
/// and no directory is an error that says so (not "File exists").
pub fn out_dir(flag: &str, path: &Path) -> Result<(), Error> {
    let named = |e: Error| Error::new(e.kind(), format!("{flag} {}: {e}", path.display()));
    if path.exists() && !path.is_dir() {
        return Err(named(Error::new(
            ErrorKind::AlreadyExists,
            "a file, not a directory: name a directory (created when missing)",
        )));
    }
    std::fs::create_dir_all(path).map_err(named)
}

/// The file a new path would create: its directory resolved (links and `..`), then its name.
fn where_it_goes(path: &Path) -> std::path::PathBuf {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let dir = std::fs::canonicalize(dir)
        .or_else(|_| std::path::absolute(dir))
        .unwrap_or_else(|_| dir.to_path_buf());
    match path.file_name() {
        Some(n) => dir.join(n),
        None => dir,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_output_directory_that_is_a_file_is_said_so() {
        let f = std::env::temp_dir().join(format!("finforce-outdir-{}", std::process::id()));
        std::fs::write(&f, "x").unwrap();
        let e = out_dir("--out", &f).unwrap_err().to_string();
        assert!(
            e.starts_with("--out ") && e.contains("a file, not a directory"),
            "{e}"
        );
        std::fs::remove_file(&f).unwrap();
        out_dir("--out", &f.join("a/b")).unwrap();
        assert!(f.join("a/b").is_dir());
        std::fs::remove_dir_all(&f).unwrap();
    }

    #[test]
    fn outputs_are_new_files_and_two_flags_never_name_one() {
        let dir = std::env::temp_dir().join(format!("finforce-outs-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        let a = dir.join("a.csv");
        let same = dir.join("sub/../a.csv");
        let e = check_new_outputs(&[("--csv", Some(&a)), ("--plot", Some(&same))]).unwrap_err();
        assert!(e.to_string().contains("the same file as --csv"), "{e}");
        check_new_outputs(&[("--csv", Some(&a)), ("--plot", Some(&dir.join("a.png")))]).unwrap();
        std::fs::write(&a, "x").unwrap();
        let e = check_new_outputs(&[("--csv", Some(&a)), ("--plot", None)]).unwrap_err();
        assert!(e.to_string().starts_with("--csv ") && e.to_string().contains("exists"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn devices_directories_and_huge_files_are_refused() {
        assert!(read_text(Path::new("/dev/zero"))
            .unwrap_err()
            .to_string()
            .contains("not a regular file"));
        assert!(read_text(Path::new("/tmp")).is_err());
        let p = std::env::temp_dir().join(format!("finforce-huge-{}", std::process::id()));
        std::fs::write(&p, vec![b'#'; (MAX_TEXT_BYTES + 1) as usize]).unwrap();
        assert!(read_text(&p)
            .unwrap_err()
            .to_string()
            .contains("larger than"));
        std::fs::write(&p, "a = 1\n").unwrap();
        assert_eq!(read_text(&p).unwrap(), "a = 1\n");
        std::fs::remove_file(&p).unwrap();
    }
}
