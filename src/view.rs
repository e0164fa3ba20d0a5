//! Human and JSON views of a [`CycleState`] for finctl: the raw sample plus the names of its
//! codes (mode, controller, fault, daemon state) from the contract's one table
//! ([`crate::contract`]).

use serde_json::{json, Value};

use crate::ipc::CycleState;

pub use crate::contract::{controller_name, fault_name, mode_name, state_name};

/// The sample as JSON, with names beside the codes.
pub fn to_json(s: &CycleState) -> Value {
    let mut v = serde_json::to_value(s).unwrap_or(Value::Null);
    v["state_name"] = json!(state_name(s.state));
    if let Some(links) = v["links"].as_array_mut() {
        for (l, raw) in links.iter_mut().zip(&s.links) {
            l["mode_name"] = json!(mode_name(raw.mode));
            l["controller_name"] = json!(controller_name(raw.controller));
            l["fault_name"] = json!(fault_name(raw.fault));
            l["ident"]["status_name"] =
                json!(crate::contract::IdentStatus::from_code(raw.ident.status)
                    .map_or("?", |s| s.name()));
        }
    }
    v
}

/// What a link was told, in the operator's units (mm, deg), by its mode.
pub fn setpoint_text(l: &crate::ipc::LinkSample, swim_freq_hz: f64) -> String {
    let sp = &l.setpoint;
    match l.mode {
        1 => format!(
            "swim {:.1} deg at {:.2} Hz, phase {:.0} deg, offset {:.2} mm",
            sp.swim_amp_rad.to_degrees(),
            swim_freq_hz,
            sp.swim_phase_rad.to_degrees(),
            sp.position_m * 1e3
        ),
        2 => format!("force {:.1} N", sp.force_n),
        4 => {
            let i = &l.ident;
            format!(
                "{} {:.1} of {:.1} s, holding {:.2} mm, excitation {:+.3} at gain {:.2} ({})",
                crate::control::excitation::Signal::ALL
                    .get(usize::from(i.signal))
                    .map_or("?", |k| k.name()),
                i.elapsed_s,
                i.duration_s,
                i.hold_m * 1e3,
                i.excitation,
                i.gain,
                crate::contract::IdentStatus::from_code(i.status).map_or("?", |s| s.name())
            )
        }
        3 => format!(
            "Ks {:.0} N/m, x0 {:.2} mm + {:.2} mm at {:.2} Hz",
            sp.ks_n_per_m,
            sp.x0_m * 1e3,
            sp.x0_amp_m * 1e3,
            sp.x0_freq_hz
        ),
        _ => "-".into(),
    }
}

/// A short multi-line status for a terminal.
pub fn to_text(s: &CycleState) -> String {
    let mut out = format!(
        "finforced: {} at cycle {}, supply {:.2} MPa, e-stop {}, overruns {}, configuration \
         generation {}\n",
        state_name(s.state),
        s.cycle,
        s.supply_pa / 1e6,
        if s.estop == 1 { "LATCHED" } else { "no" },
        s.overruns,
        s.generation
    );
    out.push_str(
        "link  mode      controller    force N  pos mm   ref        u       fault            \
         setpoint\n",
    );
    for (n, l) in s.links.iter().enumerate() {
        out.push_str(&format!(
            "{:<5} {:<9} {:<13} {:>8.1} {:>6.2} {:>9.2} {:>7.3}  {:<16} {}\n",
            n + 1,
            mode_name(l.mode),
            controller_name(l.controller),
            l.force_n,
            l.position_m * 1e3,
            if l.mode == 1 {
                l.reference * 1e3
            } else {
                l.reference
            },
            l.u,
            fault_name(l.fault).unwrap_or("-"),
            setpoint_text(l, s.swim_freq_hz)
        ));
    }
    out.push_str(&contact_text(s));
    out
}

/// The contact line: which links are in contact, or each link's estimate against its
/// threshold.
pub fn contact_text(s: &CycleState) -> String {
    let latched: Vec<String> = (0..s.links.len())
        .filter(|&n| s.links[n].contact.latched == 1)
        .map(|n| (n + 1).to_string())
        .collect();
    let est = s
        .links
        .iter()
        .map(|l| format!("{:.0}/{:.0}", l.contact.force_n, l.contact.threshold_n))
        .collect::<Vec<_>>()
        .join("  ");
    if latched.is_empty() {
        format!("contact: none (estimate/threshold N at each rod: {est})\n")
    } else {
        format!(
            "contact: LATCHED on link {} (estimate/threshold N: {est}); `finctl reset` resumes\n",
            latched.join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::FaultCode;

    #[test]
    fn names_beside_codes() {
        let mut s = CycleState {
            state: 2,
            ..CycleState::default()
        };
        s.links[2].mode = 3;
        s.links[2].fault = FaultCode::BadCrc as u8;
        let v = to_json(&s);
        assert_eq!(v["state_name"], "fault");
        assert_eq!(v["links"][2]["mode_name"], "spring");
        assert_eq!(v["links"][2]["fault_name"], "bad-crc");
        assert_eq!(v["links"][0]["fault_name"], Value::Null);
        assert!(to_text(&s).contains("bad-crc"));
        s.links[2].setpoint.ks_n_per_m = 35_000.0;
        s.links[2].setpoint.x0_amp_m = 2e-3;
        assert!(to_text(&s).contains("Ks 35000 N/m, x0 0.00 mm + 2.00 mm"));
        s.links[1].mode = 4;
        s.links[1].ident.status = 1;
        s.links[1].ident.elapsed_s = 3.25;
        s.links[1].ident.duration_s = 20.0;
        assert!(
            to_text(&s).contains("chirp 3.2 of 20.0 s"),
            "{}",
            to_text(&s)
        );
        assert_eq!(to_json(&s)["links"][1]["ident"]["status_name"], "running");
        assert!(to_text(&s).contains("contact: none"), "{}", to_text(&s));
        s.links[3].contact.latched = 1;
        s.links[3].contact.force_n = 81.0;
        s.links[3].contact.threshold_n = 30.0;
        assert!(
            to_text(&s).contains(
                "contact: LATCHED on link 4 (estimate/threshold N: 0/0  0/0  0/0  81/30)"
            ),
            "{}",
            to_text(&s)
        );
        assert_eq!(to_json(&s)["links"][3]["contact"]["latched"], 1);
    }
}
