//! `finsim` as a user runs it: JSON output, files, and clear errors for bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/systemd/finforced.toml");

fn finsim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_finsim"))
        .args(args)
        .output()
        .expect("run finsim")
}

/// `finsim ARGS` must succeed; its standard output as JSON.
fn json(args: &[&str]) -> serde_json::Value {
    let out = finsim(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn json_has_the_documented_fields() {
    let dir = std::env::temp_dir().join(format!("finsim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (csv, png) = (dir.join("r.csv"), dir.join("r.png"));
    let v = json(&[
        "run",
        "--scenario",
        "spring-1.0hz",
        "--duration",
        "3",
        "--settle",
        "1",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ]);
    for k in [
        "rms_error_pct",
        "max_error_pct",
        "max_abs_error_pa",
        "peak_pressure_pa",
        "peak_force_n",
        "u_max",
        "u_max_step",
        "saturation_fraction",
        "stable",
        "realtime_factor",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["settings"]["duration_s"], 3.0);
    assert_eq!(v["settings"]["plant"], "vcuuv");
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count();
    assert_eq!(rows, 1 + 1200);
    let png = std::fs::read(&png).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn flags_override_and_plant_files_load() {
    let dir = std::env::temp_dir().join(format!("finsim-plant-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let toml = finsim(&["plant", "vcuuv"]);
    assert!(toml.status.success());
    let file = dir.join("p.toml");
    std::fs::write(&file, &toml.stdout).unwrap();
    let v = json(&[
        "run",
        "--scenario",
        "spring-0.5hz",
        "--plant",
        file.to_str().unwrap(),
        "--controller",
        "slide3",
        "--ks",
        "15000",
        "--neighbor",
        "2:8:0.5",
        "--param-error",
        "be=-0.3,kt=0.2",
        "--duration",
        "2",
        "--settle",
        "0.5",
        "--rate",
        "500",
        "--seed",
        "9",
        "--json",
    ]);
    let s = &v["settings"];
    assert_eq!(s["controller"], "slide3");
    assert_eq!(s["ks_n_per_m"], 15000.0);
    assert_eq!(s["neighbor"]["link"], 2);
    assert_eq!(s["param_error"]["be"], -0.3);
    assert_eq!(s["rate_hz"], 500.0);
    // link 3's force limit, 450 N, here for link 3 and at another link's own scale by default
    assert_eq!(s["limits"]["force_limit_n"], 450.0);
    for (args, limit) in [
        (vec!["--link", "1"], 2025.0),
        (vec!["--link", "4"], 202.5),
        (vec!["--link", "1", "--force-limit", "700"], 700.0),
    ] {
        let mut all = vec!["run", "--duration", "0.2", "--settle", "0", "--json"];
        all.extend(args.iter().copied());
        let l = json(&all)["settings"]["limits"]["force_limit_n"]
            .as_f64()
            .unwrap();
        assert!((l - limit).abs() < 1e-6, "{args:?}: {l}");
    }
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    for (args, needle) in [
        (vec!["run", "--scenario", "nope"], "unknown scenario 'nope'"),
        (
            vec!["run", "--controller", "pid"],
            "unknown --controller 'pid'",
        ),
        (vec!["run", "--neighbor", "2:8"], "LINK:AMP_DEG:FREQ_HZ"),
        (vec!["run", "--param-error", "zz=1"], "unknown key 'zz'"),
        (vec!["run", "--param-error", "be=x"], "not a number"),
        // flags that would change nothing in this run are refused, naming why
        (
            vec!["run", "--arc-without", "preview"],
            "--arc-without: arc's pieces; --controller linear has none",
        ),
        (
            vec!["run", "--coupling", "on", "--controller", "slide3"],
            "--coupling: the coupling feedforward feeds arc's observer",
        ),
        (
            vec!["run", "--param-error", "be=0.1"],
            "--param-error be: --controller linear uses no model of the oil",
        ),
        (
            vec![
                "run",
                "--controller",
                "arc",
                "--param-error",
                "be=0.1,kt=0,be=0.2",
            ],
            "key 'be' given twice",
        ),
        (
            vec![
                "run",
                "--scenario",
                "thesis-slide2",
                "--neighbor",
                "2:8:0.5",
            ],
            "--neighbor: plant thesis-matlab drives each piston alone",
        ),
        (
            vec!["run", "--duration=-1"],
            "--duration -1: must be in (0, 3600]",
        ),
        (vec!["run", "--duration", "-1"], "--duration -1"),
        (vec!["run", "--settle", "nan"], "--settle NaN"),
        (
            vec!["run", "--duration", "1"],
            "settle_s = 5: must be in [0, 0.99]",
        ),
        (
            vec!["run", "--x0-amp-mm", "100"],
            "--x0-amp-mm 100: must be in [0, 50] mm",
        ),
        // every period is kept: a run too big for memory is refused with the longest one
        (
            vec!["run", "--duration", "3600", "--rate", "20000"],
            "--duration 3600: must be at most 215 s",
        ),
        (vec!["run", "--neighbor", "3:8:1"], "neighbor.link"),
        (
            vec!["run", "--plant", "/nonexistent.toml"],
            "cannot read plant file",
        ),
        (vec!["run", "--plant", "vcuuvx"], "unknown plant"),
        (
            vec!["run", "--coupling", "maybe"],
            "unknown --coupling 'maybe'",
        ),
        (vec!["run", "--link", "5"], "--link 5: must be in [1, 4]"),
        // a device or a FIFO is never read (an unbounded or a blocked read)
        (
            vec!["fit", "/dev/zero", "--link", "3"],
            "/dev/zero: not a regular file",
        ),
        (vec!["replay", "/dev/zero"], "/dev/zero: not a regular file"),
        // a file that cannot be read is named as such, not as an unknown source
        (
            vec!["run", "--estimates", "/nonexistent.toml"],
            "--estimates: /nonexistent.toml: No such file",
        ),
        (
            vec!["run", "--estimates", "/tmp"],
            "--estimates: /tmp: not a regular file",
        ),
        (
            vec!["run", "--estimates", "nomnal"],
            "unknown --estimates 'nomnal'",
        ),
        // a plot into a missing directory: the path and the reason, no backend debug text
        (
            vec![
                "run",
                "--duration",
                "1",
                "--settle",
                "0.5",
                "--plot",
                "/nonexistent-dir/x.png",
            ],
            "/nonexistent-dir/x.png: No such file or directory",
        ),
        (
            vec!["sweep", "--ks", "1000", "--freq", "1", "--out", "/dev/null"],
            "--out /dev/null: a file, not a directory",
        ),
        // two outputs naming one file: refused before either is written
        (
            vec![
                "run",
                "--duration",
                "1",
                "--settle",
                "0.5",
                "--csv",
                "/nonexistent-dir/x.csv",
                "--plot",
                "/nonexistent-dir/./x.csv",
            ],
            "--plot /nonexistent-dir/./x.csv: the same file as --csv",
        ),
        (
            vec!["replay", "--csv", "x.csv", "--plot", "./x.csv", "/dev/null"],
            "the same file as --plot",
        ),
        (vec!["run", "--force-limit", "0"], "--force-limit 0"),
        (vec!["run", "--force-limit=-450"], "--force-limit -450"),
        (vec!["run", "--force", "sine:100"], "SHAPE:AMP_N:FREQ_HZ"),
        (vec!["run", "--force", "saw:100:1"], "--force shape 'saw'"),
        (vec!["run", "--force", "sine:x:1"], "--force amplitude 'x'"),
        (vec!["run", "--force", "sine:100:0"], "force.force_freq_hz"),
        (vec!["run", "--force", "sine:100:30"], "force.force_freq_hz"),
        (
            vec!["config", "--config", "/nonexistent.toml"],
            "/nonexistent.toml",
        ),
        (
            vec!["tail", "--mode", "force", "--out", "/tmp/x.toml"],
            "--mode force",
        ),
        (
            vec!["tail", "--freq", "0", "--out", "/tmp/x.toml"],
            "--freq 0",
        ),
        (
            vec![
                "sweep", "--tail", "--ks", "1000", "--freq", "1", "--out", "/tmp/x",
            ],
            "--ks",
        ),
        (
            vec![
                "sweep", "--tail", "--link", "2", "--freq", "1", "--out", "/tmp/x",
            ],
            "--link",
        ),
        (
            vec![
                "sweep", "--factor", "1", "--ks", "1000", "--freq", "1", "--out", "/tmp/x",
            ],
            "--tail",
        ),
        (
            vec![
                "sweep", "--tail", "--factor", "0", "--freq", "1", "--out", "/tmp/x",
            ],
            "--factor 0",
        ),
        (
            vec!["tail", "--factor", "nan", "--out", "/tmp/x.toml"],
            "--factor NaN",
        ),
        // springs resonant at 1 Hz swing the aft links past the soft limit: refused, naming
        // the override
        (
            vec![
                "tail",
                "--factor",
                "1",
                "--rule",
                "resonant",
                "--out",
                "/tmp/x.toml",
            ],
            "allow_past_soft_limit",
        ),
        (
            vec!["tail", "--rule", "stiff", "--out", "/tmp/x.toml"],
            "--rule stiff",
        ),
        (
            vec![
                "sweep", "--rule", "within", "--ks", "1000", "--freq", "1", "--out", "/tmp/x",
            ],
            "--tail",
        ),
        // the heavy root link's resonant stiffness at 3 Hz is past safety.ks_max_n_per_m:
        // held there, and the springs swing past the limit
        (
            vec!["tail", "--freq", "3", "--out", "/tmp/x.toml"],
            "--freq 3 --factor 1",
        ),
        (
            vec!["config", "--config", EXAMPLE, "--duration=-1"],
            "--duration -1",
        ),
        (
            vec!["margins", "--config", "/nonexistent.toml"],
            "/nonexistent.toml",
        ),
        // the chirps' flags without the chirps would change nothing
        (
            vec!["margins", "--config", EXAMPLE, "--seed", "2"],
            "--plant and --seed are the chirps'",
        ),
        (
            vec![
                "margins", "--config", EXAMPLE, "--chirp", "--plant", "vcuuvx",
            ],
            "unknown plant",
        ),
        (
            vec![
                "config",
                "--config",
                EXAMPLE,
                "--duration",
                "2",
                "--settle",
                "3",
            ],
            "--settle 3",
        ),
    ] {
        let out = finsim(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        // named once: a cause is not repeated by what wraps it
        assert_eq!(err.matches(needle).count(), 1, "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn config_runs_the_example_configuration_offline() {
    let v = json(&[
        "config",
        "--config",
        EXAMPLE,
        "--duration",
        "4",
        "--settle",
        "2",
        "--json",
    ]);
    assert_eq!(v["stable"], true);
    let modes: Vec<&str> = (0..4)
        .map(|n| v["links"][n]["mode"].as_str().unwrap())
        .collect();
    assert_eq!(modes, ["position", "position", "spring", "position"]);
    for n in 0..4 {
        let l = &v["links"][n];
        let (e, r) = (
            l["rms_error"].as_f64().unwrap(),
            l["rms_reference"].as_f64().unwrap(),
        );
        // every link follows its reference (position links in m, the spring in N)
        assert!(r > 0.0 && e.is_finite() && e < r, "link {}: {l}", n + 1);
    }
}

/// `finforced --check-config` on `path`: it succeeds; its stdout.
fn check_config(path: &Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_finforced"))
        .arg("--config")
        .arg(path)
        .arg("--check-config")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// finforced's `--logger-wait-s` is checked before anything opens: a value out of range, or
/// one without `--lockstep` (only a lock-step daemon waits for its loggers), is named.
#[test]
fn a_bad_logger_wait_is_named() {
    for (args, want) in [
        (
            &["--lockstep", "--logger-wait-s", "0"][..],
            "--logger-wait-s 0: must be from 0.1 to 3600 s",
        ),
        (
            &["--lockstep", "--logger-wait-s", "NaN"],
            "--logger-wait-s NaN: must be from 0.1 to 3600 s",
        ),
        (
            &["--lockstep", "--logger-wait-s", "7200"],
            "--logger-wait-s 7200: must be from 0.1",
        ),
        (
            &["--logger-wait-s", "5"],
            "--logger-wait-s 5: only a lock-step daemon",
        ),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_finforced"))
            .args(["--config", EXAMPLE, "--iface", "nonexistent0"])
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

/// finforced's bad arguments and files, each named once with the file it came from: an
/// interface the kernel would refuse, a mistyped plant preset (not shown as a path), a
/// link's default stiffness above the safety bound (naming the bound's key).
#[test]
fn finforced_names_a_bad_interface_plant_or_bound_and_its_file() {
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("finforced-bad");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let example = std::fs::read_to_string(EXAMPLE).unwrap();
    let file = |name: &str, from: &str, to: &str| {
        assert!(example.contains(from), "{from}");
        let p = dir.join(name);
        std::fs::write(&p, example.replacen(from, to, 1)).unwrap();
        p.to_str().unwrap().to_string()
    };
    let typo = file("typo.toml", "plant = \"vcuuv\"", "plant = \"vcuuvv\"");
    let low = file(
        "low.toml",
        "ks_max_n_per_m = 100000.0",
        "ks_max_n_per_m = 5000.0",
    );
    let long = format!("interface = \"{}\"", "a".repeat(900_000));
    let big = file("big.toml", "interface = \"vcan0\"", &long);
    for (args, want) in [
        // a value of 0.9 MB (the file may hold 1 MB) is shown by its start and its length
        (
            vec!["--config", &big, "--check-config"],
            "... (900000 bytes)",
        ),
        (
            vec!["--config", EXAMPLE, "--iface", "can0:1", "--check-config"],
            "--iface \"can0:1\": an interface name",
        ),
        (
            vec!["--config", EXAMPLE, "--iface", "..", "--check-config"],
            "--iface \"..\"",
        ),
        (
            vec!["--config", &typo, "--check-config"],
            "typo.toml: plant: unknown plant 'vcuuvv'",
        ),
        // finsim config names the file too
        (
            vec![
                "@finsim",
                "config",
                "--config",
                &typo,
                "--duration",
                "2",
                "--settle",
                "1",
            ],
            "typo.toml: ",
        ),
        (
            vec!["--config", &low, "--check-config"],
            "at most safety.ks_max_n_per_m = 5000",
        ),
    ] {
        let (exe, args) = match args.split_first() {
            Some((&"@finsim", rest)) => (env!("CARGO_BIN_EXE_finsim"), rest),
            _ => (env!("CARGO_BIN_EXE_finforced"), &args[..]),
        };
        let o = Command::new(exe).args(args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.matches(want).count(), 1, "{args:?}: {err}");
        assert!(err.len() < 1000, "{args:?}: {} bytes of error", err.len());
    }
}

/// A valid configuration outside the measured envelope runs, and both `finsim config` and
/// `finforced --check-config` say so (`src/daemon/advisory.rs`): a swim faster than position
/// mode follows, a spring driven near its resonance.
#[test]
fn a_swim_faster_than_position_mode_follows_runs_with_a_note() {
    let text = std::fs::read_to_string(EXAMPLE).unwrap();
    assert!(
        text.contains("freq_hz = 1.0\namp_deg"),
        "the example's swim"
    );
    let p = std::env::temp_dir().join(format!("finsim-fast-{}.toml", std::process::id()));
    std::fs::write(
        &p,
        text.replace("freq_hz = 1.0\namp_deg", "freq_hz = 3.0\namp_deg"),
    )
    .unwrap();
    let note = "note: swim.freq_hz = 3 Hz is above 2 Hz, the fastest swim position mode was \
                measured to follow; links 1, 2, 4 will lag it";
    let o = finsim(&[
        "config",
        "--config",
        p.to_str().unwrap(),
        "--duration",
        "1",
        "--settle",
        "0.5",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains(note), "{err}");
    let out = check_config(&p);
    assert!(out.contains("valid") && out.contains(note), "{out}");
    // the example's soft spring beside the swim: named, with the stiffness that keeps it in
    // (tools/demo stiffens it live to 60 kN/m)
    let out = check_config(Path::new(EXAMPLE));
    assert!(
        out.contains("note: link 3: the spring (ks_n_per_m = 20000 N/m)")
            && out.contains("beside the swim of links 1, 2, 4")
            && out.contains("N/m keeps it within")
            && out.matches("note:").count() == 1,
        "{out}"
    );
    // without the example's explicit allowance, finforced refuses that spring, naming the
    // stiffness that keeps it within and the key that runs it anyway
    let allow = "allow_past_soft_limit = true";
    assert!(text.contains(allow), "the example's allowance");
    std::fs::write(&p, text.replace(allow, "allow_past_soft_limit = false")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_finforced"))
        .arg("--config")
        .arg(&p)
        .arg("--check-config")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("refused: link 3: the spring (ks_n_per_m = 20000 N/m)")
            && err.contains("ks_n_per_m >= 34000 N/m keeps it within")
            && err.contains("link 3's allow_past_soft_limit = true"),
        "{err}"
    );
    // link 3's spring driven near its resonance with its load
    let wave = "x0_amp_mm = 4.14\nx0_freq_hz = 1.0";
    assert!(text.contains(wave), "the example's spring wave");
    std::fs::write(&p, text.replace(wave, "x0_amp_mm = 6.0\nx0_freq_hz = 1.2")).unwrap();
    let out = check_config(&p);
    assert!(
        out.contains("note: link 3: the spring (ks_n_per_m = 20000 N/m) is predicted to swing")
            && out.contains("resonate at 1.22 Hz")
            && out.contains("past the 13 mm soft limit"),
        "{out}"
    );
    let _ = std::fs::remove_file(&p);
}

#[test]
fn force_mode_runs_a_wave_and_a_link_without_reference_has_no_percentage() {
    let v = json(&[
        "run",
        "--controller",
        "arc",
        "--force",
        "square:50:2",
        "--duration",
        "3",
        "--settle",
        "1",
        "--json",
    ]);
    // a square wave of +-50 N has an RMS of 50 N; the controller follows it
    assert!((v["rms_ref_n"].as_f64().unwrap() - 50.0).abs() < 0.5, "{v}");
    assert!(v["rms_error_pct"].as_f64().unwrap() < 60.0, "{v}");
    assert_eq!(v["stable"], true);

    let text = std::fs::read_to_string(EXAMPLE).unwrap();
    let text = text.replacen("mode = \"position\"", "mode = \"off\"", 1);
    let path = std::env::temp_dir().join(format!("finsim-off-{}.toml", std::process::id()));
    std::fs::write(&path, text).unwrap();
    let p = path.to_str().unwrap();
    let out = finsim(&["config", "--config", p, "--duration", "2", "--settle", "1"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.lines().next().unwrap().contains("(no reference)"),
        "{text}"
    );
    let out = finsim(&[
        "config",
        "--config",
        p,
        "--duration",
        "2",
        "--settle",
        "1",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["links"][0]["rms_error_pct"].is_null(), "{v}");
    assert!(v["links"][1]["rms_error_pct"].as_f64().is_some(), "{v}");
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn a_full_disk_is_an_error_and_a_closed_pipe_a_quiet_stop() {
    use std::process::Stdio;
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_finsim"))
        .args(["scenarios", "--json"])
        .stdout(full)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("No space left") && !err.contains("panicked"),
        "{err}"
    );
    // the reader gone before anything is written
    let mut child = Command::new(env!("CARGO_BIN_EXE_finsim"))
        .args(["scenarios", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && !err.contains("panicked"), "{err}");
}

#[test]
fn a_diverged_run_says_so_and_prints_no_figure() {
    let o = finsim(&["plant", "thesis-matlab"]);
    assert!(o.status.success());
    // one RK4 step per period on a nearly incompressible link: the integration blows up
    let text = String::from_utf8(o.stdout)
        .unwrap()
        .replace("substeps = 10", "substeps = 1")
        .replace("volume_m3 = 0.02", "volume_m3 = 1e-9");
    assert!(text.contains("substeps = 1\n") && text.contains("volume_m3 = 1e-9"));
    let p = std::env::temp_dir().join(format!("finsim-diverge-{}.toml", std::process::id()));
    std::fs::write(&p, text).unwrap();
    let o = finsim(&[
        "run",
        "--scenario",
        "thesis-slide2",
        "--plant",
        p.to_str().unwrap(),
        "--json",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("diverged at t ="), "{err}");
    assert!(o.stdout.is_empty(), "no figure printed");
    std::fs::remove_file(&p).unwrap();
}

/// The example configuration as the bench set-up of an experiment: link 3 alone.
fn bench_config(dir: &std::path::Path) -> std::path::PathBuf {
    let mut link = 0;
    let text: String = std::fs::read_to_string(EXAMPLE)
        .unwrap()
        .lines()
        .map(|l| {
            if l.trim() == "[[link]]" {
                link += 1;
            }
            let l = if link != 3 && l.starts_with("mode = ") {
                "mode = \"off\""
            } else {
                l
            };
            format!("{l}\n")
        })
        .collect();
    let p = dir.join("bench.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn ident_then_fit_writes_estimates_once_and_names_bad_input() {
    let dir = std::env::temp_dir().join(format!("finsim-ident-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = bench_config(&dir);
    let log = dir.join("log");
    let out = finsim(&[
        "ident",
        "--config",
        cfg.to_str().unwrap(),
        "--link",
        "3",
        "--duration",
        "6",
        "--out",
        log.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("link 3: done"), "{stdout}");
    let segment = stdout.lines().last().unwrap().to_string();
    assert!(segment.ends_with("-ident-l3-g0.mcap"), "{segment}");
    let fit_dir = dir.join("fit");
    let args = [
        "fit",
        &segment,
        "--link",
        "3",
        "--out",
        fit_dir.to_str().unwrap(),
    ];
    let v = json(&[&args[..], &["--json"]].concat());
    assert!(v["fit"]["kt"]["value"].as_f64().unwrap() > 0.0);
    assert!(v["fit"]["kt"]["se"].as_f64().unwrap() > 0.0);
    let est = v["files"]["estimates"].as_str().unwrap();
    let text = std::fs::read_to_string(est).unwrap();
    assert!(text.contains("estimates = { area_m2 = "), "{text}");
    assert!(std::path::Path::new(v["files"]["plot"].as_str().unwrap()).is_file());
    // the estimates drive a run as they are
    json(&[
        "run",
        "--scenario",
        "spring-1.5hz",
        "--duration",
        "2",
        "--settle",
        "1",
        "--controller",
        "arc",
        "--estimates",
        est,
        "--json",
    ]);
    // a second fit into the same place writes nothing over the first
    let again = finsim(&args);
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("exists"));
    assert_eq!(std::fs::read_to_string(est).unwrap(), text);
    // bad input, named
    for (args, says) in [
        (vec!["fit", &segment, "--link", "5"], "--link 5"),
        (
            vec!["fit", "/nonexistent.mcap", "--link", "3"],
            "/nonexistent.mcap",
        ),
        (
            vec!["fit", cfg.to_str().unwrap(), "--link", "3"],
            "the log has no `cycle`",
        ),
        (
            vec!["fit", &segment, "--link", "3", "--from", "-1"],
            "--from",
        ),
        (
            vec!["fit", &segment, "--link", "3", "--from", "100"],
            "no samples",
        ),
        (
            vec![
                "ident",
                "--config",
                cfg.to_str().unwrap(),
                "--link",
                "3",
                "--signal",
                "saw",
                "--out",
                log.to_str().unwrap(),
            ],
            "--signal saw",
        ),
        (
            vec![
                "ident",
                "--config",
                cfg.to_str().unwrap(),
                "--link",
                "3",
                "--amp",
                "2",
                "--out",
                log.to_str().unwrap(),
            ],
            "ident.amp = 2",
        ),
    ] {
        let o = finsim(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sweep_writes_its_grid_once_and_names_bad_input() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("finsim-sweep");
    let _ = std::fs::remove_dir_all(&dir);
    let out = finsim(&[
        "sweep",
        "--ks",
        "10000:40000:2",
        "--freq",
        "0.5:2:3",
        "--controller",
        "arc",
        "--settle",
        "1",
        "--periods",
        "2",
        "--jobs",
        "2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("6/6 points"), "{err}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("most efficient: Ks "), "{stdout}");
    let csv = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 7, "{csv}");
    assert!(rows[0].starts_with("ks_n_per_m,freq_hz,rms_error_pct,mean_mech_w,work_per_cycle_j"));
    assert!(
        rows[1].starts_with("10000,0.5,") && rows[6].starts_with("40000,2,"),
        "{csv}"
    );
    assert!(rows[0].ends_with(",stable,spring_resonance_hz,hydraulic_resonance_hz"));
    assert!(rows[1..].iter().all(|r| r.contains(",true,")), "{csv}");
    let png = std::fs::metadata(dir.join("sweep.png")).unwrap().len();
    assert!(png > 20_000, "{png} bytes");
    // a second sweep into the same directory writes over nothing
    let before = std::fs::read(dir.join("sweep.csv")).unwrap();
    let again = finsim(&[
        "sweep",
        "--ks",
        "10000",
        "--freq",
        "1",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("exists"));
    assert_eq!(std::fs::read(dir.join("sweep.csv")).unwrap(), before);
    let fresh = dir.join("never");
    for (args, want) in [
        (
            vec!["--ks", "1:2", "--freq", "1"],
            "--ks 1:2: expected FROM:TO:N",
        ),
        (
            vec!["--ks", "5000:1000:3", "--freq", "1"],
            "TO 1000 must be above FROM 5000",
        ),
        (
            vec!["--ks", "1000", "--freq", "0.5:90:3"],
            "'90' is not a number in [0.01, 20]",
        ),
        (
            vec!["--ks", "1000", "--freq", "1", "--jobs", "0"],
            "--jobs 0",
        ),
        (
            vec!["--ks", "1000", "--freq", "1", "--periods", "0"],
            "--periods 0",
        ),
        (
            vec!["--ks", "1000", "--freq", "1", "--controller", "pid"],
            "--controller 'pid'",
        ),
        (
            vec!["--ks", "1000", "--freq", "1", "--scenario", "nope"],
            "unknown scenario 'nope'",
        ),
        (
            vec!["--ks", "1000", "--freq", "1", "--x0-amp-mm", "0"],
            "x0 amplitude 0",
        ),
    ] {
        let mut a = vec!["sweep"];
        a.extend(args);
        a.extend(["--out", fresh.to_str().unwrap()]);
        let o = finsim(&a);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{a:?}: {e}");
        assert!(e.contains(want) && !e.contains("panicked"), "{a:?}: {e}");
        assert!(!fresh.join("sweep.csv").exists(), "{a:?} wrote a file");
    }
}

#[test]
fn replay_names_bad_input() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("finsim-replay");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = dir.join("notes.mcap");
    std::fs::write(&text, "not a log").unwrap();
    let t = text.to_str().unwrap();
    let missing = dir.join("missing.mcap");
    let taken = dir.join("taken.png");
    std::fs::write(&taken, "keep").unwrap();
    for (args, want) in [
        (vec![missing.to_str().unwrap()], "No such file"),
        (vec![t], "not an MCAP file"),
        (
            vec![t, "--controller", "pid"],
            "--controller pid: one of linear",
        ),
        (vec![t, "--from=-1"], "--from -1"),
        (
            vec![t, "--from", "3", "--to", "2"],
            "--from 3 is after --to 2",
        ),
        (vec![t, "--plot", taken.to_str().unwrap()], "exists"),
        (vec![t, "--config", t], "--config"),
    ] {
        let mut a = vec!["replay"];
        a.extend(args);
        let o = finsim(&a);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{a:?}: {e}");
        assert!(e.contains(want) && !e.contains("panicked"), "{a:?}: {e}");
    }
    assert_eq!(std::fs::read_to_string(&taken).unwrap(), "keep");
}

#[test]
fn tail_writes_a_whole_tail_configuration_that_runs_and_never_overwrites() {
    let dir = std::env::temp_dir().join(format!("finsim-tail-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("tail.toml");
    let path = out.to_str().unwrap();
    // resonant springs are predicted past the soft limit on the example's
    // wave (the aft links, pushed by the others through the chain): refused, naming the
    // override; written when the user says so
    let resonant = ["tail", "--factor", "1", "--rule", "resonant", "--out", path];
    let o = finsim(&resonant);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--allow-past-soft-limit"));
    assert!(!out.exists());
    let o = finsim(&[&resonant[..], &["--allow-past-soft-limit"]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cfg = finforce::daemon::config::Config::load(&out).unwrap();
    assert!(cfg.link.iter().all(|l| l.allow_past_soft_limit));
    std::fs::remove_file(&out).unwrap();
    // the default rule stiffens those links until they are predicted within: no override
    let write = ["tail", "--factor", "1", "--out", path];
    let o = finsim(&write);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.contains("link 4: spring on the wave"), "{said}");
    // finforced takes it as it is
    let cfg = finforce::daemon::config::Config::load(&out).unwrap();
    assert!(cfg.coupling_feedforward);
    assert!(cfg
        .link
        .iter()
        .all(|l| l.mode == finforce::contract::LinkMode::Spring
            && l.x0 == finforce::control::spring::RestPoint::Swim
            && !l.allow_past_soft_limit));
    cfg.refuse_swing().unwrap();
    let v = json(&[
        "config",
        "--config",
        out.to_str().unwrap(),
        "--duration",
        "6",
        "--settle",
        "3",
        "--json",
    ]);
    assert_eq!(v["stable"], true);
    for n in 0..4 {
        let l = &v["links"][n];
        // every rest point rides the wave: each spring has a moving reference force, and no
        // fault latched
        assert!(
            l["rms_reference"].as_f64().unwrap() > 1.0,
            "link {}: {l}",
            n + 1
        );
        assert!(l["fault"].is_null(), "link {}: {l}", n + 1);
    }
    // a second write of the same file is refused, and the first is kept
    let before = std::fs::read(&out).unwrap();
    let o = finsim(&write);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--out"));
    assert_eq!(std::fs::read(&out).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sweep_tail_maps_the_whole_tail_beside_position_mode() {
    let dir = std::env::temp_dir().join(format!("finsim-tail-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let args = [
        "sweep",
        "--tail",
        "--factor",
        "0.5:2:2",
        "--freq",
        "1",
        "--periods",
        "2",
        "--out",
        out,
    ];
    let o = finsim(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(
        said.contains("most efficient spring tail") && said.contains("position mode"),
        "{said}"
    );
    let csv = std::fs::read_to_string(dir.join("tail.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    // a header, two spring points, position mode at the one frequency
    assert_eq!(rows.len(), 4, "{csv}");
    assert!(rows[0]
        .starts_with("mode,factor,rule,freq_hz,mech_w,hydraulic_w,efficiency,stable,ks1_n_per_m"));
    assert_eq!(rows.iter().filter(|r| r.starts_with("spring,")).count(), 2);
    assert!(rows[1].starts_with("spring,0.5,within,1,"), "{}", rows[1]);
    assert!(rows[3].starts_with("position,,,1,"), "{}", rows[3]);
    assert!(dir.join("tail.png").is_file());
    // never over a finished sweep
    let o = finsim(&args);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("exists"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn fit_finds_the_experiment_in_finlogs_directory_and_refuses_a_file_without_one() {
    let dir = std::env::temp_dir().join(format!("finsim-fit-dir-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let o = finsim(&[
        "ident",
        "--config",
        EXAMPLE,
        "--link",
        "3",
        "--duration",
        "6",
        "--out",
        d,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    // finlog's naming: the experiment in a file of its own, the spring after it in the next
    let (exp, after) = (&files[0], &files[1]);
    assert!(
        exp.to_str().unwrap().ends_with("-ident-l3-g0.mcap"),
        "{files:?}"
    );
    // the spring-mode file alone: refused, naming the experiment's file and the directory
    let o = finsim(&["fit", after.to_str().unwrap(), "--link", "3"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("no experiment of link 3"), "{err}");
    assert!(
        err.contains(exp.file_name().unwrap().to_str().unwrap()),
        "{err}"
    );
    // no other link ran one
    let o = finsim(&["fit", d, "--link", "2"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no experiment of link 2"));
    // the directory: the experiment's file is found and fitted
    let out = dir.join("fit");
    let v = json(&[
        "fit",
        d,
        "--link",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(v["log"], exp.to_str().unwrap());
    assert_eq!(v["status"], "done");
    assert!(
        v["estimates"]["bulk_modulus_pa"].as_f64().unwrap() > 0.0,
        "{v}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn margins_of_the_example_and_of_the_pid_and_the_chirp_on_each_link() {
    let m = json(&["margins", "--config", EXAMPLE, "--json", "--chirp"]);
    assert_eq!(m["stable"], true, "{m}");
    for l in m["links"].as_array().unwrap() {
        // every link of the example runs a loop: position over arc, or link 3's spring
        let g = l["gain_margin"].as_f64().unwrap();
        assert!(g > 2.0, "{l}");
    }
    let chirps = m["chirps"].as_array().unwrap();
    // a chirp, then valve steps, on each link in turn; then the swims of links 1, 2 and 4
    assert_eq!(chirps.len(), 11);
    assert_eq!(chirps[0]["signal"], "chirp");
    assert_eq!(chirps[4]["signal"], "steps");
    let swims: Vec<_> = chirps[8..].iter().map(|c| c["link"].as_u64()).collect();
    assert_eq!(swims, [Some(1), Some(2), Some(4)]);
    for c in &chirps[8..] {
        assert_eq!(
            (&c["signal"], &c["status"]),
            (&"swim".into(), &"done".into()),
            "{c}"
        );
        // every held link felt the swim through the chain
        for h in c["held"].as_array().unwrap() {
            let (peak, band) = (h["peak_during"].as_f64(), h["band"].as_f64());
            assert!(peak.unwrap() > 0.1 * band.unwrap(), "{c}");
        }
    }
    // a swim leaves link 3's soft spring ringing into its neighbours longer than the 3 s
    // recorded (tests/ident.rs holds its figures)
    for c in &chirps[..8] {
        assert_eq!(c["status"], "done", "{c}");
        assert_eq!(c["held"].as_array().unwrap().len(), 3, "{c}");
        for h in c["held"].as_array().unwrap() {
            // out of the band at most briefly (tests/ident.rs holds the goal's figures)
            assert!(h["settle_s"].as_f64().unwrap() <= 2.5, "{c}");
            let (last, band) = (h["peak_last_s"].as_f64(), h["band"].as_f64());
            assert!(last.unwrap() <= 2.0 * band.unwrap(), "{c}");
        }
    }
    // the same tail with position mode on the PID: unstable past the overlap, and said so
    let text = std::fs::read_to_string(EXAMPLE)
        .unwrap()
        .replace("position_hz = 3.0", "position_hz = 0.0");
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("margins-pid");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("pid.toml");
    std::fs::write(&file, text).unwrap();
    let out = finsim(&["margins", "--config", file.to_str().unwrap()]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.starts_with("chain: UNSTABLE"), "{said}");
    assert!(
        said.contains("link 1: position, the PID: alone, gain margin 0."),
        "{said}"
    );
}
