//! Identification on vcan0, as processes: `finsim can --lockstep` simulates a plant
//! the fit has not seen (link 3's bulk modulus -40 %), `finforced --lockstep` runs the other
//! links off, finlog records; `finctl ident` runs the experiment and names its log segment,
//! `finsim fit` fits it, and `finctl set --estimates` hands the fit to the running link.

use std::path::PathBuf;
use std::process::Command;

use finforce::model::presets;

use super::daemon::{config_file, daemon, finctl, finlog, still};
use super::{number_before, vcan, Proc, FINSIM};

/// The still example with links 1, 2 and 4 off and link 3's spring at rest (x0 constant):
/// the bench set-up for an experiment. The experiment holds the rod where it finds it, at a
/// cycle that depends on when finctl's request arrives; a link at rest makes that start the
/// same whenever it comes, so the fit below sees the same experiment each run.
fn bench() -> String {
    links_off(&still().replace("x0_amp_mm = 4.14", "x0_amp_mm = 0.0"))
}

/// `text` with every link but link 3 off.
fn links_off(text: &str) -> String {
    let mut out = String::new();
    let mut link = 0;
    for line in text.lines() {
        if line.trim() == "[[link]]" {
            link += 1;
        }
        if link != 3 && line.trim_start().starts_with("mode = ") {
            out.push_str("mode = \"off\"\n");
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

fn text(o: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn an_experiment_over_vcan_is_fitted_and_the_estimates_apply_live() {
    let Some(_bus) = vcan() else { return };
    let mut plant = presets::vcuuv();
    plant.name = "vcuuv-be-40".into();
    plant.links[2].bulk_modulus_pa *= 0.6;
    let truth = plant.links[2];
    let plant_file = config_file("ident-plant.toml", &toml::to_string(&plant).unwrap());
    let cfg = config_file("ident.toml", &bench());
    let emu = Proc::emu(&["--lockstep", "--plant", plant_file.to_str().unwrap()]);
    let (dir, log) = finlog("finlog-ident", &[]);
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");
    log.expect_line("attached");

    // an experiment on a link whose amplitude the valve cannot give is refused, named
    let o = finctl(&["ident", "--link", "3", "--amp", "1.5"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("link 3: ident.amp = 1.5"), "{}", text(&o));

    let o = finctl(&[
        "ident",
        "--link",
        "3",
        "--duration",
        "12",
        "--log-dir",
        dir.to_str().unwrap(),
        "--timeout",
        "30",
    ]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("link 3: done at cycle"), "{out}");
    let segment = PathBuf::from(String::from_utf8_lossy(&o.stdout).lines().last().unwrap());
    assert!(
        segment.to_string_lossy().ends_with("-ident-l3-g1.mcap"),
        "{out}"
    );
    log.expect_line("identification experiment logged in");

    // the link is back in its spring, with arc
    let s: serde_json::Value =
        serde_json::from_slice(&finctl(&["status", "--json"]).stdout).unwrap();
    assert_eq!(s["links"][2]["mode_name"], "spring");
    assert_eq!(s["links"][2]["ident"]["status_name"], "done");

    let fit_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ident-fit");
    let _ = std::fs::remove_dir_all(&fit_dir);
    let o = Command::new(FINSIM)
        .args(["fit", segment.to_str().unwrap(), "--link", "3"])
        .args(["--out", fit_dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let stem = segment.file_stem().unwrap().to_string_lossy().to_string();
    let est_file = fit_dir.join(format!("{stem}-link3-estimates.toml"));
    assert!(fit_dir.join(format!("{stem}-link3-fit.png")).is_file());
    #[derive(serde::Deserialize)]
    struct File {
        estimates: finforce::control::model::LinkEstimates,
    }
    let f: File = toml::from_str(&std::fs::read_to_string(&est_file).unwrap()).unwrap();
    let (e, i) = (f.estimates.hydraulics, f.estimates.identified);
    let stiffness = |be: f64, v: f64| 4.0 * be / v;
    let fitted = stiffness(e.bulk_modulus_pa, e.volume_m3);
    let true_k = stiffness(truth.bulk_modulus_pa, truth.volume_m3);
    assert!((fitted / true_k - 1.0).abs() < 0.10, "{fitted} vs {true_k}");
    assert!(
        (e.kt / truth.valve.kt - 1.0).abs() < 0.10,
        "{} vs {}",
        e.kt,
        truth.valve.kt
    );
    assert!((i.dead_zone.unwrap() - truth.valve.dead_zone).abs() < 0.005);

    // handed to the running link; a second fit of the same log is refused, nothing overwritten
    let o = finctl(&[
        "set",
        "--link",
        "3",
        "--estimates",
        est_file.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("accepted: configuration generation 2"),
        "{}",
        text(&o)
    );
    d.expect_line("estimates link 3");
    let o = Command::new(FINSIM)
        .args(["fit", segment.to_str().unwrap(), "--link", "3"])
        .args(["--out", fit_dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("exists"), "{}", text(&o));

    d.signal(libc::SIGTERM);
    let ran = number_before(&d.expect_line("stopped after"), "stopped after ", " cycles");
    d.wait_success();
    log.signal(libc::SIGTERM);
    let line = log.expect_line("stopped:");
    log.wait_success();
    eprintln!("{line}");
    // every cycle logged or counted as missed (the fit above needed every cycle of its
    // segment: a lock-step daemon waits for a logger that trails, `src/ipc/progress.rs`)
    let logged = number_before(&line, "stopped: ", " samples");
    let missed = number_before(&line, "), ", " missed cycles");
    assert_eq!(logged + missed, ran, "{line}");
    emu.stop();
}

#[test]
fn the_default_experiment_completes_started_on_a_swinging_spring_on_another_plant() {
    // link 3 with a larger hose, a softer oil column and a valve of 2.25 times the flow gain,
    // its spring swinging 4.14 mm at 1 Hz when the experiment takes the rod wherever it is:
    // the excitation's gain gives way to the room the rod has left
    let Some(_bus) = vcan() else { return };
    let mut plant = presets::vcuuv();
    plant.name = "vcuuv-soft-column".into();
    let l = &mut plant.links[2];
    l.volume_m3 *= 1.3;
    l.bulk_modulus_pa *= 0.7;
    l.valve.kt *= 2.25;
    let plant_file = config_file("ident-soft-plant.toml", &toml::to_string(&plant).unwrap());
    let cfg = config_file("ident-swinging.toml", &links_off(&still()));
    let emu = Proc::emu(&["--lockstep", "--plant", plant_file.to_str().unwrap()]);
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");
    let o = finctl(&[
        "ident",
        "--link",
        "3",
        "--signal",
        "chirp",
        "--duration",
        "15",
        "--timeout",
        "60",
    ]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("link 3: done at cycle"), "{out}");
    let s: serde_json::Value =
        serde_json::from_slice(&finctl(&["status", "--json"]).stdout).unwrap();
    assert_eq!(s["links"][2]["mode_name"], "spring");
    assert_eq!(s["links"][2]["ident"]["status_name"], "done");
    d.signal(libc::SIGTERM);
    d.wait_success();
    emu.stop();
}

/// The bench set-up for the whole tail: every link off but `position` on link 4 when asked.
fn all_off(link4_position: bool) -> String {
    let mut out = String::new();
    let mut link = 0;
    for line in still().lines() {
        if line.trim() == "[[link]]" {
            link += 1;
        }
        if link > 0 && line.trim_start().starts_with("mode = ") {
            let mode = if link == 4 && link4_position {
                "position"
            } else {
                "off"
            };
            out.push_str(&format!("mode = \"{mode}\"\n"));
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

#[test]
fn finctl_ident_all_runs_each_link_in_turn_and_names_each_segment() {
    let Some(_bus) = vcan() else { return };
    let cfg = config_file("ident-all.toml", &all_off(true));
    let _emu = Proc::emu(&["--lockstep"]);
    let (dir, log) = finlog("finlog-ident-all", &[]);
    let d = daemon(&cfg, &["--lockstep"]);
    d.expect_line("READY");
    log.expect_line("attached");
    let all = [
        "ident",
        "--all",
        "--duration",
        "4",
        "--log-dir",
        dir.to_str().unwrap(),
        "--timeout",
        "30",
    ];
    // beside link 4 holding position, the first experiment is refused: nothing ran
    let o = finctl(&all);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(
        out.contains("stopped at link 1 (links done: none)"),
        "{out}"
    );
    let o = finctl(&["set", "--link", "4", "--mode", "off"]);
    assert!(o.status.success(), "{}", text(&o));

    let o = finctl(&all);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    for n in 1..=4 {
        assert!(out.contains(&format!("link {n}: done at cycle")), "{out}");
        assert!(out.contains(&format!("-ident-l{n}-g")), "{out}");
        assert!(out.contains(&format!("--link {n} --estimates")), "{out}");
    }
    // every link is back off, and finsim fit finds link 2's experiment in finlog's directory
    let s: serde_json::Value =
        serde_json::from_slice(&finctl(&["status", "--json"]).stdout).unwrap();
    for n in 0..4 {
        assert_eq!(s["links"][n]["mode_name"], "off", "{s}");
    }
    let seg2 = String::from_utf8_lossy(&o.stdout)
        .lines()
        .find(|l| l.contains("-ident-l2-g") && l.ends_with(".mcap") && !l.contains(' '))
        .unwrap()
        .to_string();
    log.expect_line("identification experiment logged in");
    let fit_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ident-all-fit");
    let _ = std::fs::remove_dir_all(&fit_dir);
    let o = Command::new(FINSIM)
        .args([
            "fit",
            dir.to_str().unwrap(),
            "--link",
            "2",
            "--json",
            "--out",
        ])
        .arg(&fit_dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["log"], seg2.as_str(), "{v}");
}
