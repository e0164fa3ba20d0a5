//! The binaries' terminal: their arguments, standard output and standard error, none of which
//! may panic.
//!
//! `println!`, `eprintln!` and clap's own printing either panic when the stream cannot be
//! written (`2>/dev/full`, a closed pipe) or drop the text and exit 0. Here a program that
//! cannot say what it did still does it, and exits 2 so that a caller knows something was
//! not said: [`crate::outln!`] returns the write's error to the caller, [`crate::errln!`] and
//! the tracing writer note a failed write, and [`exit`] turns that note into exit 2. Command
//! lines are parsed with negative numbers taken as values, so `--duration -1` reaches the
//! option's own check (which names it) instead of clap's "unexpected argument '-1'".
//! Not for the real-time thread: these lock the process's standard streams.

use std::fmt;
use std::io::{self, Write};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set once a write to standard error failed.
static STDERR_LOST: AtomicBool = AtomicBool::new(false);

/// Write one line to standard error; a failed write is noted for [`exit`], never a panic.
pub fn err_line(args: fmt::Arguments<'_>) {
    if writeln!(io::stderr().lock(), "{args}").is_err() {
        STDERR_LOST.store(true, Ordering::Relaxed);
    }
}

/// Whether a message to standard error was lost.
pub fn stderr_lost() -> bool {
    STDERR_LOST.load(Ordering::Relaxed)
}

/// The exit code of a program whose work ended with `code`: 2 instead of success when a
/// message could not be written, so that what was not said is not taken for a clean run.
pub fn exit(code: u8) -> ExitCode {
    if code == 0 && stderr_lost() {
        ExitCode::from(2)
    } else {
        ExitCode::from(code)
    }
}

/// An error and its causes as one line, `outer: cause: root`, each cause once: a cause whose
/// text its wrapper already quotes is not repeated.
pub fn message(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let text = c.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        cur = c.source();
    }
    out
}

/// Standard error for tracing: a failed write is noted, not reported through `eprintln!`.
pub struct Stderr;

impl Write for Stderr {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if io::stderr().lock().write_all(buf).is_err() {
            STDERR_LOST.store(true, Ordering::Relaxed);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Start tracing on standard error (`RUST_LOG`, default `info`), without time stamps (the
/// journal adds its own) and, for the daemon, without colour codes.
pub fn init_tracing(ansi: bool) {
    tracing_subscriber::fmt()
        .with_writer(|| Stderr)
        .log_internal_errors(false)
        .with_ansi(ansi)
        .with_target(false)
        .without_time()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
}

/// Parse the command line into `C`; on `--help`, `--version` or an error, what clap prints
/// and the code to exit with (2 when the text could not be written).
pub fn parse<C: clap::Parser>() -> Result<C, ExitCode> {
    parse_from::<C, _, _>(std::env::args_os())
}

/// [`parse`] from the given arguments (the program's name first).
pub fn parse_from<C, I, T>(args: I) -> Result<C, ExitCode>
where
    C: clap::Parser,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    negatives_are_values(C::command())
        .try_get_matches_from(args)
        .and_then(|m| C::from_arg_matches(&m))
        .map_err(|e| {
            let code = u8::try_from(e.exit_code()).unwrap_or(2);
            if e.print().is_err() {
                ExitCode::from(2)
            } else {
                ExitCode::from(code)
            }
        })
}

/// Every option that takes a value, in every subcommand, accepts a negative number as one.
fn negatives_are_values(cmd: clap::Command) -> clap::Command {
    cmd.mut_args(|a| {
        if a.get_action().takes_values() {
            a.allow_negative_numbers(true)
        } else {
            a
        }
    })
    .mut_subcommands(negatives_are_values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Parser, Debug)]
    struct Cli {
        #[arg(long)]
        duration: Option<f64>,
        #[command(subcommand)]
        cmd: Option<Sub>,
    }

    #[derive(clap::Subcommand, Debug)]
    enum Sub {
        Run {
            #[arg(long)]
            rate: f64,
        },
    }

    #[derive(Debug, thiserror::Error)]
    enum Outer {
        #[error("scenario: {0}")]
        Quotes(#[from] std::io::Error),
    }

    #[test]
    fn a_cause_its_wrapper_quotes_is_said_once_and_others_are_appended() {
        let e = Outer::from(std::io::Error::other("settle_s = 5: must be in [0, 0.99]"));
        assert_eq!(message(&e), "scenario: settle_s = 5: must be in [0, 0.99]");
        let io = std::io::Error::other("disk full");
        let wrapped = std::io::Error::other(Wrap(io));
        assert_eq!(message(&wrapped), "writing: disk full");
    }

    #[derive(Debug)]
    struct Wrap(std::io::Error);
    impl fmt::Display for Wrap {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("writing")
        }
    }
    impl std::error::Error for Wrap {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn a_negative_number_is_a_value_of_its_option_in_every_subcommand() {
        let c: Cli = parse_from(["t", "--duration", "-1", "run", "--rate", "-2.5"]).unwrap();
        assert_eq!(c.duration, Some(-1.0));
        assert!(matches!(c.cmd, Some(Sub::Run { rate }) if rate == -2.5));
    }

    #[test]
    fn an_unknown_flag_is_still_an_error_with_clap_s_code() {
        assert_eq!(
            parse_from::<Cli, _, _>(["t", "--bogus"]).unwrap_err(),
            ExitCode::from(2)
        );
    }
}
