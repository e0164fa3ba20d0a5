//! Reading the small text files a user names (configuration, plant description): only regular
//! files, and at most a bound, so that `/dev/zero`, a FIFO or a huge file is an error naming
//! it instead of an unbounded read or a blocked thread (a SIGHUP reload reads on the thread
//! that feeds the watchdog).

use std::io::{Error, ErrorKind, Read};
use std::path::Path;

/// The largest configuration or plant file read, bytes.
pub const MAX_TEXT_BYTES: u64 = 1 << 20;

/// The text of the regular file `path`, at most [`MAX_TEXT_BYTES`].
pub fn read_text(path: &Path) -> Result<String, Error> {
    // stat first: opening a FIFO for reading would block until a writer comes
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(Error::new(ErrorKind::InvalidInput, "not a regular file"));
    }
    if meta.len() > MAX_TEXT_BYTES {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("{} bytes: larger than {MAX_TEXT_BYTES}", meta.len()),
        ));
    }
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

#[cfg(test)]
mod tests {
    use super::*;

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
