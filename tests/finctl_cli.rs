//! `finctl` under bad input, as a careless user types it: every duration and size flag is
//! checked before anything is sent, with a clean exit 2 naming the flag, never a panic.

use std::process::Command;

/// `finctl ARGS`, its output.
fn finctl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_finctl"))
        .args(args)
        .output()
        .unwrap()
}

fn sweep(timeout: &str) -> Vec<&str> {
    vec![
        "sweep",
        "--link",
        "3",
        "--ks",
        "1000",
        "--freq",
        "1",
        "--timeout",
        timeout,
    ]
}

#[test]
fn bad_durations_and_names_are_refused_before_anything_is_sent() {
    for (args, flag) in [
        (vec!["estop", "--timeout=-1"], "--timeout"),
        (vec!["estop", "--confirm-ms", "5"], "--confirm-ms"),
        (vec!["estop", "--confirm-ms", "NaN"], "--confirm-ms"),
        (vec!["status", "--timeout", "nan"], "--timeout"),
        (vec!["reset", "--timeout", "inf"], "--timeout"),
        (
            vec!["set", "--link", "1", "--ks", "1", "--timeout", "0"],
            "--timeout",
        ),
        (
            vec!["swim", "--freq", "1", "--timeout", "1e99"],
            "--timeout",
        ),
        (vec!["hz", "--seconds=-2"], "--seconds"),
        (sweep("inf"), "--timeout"),
        (sweep("1e19"), "--timeout"),
        (sweep("1e300"), "--timeout"),
        (sweep("-1"), "--timeout"),
        (sweep("nan"), "--timeout"),
        (
            vec!["ident", "--link", "3", "--timeout", "inf"],
            "--timeout",
        ),
        (vec!["attach", "--window", "1e9"], "--window"),
        (vec!["attach", "--interval", "inf"], "--interval"),
        (vec!["attach", "--duration=-3"], "--duration"),
        (
            vec!["set", "--link", "1", "--controller", "pid"],
            "--controller",
        ),
        (vec!["set", "--link", "1", "--mode", "fly"], "--mode"),
        (vec!["set", "--link", "1", "--x0", "wave"], "own, swim"),
    ] {
        let o = finctl(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(flag), "{args:?} does not name {flag}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn a_remote_host_that_never_answers_is_given_up_on_at_the_command_s_timeout() {
    // a TCP listener that accepts and never speaks zenoh: the handshake never completes
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let endpoint = format!("tcp/{}", l.local_addr().unwrap());
    std::thread::spawn(move || {
        let held: Vec<_> = l.incoming().collect();
        drop(held);
    });
    for args in [
        vec![
            "--remote",
            &endpoint,
            "--vehicle",
            "tuna",
            "status",
            "--timeout",
            "1",
        ],
        vec!["--remote", &endpoint, "list", "--timeout", "1"],
    ] {
        let t = std::time::Instant::now();
        let o = finctl(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("within 1.0 s"), "{args:?}: {err}");
        assert!(!err.contains(".rs:"), "a source location in {err}");
        // zenoh's own open timeout is 10 s: the command's 1 s bounds it instead
        assert!(
            t.elapsed().as_secs_f64() < 9.0,
            "{args:?}: {:?}",
            t.elapsed()
        );
    }
}

#[test]
fn a_password_with_spaces_around_it_is_named_before_any_connection() {
    let o = Command::new(env!("CARGO_BIN_EXE_finctl"))
        .args([
            "--remote",
            "tcp/127.0.0.1:9",
            "--vehicle",
            "tuna",
            "--user",
            "op",
            "status",
        ])
        .env("FINCTL_PASSWORD", "op-secret  ")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("the password (FINCTL_PASSWORD) starts or ends with spaces"),
        "{err}"
    );
}
