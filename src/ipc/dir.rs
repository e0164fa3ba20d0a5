//! Where iceoryx2 keeps the metadata of finforce's nodes and services (its "root path"), and
//! the explicit configuration every finforce node is created with ([`config`]): never a
//! `config/iceoryx2.toml` found in the working directory or the user's home, never iceoryx2's
//! predictable default `/tmp/iceoryx2/`.
//!
//! The directory, the first that applies:
//! 1. `FINFORCE_IPC_DIR`, when set (an absolute path; made 0700 if missing);
//! 2. [`RUNTIME_DIR`], `/run/finforce`, when it exists: the units' `RuntimeDirectory`
//!    (0750, user and group finforce), made by systemd before any finforce process starts;
//! 3. `$XDG_RUNTIME_DIR/finforce` (a developer's session; made 0700);
//! 4. `/tmp/finforce-UID` (made 0700, and used only while it is this user's and private).
//!
//! A directory that is a symbolic link, or that anyone may write to, is refused, naming it.
//! Resolved once per process.

use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use iceoryx2::config::Config;
use iceoryx2::prelude::{Path as IoxPath, SemanticString};

use super::IpcError;

/// The units' runtime directory.
pub const RUNTIME_DIR: &str = "/run/finforce";
/// The variable that names another directory.
pub const DIR_ENV: &str = "FINFORCE_IPC_DIR";

/// The directory of this process's nodes and services.
pub fn dir() -> Result<&'static Path, IpcError> {
    static DIR: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match DIR.get_or_init(choose) {
        Ok(p) => Ok(p),
        Err(why) => Err(IpcError::Directory { why: why.clone() }),
    }
}

/// iceoryx2's configuration with [`dir`] as its root.
pub fn config() -> Result<Config, IpcError> {
    let dir = dir()?;
    let mut text = dir.as_os_str().as_encoded_bytes().to_vec();
    if !text.ends_with(b"/") {
        text.push(b'/');
    }
    let root = IoxPath::new(&text).map_err(|e| IpcError::Directory {
        why: format!("{}: not a path iceoryx2 takes ({e:?})", dir.display()),
    })?;
    let mut c = Config::default();
    c.global.set_root_path(&root);
    Ok(c)
}

fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

fn choose() -> Result<PathBuf, String> {
    let me = euid();
    if let Some(d) = std::env::var_os(DIR_ENV).filter(|d| !d.is_empty()) {
        let d = PathBuf::from(d);
        if !d.is_absolute() {
            return Err(format!("{DIR_ENV}={}: not an absolute path", d.display()));
        }
        return made(&d, me, false).map(|()| d);
    }
    let run = Path::new(RUNTIME_DIR);
    if std::fs::symlink_metadata(run).is_ok() {
        return checked(run, me, false).map(|()| run.to_path_buf());
    }
    if let Some(x) = std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        let d = PathBuf::from(x).join("finforce");
        if d.parent().is_some_and(Path::is_dir) {
            return made(&d, me, true).map(|()| d);
        }
    }
    let d = PathBuf::from(format!("/tmp/finforce-{me}"));
    made(&d, me, true).map(|()| d)
}

/// `d` made (0700) when missing, then [`checked`].
fn made(d: &Path, me: u32, private: bool) -> Result<(), String> {
    if std::fs::symlink_metadata(d).is_err() {
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(d)
            .map_err(|e| format!("{}: cannot make it: {e}", d.display()))?;
    }
    checked(d, me, private)
}

/// `d` is a directory (not a link) that nobody but its owner may write to; when `private`,
/// one of this user's that nobody else may use at all.
fn checked(d: &Path, me: u32, private: bool) -> Result<(), String> {
    let shown = d.display();
    let m = std::fs::symlink_metadata(d).map_err(|e| format!("{shown}: {e}"))?;
    if m.file_type().is_symlink() {
        return Err(format!(
            "{shown} is a symbolic link: iceoryx2's directory must be a directory of its own"
        ));
    }
    if !m.is_dir() {
        return Err(format!("{shown} is not a directory"));
    }
    let mode = m.mode() & 0o7777;
    if mode & 0o022 != 0 {
        return Err(format!(
            "{shown} has mode {mode:04o}: others than its owner may write there; chmod \
             go-w {shown}, or set {DIR_ENV} to a directory of the service user's"
        ));
    }
    if private && (m.uid() != me || mode & 0o077 != 0) {
        return Err(format!(
            "{shown} belongs to uid {} with mode {mode:04o}, not to this user (uid {me}) \
             alone: remove it, or set {DIR_ENV}",
            m.uid()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_directory_is_refused_when_others_may_write_to_it_or_it_is_a_link() {
        let base = std::env::temp_dir().join(format!("finforce-dir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let d = base.join("a/b");
        let me = euid();
        made(&d, me, true).unwrap();
        assert_eq!(std::fs::metadata(&d).unwrap().mode() & 0o777, 0o700);
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = checked(&d, me, false).unwrap_err();
        assert!(e.contains("mode 0777") && e.contains("chmod go-w"), "{e}");
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o750)).unwrap();
        assert_eq!(checked(&d, me, false), Ok(()));
        let e = checked(&d, me, true).unwrap_err();
        assert!(e.contains("not to this user"), "{e}");
        let e = checked(&d, me + 1, false);
        assert_eq!(e, Ok(()), "a shared directory may be another user's");
        let link = base.join("link");
        std::os::unix::fs::symlink(&d, &link).unwrap();
        assert!(checked(&link, me, false)
            .unwrap_err()
            .contains("symbolic link"));
        let file = base.join("file");
        std::fs::write(&file, "").unwrap();
        assert!(checked(&file, me, false)
            .unwrap_err()
            .contains("not a directory"));
        std::fs::remove_dir_all(&base).unwrap();
    }
}
