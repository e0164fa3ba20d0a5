//! Every program with a standard stream that cannot be written (`2>/dev/full`,
//! `>/dev/full`): it does what it was asked, never panics (exit 101), and exits 2 so that a
//! caller knows that something it should have said was lost.

use std::process::{Command, Stdio};

const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/systemd/finforced.toml");

fn full() -> Stdio {
    Stdio::from(std::fs::File::create("/dev/full").unwrap())
}

/// Run `exe args` with stderr (or stdout) on /dev/full: its exit code and the other stream.
fn run(exe: &str, args: &[&str], full_stderr: bool) -> (Option<i32>, String) {
    let mut c = Command::new(exe);
    c.args(args);
    let o = if full_stderr {
        c.stderr(full()).output()
    } else {
        c.stdout(full()).output()
    }
    .unwrap();
    let other = if full_stderr { &o.stdout } else { &o.stderr };
    (o.status.code(), String::from_utf8_lossy(other).into_owned())
}

#[test]
fn a_message_that_cannot_be_written_is_exit_2_never_a_panic() {
    let finsim = env!("CARGO_BIN_EXE_finsim");
    let finctl = env!("CARGO_BIN_EXE_finctl");
    let finlog = env!("CARGO_BIN_EXE_finlog");
    let finforced = env!("CARGO_BIN_EXE_finforced");
    for (exe, args) in [
        (finsim, vec!["run", "--duration", "1"]),
        (finsim, vec!["run", "--bogus"]),
        (finsim, vec!["plant", "nope"]),
        (finctl, vec!["status"]),
        (
            finctl,
            vec![
                "sweep",
                "--link",
                "3",
                "--ks",
                "1",
                "--freq",
                "1",
                "--timeout",
                "inf",
            ],
        ),
        (
            finlog,
            vec!["export", "/nonexistent.mcap", "--csv", "/tmp/x.csv"],
        ),
        (
            finforced,
            vec!["--config", "/nonexistent.toml", "--check-config"],
        ),
    ] {
        let (code, out) = run(exe, &args, true);
        assert_eq!(code, Some(2), "{exe} {args:?}: {out}");
    }
}

#[test]
fn output_that_cannot_be_written_is_exit_2_and_says_so() {
    let finforced = env!("CARGO_BIN_EXE_finforced");
    for (exe, args) in [
        (finforced, vec!["--config", EXAMPLE, "--check-config"]),
        (finforced, vec!["--reference"]),
        (env!("CARGO_BIN_EXE_finsim"), vec!["--help"]),
        (env!("CARGO_BIN_EXE_finsim"), vec!["plant", "vcuuv"]),
        (env!("CARGO_BIN_EXE_finctl"), vec!["--version"]),
        (env!("CARGO_BIN_EXE_finlog"), vec!["--help"]),
    ] {
        let (code, err) = run(exe, &args, false);
        assert_eq!(code, Some(2), "{exe} {args:?}: {err}");
        assert!(!err.contains("panicked"), "{exe} {args:?}: {err}");
    }
    let (_, err) = run(finforced, &["--config", EXAMPLE, "--check-config"], false);
    assert!(err.contains("No space left on device"), "{err}");
}

#[test]
fn a_negative_number_reaches_the_option_s_own_check_which_names_it() {
    for (exe, args, named) in [
        (
            env!("CARGO_BIN_EXE_finsim"),
            vec!["run", "--duration", "-1"],
            "duration",
        ),
        (
            env!("CARGO_BIN_EXE_finctl"),
            vec!["status", "--timeout", "-1"],
            "--timeout",
        ),
        (
            env!("CARGO_BIN_EXE_finforced"),
            vec!["--logger-wait-s", "-1"],
            "logger-wait",
        ),
    ] {
        let o = Command::new(exe).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(named), "{args:?} does not name {named}: {err}");
        assert!(!err.contains("unexpected argument"), "{args:?}: {err}");
    }
}
