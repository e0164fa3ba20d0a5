//! `finsim contact` and `finsim can --contact` as a user runs them: a contact found and
//! reported, a trace written once, and a clear error for every bad input (exit 2, never a
//! panic, nothing overwritten).

use std::path::PathBuf;
use std::process::Command;

const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/systemd/finforced.toml");

fn finsim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_finsim"))
        .args(args)
        .output()
        .expect("run finsim")
}

fn dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_push_on_the_fin_is_found_and_traced_once() {
    let d = dir("contact-cli-run");
    let csv = d.join("trace.csv");
    let c = csv.to_str().unwrap();
    let args = [
        "contact",
        "--config",
        EXAMPLE,
        "--contact",
        "pulse:link=4,force=300,at=2,for=0.5",
        "--duration",
        "3",
        "--csv",
        c,
        "--json",
    ];
    let o = finsim(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["findings"][0]["found_link"], 4, "{r}");
    assert!(
        r["findings"][0]["delay_cycles"].as_u64().unwrap() <= 4,
        "{r}"
    );
    assert_eq!(r["thresholds_n"][3], 45.0);
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 1 + 1200, "a header and every cycle");
    assert!(
        text.lines().any(|l| l.ends_with(",0,0,0,1")),
        "link 4 latched in the trace"
    );
    // a second run does not write over the trace
    let o = finsim(&args);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("--csv") && e.contains("exists"), "{e}");
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), text);
}

#[test]
fn bad_contact_input_is_named() {
    let d = dir("contact-cli-bad");
    let taken = d.join("taken.csv");
    std::fs::write(&taken, "keep").unwrap();
    let t = taken.to_str().unwrap();
    let reload_x = format!("{EXAMPLE}@x");
    fn run<'a>(extra: &[&'a str]) -> Vec<&'a str> {
        let mut a = vec!["contact", "--config", EXAMPLE, "--duration", "1"];
        a.extend_from_slice(extra);
        a
    }
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (run(&["--contact", "pulse:link=9,force=1"]), "link"),
        (run(&["--contact", "pulse:link=2"]), "force"),
        (run(&["--contact", "wall:link=2"]), "obstacle or pulse"),
        (
            run(&[
                "--contact",
                "obstacle:link=4,angle=0,lever=0.3,stiffness=20",
            ]),
            "angle_deg",
        ),
        (run(&["--estop-at", "-1"]), "--estop-at -1"),
        (run(&["--reset-at", "5"]), "--reset-at 5"),
        (run(&["--reload", "nowhere.toml"]), "FILE@S"),
        (run(&["--reload", "nowhere.toml@0.5"]), "nowhere.toml"),
        (run(&["--reload", &reload_x]), "'x' is not a time"),
        (run(&["--csv", t]), "exists"),
        (run(&["--plant", "nowhere"]), "nowhere"),
        (
            vec!["contact", "--config", EXAMPLE, "--duration", "0"],
            "--duration 0",
        ),
        (
            vec!["can", "--contact", "pulse:link=1,force=1,for=-1"],
            "duration_s",
        ),
        (vec!["can", "--contact-log", t], "exists"),
    ];
    for (a, want) in cases {
        let o = finsim(&a);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{a:?}: {e}");
        assert!(e.contains(want) && !e.contains("panicked"), "{a:?}: {e}");
    }
    assert_eq!(std::fs::read_to_string(&taken).unwrap(), "keep");
}
