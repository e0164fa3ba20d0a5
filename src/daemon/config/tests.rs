//! The configuration's checks: the example parses and validates, and each bad field is named.

use super::*;

const EXAMPLE: &str = include_str!("../../../systemd/finforced.toml");

#[test]
fn the_examples_commented_estimates_and_experiment_parse_when_uncommented() {
    let mut on = false;
    let text: String = EXAMPLE
        .lines()
        .map(|l| {
            on |= l.starts_with("# [link.ident]");
            let take = on || l.starts_with("# estimates = {");
            if l.starts_with("# then = ") {
                on = false;
            }
            let l = if take { &l[2..] } else { l };
            format!("{l}\n")
        })
        .collect();
    let cfg = Config::from_toml(&text, "t.toml").unwrap();
    let l = &cfg.link[2];
    assert_eq!(l.estimates.unwrap().identified.spool_hz, Some(60.0));
    assert_eq!(l.ident.unwrap().then, LinkMode::Spring);
    crate::daemon::cycle::Params::build(&cfg).unwrap();
}

#[test]
fn a_reload_that_changes_the_rate_or_the_thread_is_refused_whole() {
    let running = Config::from_toml(EXAMPLE, "t").unwrap();
    for (old, new, key) in [
        ("rate_hz = 400.0", "rate_hz = 200.0", "rate_hz"),
        ("priority = 80", "priority = 70", "rt.priority"),
        (
            "cpu_wakeup_latency_us = 0",
            "cpu_wakeup_latency_us = \"off\"",
            "rt.cpu_wakeup_latency_us",
        ),
        ("[rt]", "[rt]\ncpu = 1", "rt.cpu"),
        ("interface = \"vcan0\"", "interface = \"can1\"", "interface"),
    ] {
        let text = EXAMPLE.replacen(old, new, 1);
        assert_ne!(text, EXAMPLE, "{old}");
        let e = Config::from_toml(&text, "t")
            .unwrap()
            .reload_check(&running)
            .unwrap_err();
        assert_eq!(e.key, key);
        assert!(e.to_string().contains("restart the service"), "{e}");
    }
    // what the loop takes at a cycle boundary reloads
    let text = EXAMPLE.replacen("ks_n_per_m = 20000.0", "ks_n_per_m = 50000.0", 1);
    assert_ne!(text, EXAMPLE);
    let c = Config::from_toml(&text, "t").unwrap();
    assert_eq!(c.reload_check(&running), Ok(()));
}

#[test]
fn fixed_length_lists_take_exactly_four() {
    let seven = EXAMPLE.replacen(
        "amp_deg = [4.0, 6.0, 0.0, 12.0]",
        "amp_deg = [4.0, 6.0, 0.0, 12.0, 1.0, 2.0, 3.0]",
        1,
    );
    assert_ne!(seven, EXAMPLE);
    let e = Config::from_toml(&seven, "x.toml").unwrap_err().to_string();
    assert!(
        e.contains("amp_deg") && e.contains("invalid length 7"),
        "{e}"
    );
    // a plant with a fifth [[links]]
    let plant = toml::to_string(&crate::model::presets::vcuuv()).unwrap();
    let first = plant.find("[[links]]").unwrap();
    let end = plant[first + 1..].find("[[links]]").unwrap() + first + 1;
    let five = format!("{plant}\n{}", &plant[first..end]);
    let e = crate::model::presets::from_toml(&five, "five.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("invalid length 5"), "{e}");
}

#[test]
fn a_relative_plant_is_next_to_the_config_and_devices_are_refused() {
    let dir = std::env::temp_dir().join(format!("finforce-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plant = toml::to_string(&crate::model::presets::vcuuv()).unwrap();
    std::fs::write(dir.join("my-plant.toml"), plant).unwrap();
    let text = EXAMPLE.replacen("plant = \"vcuuv\"", "plant = \"my-plant.toml\"", 1);
    assert!(text.contains("my-plant.toml"));
    std::fs::write(dir.join("finforced.toml"), text).unwrap();
    let cfg = Config::load(&dir.join("finforced.toml")).unwrap();
    assert_eq!(Path::new(&cfg.plant), dir.join("my-plant.toml"));
    crate::daemon::cycle::Params::build(&cfg).unwrap();
    let e = Config::load(Path::new("/dev/zero"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/dev/zero") && e.contains("not a regular file"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

fn err(text: &str) -> String {
    Config::from_toml(text, "t.toml").unwrap_err().to_string()
}

fn with(line_old: &str, line_new: &str) -> String {
    assert!(EXAMPLE.contains(line_old), "{line_old}");
    EXAMPLE.replacen(line_old, line_new, 1)
}

#[test]
fn the_example_is_valid() {
    let c = Config::from_toml(EXAMPLE, "finforced.toml").unwrap();
    assert_eq!(c.link.len(), 4);
    assert_eq!(c.link[2].mode, LinkMode::Spring);
    assert_eq!(c.rate_hz, 400.0);
}

#[test]
fn unknown_keys_are_errors() {
    let e = err(&with("rate_hz = 400.0", "rate_hz = 400.0\nrate = 5"));
    assert!(e.contains("unknown field `rate`"), "{e}");
    let e = err(&with("[safety]", "[safety]\nslew = 3"));
    assert!(e.contains("unknown field `slew`"), "{e}");
}

#[test]
fn every_error_names_the_field_and_range() {
    let e = err(&with("rate_hz = 400.0", "rate_hz = 50.0"));
    assert!(e.contains("rate_hz") && e.contains("[100, 2000]"), "{e}");
    let e = err(&with(
        "receive_deadline_us = 1500.0",
        "receive_deadline_us = 2400.0",
    ));
    assert!(e.contains("receive_deadline_us"), "{e}");
    let e = err(&with("priority = 80", "priority = 0"));
    assert!(e.contains("rt.priority"), "{e}");
    let e = err(&with("ks_n_per_m = 20000.0", "ks_n_per_m = -1.0"));
    assert!(e.contains("link 3: ks_n_per_m"), "{e}");
    let e = err(&with("hpu_min_mpa = 5.0", "hpu_min_mpa = 30.0"));
    assert!(e.contains("faults.hpu_min_mpa"), "{e}");
    let e = err(&with("interface = \"vcan0\"", "interface = \"a/b\""));
    assert!(e.contains("interface"), "{e}");
    let e = err(&with(
        "force_limit_n = 450.0",
        "force_limit_n = 450.0\nforce_n = 300.0\nforce_amp_n = 200.0\nforce_freq_hz = 1.0",
    ));
    assert!(
        e.contains("link 3: force_amp_n") && e.contains("at most 150 N"),
        "{e}"
    );
    let e = err(&with(
        "force_limit_n = 450.0",
        "force_limit_n = 450.0\nforce_amp_n = 20.0",
    ));
    assert!(e.contains("link 3: force_freq_hz"), "{e}");
    let e = err(&with(
        "force_limit_n = 450.0",
        "force_limit_n = 450.0\nforce_wave = \"saw\"",
    ));
    assert!(e.contains("force_wave") && e.contains("sine"), "{e}");
    for hz in ["0.2", "7.0", "nan"] {
        let e = err(&with(
            "force_limit_n = 450.0",
            &format!("force_limit_n = 450.0\nposition_hz = {hz}"),
        ));
        assert!(
            e.contains("link 3: position_hz") && e.contains("[0.5, 4]"),
            "{e}"
        );
    }
}

#[test]
fn settings_the_vehicle_cannot_honour_are_refused_with_the_figure() {
    use crate::daemon::cycle::{BuildError, Params};
    let build = |t: &str| match Params::build(&Config::from_toml(t, "t.toml").unwrap()) {
        Err(BuildError::Invalid(e)) => e.to_string(),
        r => panic!("{:?}", r.map(|_| ())),
    };
    let e = build(&with(
        "soft_position_limit_mm = 13.0",
        "soft_position_limit_mm = 15.0",
    ));
    assert!(
        e.contains("safety.soft_position_limit_mm") && e.contains("end stops at 15.0 mm"),
        "{e}"
    );
    let e = build(&with("hpu_min_mpa = 5.0", "hpu_min_mpa = 9.0"));
    assert!(
        e.contains("faults.hpu_min_mpa") && e.contains("8.27 MPa"),
        "{e}"
    );
}

#[test]
fn the_rate_and_deadline_must_fit_the_bus() {
    let e = err(&with(
        "rate_hz = 400.0",
        "rate_hz = 600.0\nreceive_deadline_us = 1000.0",
    )
    .replacen("receive_deadline_us = 1500.0\n", "", 1));
    assert!(
        e.contains("rate_hz") && e.contains("of the 1000 kbit/s bus"),
        "{e}"
    );
    // the bound said is the one that holds: it passes, one more Hz is refused with it again
    let bound: f64 = e
        .split("at most ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no bound in {e}"));
    let at = |hz: f64| {
        with(
            "rate_hz = 400.0",
            &format!("rate_hz = {hz:.1}\nreceive_deadline_us = 1000.0"),
        )
        .replacen("receive_deadline_us = 1500.0\n", "", 1)
    };
    Config::from_toml(&at(bound), "t.toml").unwrap();
    let again = err(&at(bound + 1.0));
    assert!(again.contains(&format!("at most {bound} Hz")), "{again}");
    let e = err(&with(
        "receive_deadline_us = 1500.0",
        "receive_deadline_us = 300.0",
    ));
    assert!(
        e.contains("receive_deadline_us") && e.contains("on the wire"),
        "{e}"
    );
}

#[test]
fn the_wake_up_latency_request_can_be_switched_off() {
    let c = Config::from_toml(EXAMPLE, "t.toml").unwrap();
    assert_eq!(c.rt.cpu_wakeup_latency_us, Some(0));
    let off = with(
        "cpu_wakeup_latency_us = 0",
        "cpu_wakeup_latency_us = \"off\"",
    );
    let c = Config::from_toml(&off, "t.toml").unwrap();
    assert_eq!(c.rt.cpu_wakeup_latency_us, None);
    for bad in ["\"of\"", "-1", "5000", "1.5"] {
        let e = err(&with(
            "cpu_wakeup_latency_us = 0",
            &format!("cpu_wakeup_latency_us = {bad}"),
        ));
        assert!(e.contains("cpu_wakeup_latency_us"), "{bad}: {e}");
    }
}

#[test]
fn a_force_wave_reaches_the_link() {
    let text = with(
        "force_limit_n = 450.0",
        "force_limit_n = 450.0\nforce_n = 10.0\nforce_amp_n = 40.0\nforce_freq_hz = 2.0\n\
         force_wave = \"square\"",
    );
    let c = Config::from_toml(&text, "t.toml").unwrap();
    let p = crate::daemon::cycle::Params::build(&c).unwrap();
    let w = p.links[2].force_wave;
    assert_eq!((w.offset_n, w.amp_n, w.freq_hz), (10.0, 40.0, 2.0));
    assert_eq!(w.value(0.1).0, 50.0);
    assert_eq!(w.value(0.3).0, -30.0);
}

#[test]
fn four_links_exactly() {
    let i = EXAMPLE.rfind("[[link]]").unwrap();
    let e = err(&EXAMPLE[..i]);
    assert!(e.contains("exactly 4"), "{e}");
}

#[test]
fn wrong_types_and_modes_are_named() {
    let e = err(&with("mode = \"spring\"", "mode = \"springy\""));
    assert!(e.contains("springy"), "{e}");
    let e = err(&with("rate_hz = 400.0", "rate_hz = \"fast\""));
    assert!(e.contains("rate_hz"), "{e}");
}

#[test]
fn a_rest_point_on_the_swim_wave_takes_no_sinusoid_of_its_own() {
    let on_wave = "x0_mm = 0.0\nx0 = \"swim\"\nx0_amp_mm = 0.0\nx0_freq_hz = 0.0";
    let text = with("x0_mm = 0.0\nx0_amp_mm = 4.14\nx0_freq_hz = 1.0", on_wave);
    let c = Config::from_toml(&text, "t.toml").unwrap();
    assert_eq!(c.link[2].x0, RestPoint::Swim);
    let p = crate::daemon::cycle::Params::build(&c).unwrap();
    assert_eq!(p.links[2].spring.rest, RestPoint::Swim);
    for (key, line) in [
        (
            "x0_amp_mm",
            "x0_mm = 0.0\nx0 = \"swim\"\nx0_amp_mm = 4.14\nx0_freq_hz = 0.0",
        ),
        (
            "x0_freq_hz",
            "x0_mm = 0.0\nx0 = \"swim\"\nx0_amp_mm = 0.0\nx0_freq_hz = 1.0",
        ),
    ] {
        let e = err(&with(
            "x0_mm = 0.0\nx0_amp_mm = 4.14\nx0_freq_hz = 1.0",
            line,
        ));
        assert!(e.contains(key) && e.contains("x0 = \"swim\""), "{e}");
    }
    let e = err(&with("x0_mm = 0.0\n", "x0_mm = 0.0\nx0 = \"wave\"\n"));
    assert!(e.contains("own") && e.contains("swim"), "{e}");
}

#[test]
fn a_spring_on_the_swim_wave_must_swing_inside_the_soft_limit() {
    // link 3 on a 30 deg wave: about 15.5 mm of rod travel against the 13 mm soft limit
    let text = with(
        "x0_mm = 0.0\nx0_amp_mm = 4.14\nx0_freq_hz = 1.0",
        "x0 = \"swim\"",
    )
    .replacen(
        "amp_deg = [4.0, 6.0, 0.0, 12.0]",
        "amp_deg = [4.0, 6.0, 30.0, 12.0]",
        1,
    );
    let c = Config::from_toml(&text, "t.toml").unwrap();
    let e = crate::daemon::cycle::Params::build(&c)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("swim.amp_deg[2]") && e.contains("|x0_mm|"),
        "{e}"
    );
}
