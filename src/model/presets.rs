//! Named plants: `thesis-matlab` (Appendix B's `defcons`, exactly) and `vcuuv` (hardware-like),
//! and loading of a validated plant from TOML (`--plant FILE.toml`).
//!
//! # `vcuuv`: the choices the thesis leaves open
//! - **Piston areas.** Only link 3's is given (`A = 1.11e-4 m^2`, Table 2.5). The other valves
//!   were sized for their links (Table 2.1: Kt falls 10x from link 1 to 4); we scale the areas
//!   with Kt so that every link has the same no-load piston speed `Kt sqrt(Ps) / A`:
//!   `A_n = A_3 Kt_n / Kt_3` = 5.0, 2.5, 1.11, 0.50 cm^2.
//! - **Volumes.** Appendix B's `Vt = 0.02 m^3` is "ballpark" and puts link 3's hydraulic
//!   natural frequency `wh = sqrt(4 Be A^2 / (Vt meff))` at 2.2 rad/s, while every force trace of
//!   chapter 3 shows a ~4 Hz resonance. Taking that resonance as link 3's hydraulic mode
//!   (`wh = 2 pi 4 rad/s`, `meff = 2 I_3 Ka_3 / d_3 = 342 kg`, `Be = 6.89e8 Pa`) gives
//!   `Vt_3 = 4 Be A_3^2 / (meff wh^2) = 1.57e-4 m^3` (157 cm^3). The cylinder itself holds only
//!   `2 A_3 stroke = 3.3 cm^3`; the rest, 154 cm^3, is the two hoses from the valve block in the
//!   hull (about 1.1 m each of 3/8" ID hose). All four links use the same hoses, so
//!   `Vt_n = 2 A_n stroke + V_hose`, which puts links 1, 2 and 4 at about 6.8, 6.9 and 4.9 Hz.
//! - **Friction and drag.** Appendix B's `b = 1000 N s/m` on link 3 (hydraulic mode damping
//!   ratio ~0.06, the lightly damped resonance the vehicle showed), scaled with each link's
//!   effective mass for the others; seal friction from small-bore cylinder practice.
//! - **Valves.** Single-stage servovalves, second order at 60 Hz, damping 0.7, 2 % overlap.
//! - **HPU.** 1200 psi +-50 psi bang-bang, 25 psi/s decay (a 100 psi drop in 4 s), pump
//!   recovery 200 psi/s, a 30 psi spike at pump start decaying in 80 ms, and the draw of the
//!   valves on a 1 L accumulator.
//! - **Integration.** RK4 at 5 substeps per 2.5 ms period (0.5 ms): the stiffest modes (60 Hz
//!   spool, end-stop contact on link 4) stay well inside RK4's stability region, and the spring
//!   scenarios' figures agree with 20 substeps (test `integration_has_converged`).
//! - **Sensors.** Load cell 1 N rms noise, 0.5 N steps; DVRT 5 um rms, 2 um steps; supply
//!   transducer 20 kPa rms, 10 kPa steps.

use std::path::Path;

use thiserror::Error;

use super::chain::TailChain;
use super::contact::Contacts;
use super::hpu::HpuParams;
use super::orifice::OrificeLaw;
use super::plant::{ActuatorParams, LoadParams, PlantParams};
use super::sensors::{Channel, SensorParams};
use super::valve::{SpoolDynamics, ValveParams};
use crate::units::{kt_from_sqrt_psi, psi};
use crate::validate::InvalidParam;

/// Names accepted by [`preset`].
pub const PRESETS: [&str; 2] = ["thesis-matlab", "vcuuv"];

/// Table 2.1, m^3/s/sqrt(psi).
pub const KT_TABLE_2_1: [f64; 4] = [3.60e-6, 1.80e-6, 8.00e-7, 3.60e-7];
/// Table 2.2, Ka in deg/m.
pub const KA_DEG_PER_M: [f64; 4] = [1008.4, 1083.8, 1934.2, 2452.2];
/// Table 2.2, crank arm d in m.
pub const CRANK_M: [f64; 4] = [0.0584, 0.0544, 0.0302, 0.0241];
/// Table 2.5, link 3 piston area, m^2.
pub const A3_M2: f64 = 1.11e-4;
/// Appendix B / Table 2.5 effective bulk modulus, Pa.
pub const BE_PA: f64 = 6.89e8;
/// Cylinder half-stroke on the `vcuuv` preset, m.
pub const STROKE_M: f64 = 0.015;
/// The resonance the vehicle showed on link 3 (chapter 3), Hz.
pub const LINK3_RESONANCE_HZ: f64 = 4.0;

/// Why a plant could not be had.
#[derive(Debug, Error)]
pub enum PlantError {
    /// Neither a preset name nor a readable file.
    #[error("unknown plant '{0}': expected one of {PRESETS:?} or a path to a .toml file")]
    Unknown(String),
    /// The file could not be read.
    #[error("cannot read plant file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a valid plant description.
    #[error("plant file {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The TOML error.
        message: String,
    },
    /// A value is out of range.
    #[error("plant {path}: {source}")]
    Invalid {
        /// The file or preset.
        path: String,
        /// The offending field.
        source: InvalidParam,
    },
}

/// A preset by name, or a TOML file by path (anything ending in `.toml` or naming a file).
pub fn load(name_or_path: &str) -> Result<PlantParams, PlantError> {
    if let Some(p) = preset(name_or_path) {
        return Ok(p);
    }
    let path = Path::new(name_or_path);
    if !(name_or_path.ends_with(".toml") || path.is_file()) {
        return Err(PlantError::Unknown(name_or_path.to_string()));
    }
    let text = crate::files::read_text(path).map_err(|source| PlantError::Io {
        path: name_or_path.to_string(),
        source,
    })?;
    from_toml(&text, name_or_path)
}

/// Parse and validate a plant from TOML text.
pub fn from_toml(text: &str, origin: &str) -> Result<PlantParams, PlantError> {
    let p: PlantParams = toml::from_str(text).map_err(|e| PlantError::Parse {
        path: origin.to_string(),
        message: crate::validate::clip(e.to_string(), 400),
    })?;
    p.validate().map_err(|source| PlantError::Invalid {
        path: origin.to_string(),
        source,
    })?;
    Ok(p)
}

/// A preset by name.
pub fn preset(name: &str) -> Option<PlantParams> {
    match name {
        "thesis-matlab" => Some(thesis_matlab()),
        "vcuuv" => Some(vcuuv()),
        _ => None,
    }
}

fn ka_rad(n: usize) -> f64 {
    KA_DEG_PER_M[n].to_radians()
}

/// Appendix B `defcons`, exactly: link 3 against `Meff = 2 Itot Ka / d` with `b = 1000`,
/// `Kt = 8.0e-7 * 1.2e-2`, `Ps = 8.27e6`, `Vt = 0.02`, `Be = 6.89e8`, the orifice law 4.2,
/// ideal spool, no noise, no stops. Links 1, 2 and 4 are present only as idle independent
/// masses built the same way (the thesis scenarios never command them).
pub fn thesis_matlab() -> PlantParams {
    // Appendix B: "Itot = 0.153; Ka = 1934*pi/180; Meff = 2*(Itot*Ka/d)"
    let itot = [3.67, 0.814, 0.153, 0.0134];
    let ka = |n: usize| {
        if n == 2 {
            1934.0 * std::f64::consts::PI / 180.0
        } else {
            ka_rad(n)
        }
    };
    let links = std::array::from_fn(|n| ActuatorParams {
        area_m2: A3_M2 * KT_TABLE_2_1[n] / KT_TABLE_2_1[2],
        volume_m3: 0.02,
        bulk_modulus_pa: BE_PA,
        valve: ValveParams {
            kt: KT_TABLE_2_1[n] * 1.2e-2,
            dead_zone: 0.0,
            dynamics: SpoolDynamics::Ideal,
        },
        ka_rad_per_m: ka(n),
        crank_m: CRANK_M[n],
        seal_viscous_n_s_per_m: 0.0,
        seal_coulomb_n: 0.0,
        load_viscous_n_s_per_m: 1000.0,
        stroke_m: None,
        leakage_m3_s_per_pa: 0.0,
    });
    PlantParams {
        name: "thesis-matlab".into(),
        orifice_law: OrificeLaw::Symmetric,
        p_reg_pa: 1.0e3,
        substeps: 10,
        end_stop_stiffness_n_per_m: 0.0,
        end_stop_damping_n_s_per_m: 0.0,
        links,
        load: LoadParams::Independent {
            meff_kg: std::array::from_fn(|n| 2.0 * itot[n] * ka(n) / CRANK_M[n]),
        },
        hpu: HpuParams::Constant { ps_pa: 8.27e6 },
        sensors: SensorParams::IDEAL,
        contacts: Contacts::default(),
    }
}

/// Hose volume that puts link 3's hydraulic mode at [`LINK3_RESONANCE_HZ`] (module docs).
pub fn vcuuv_hose_volume_m3() -> f64 {
    let chain = TailChain::table_2_3();
    let meff3 = chain.aft_inertia(2) * chain.added_mass_factor * ka_rad(2) / CRANK_M[2];
    let wh = std::f64::consts::TAU * LINK3_RESONANCE_HZ;
    4.0 * BE_PA * A3_M2 * A3_M2 / (meff3 * wh * wh) - 2.0 * A3_M2 * STROKE_M
}

/// The hardware-like plant: four coupled links, Table 2.1 valves, 1200 psi bang-bang HPU,
/// spool dynamics, dead zone and sensor noise (see the module docs for the derivations).
pub fn vcuuv() -> PlantParams {
    let hose = vcuuv_hose_volume_m3();
    let links = std::array::from_fn(|n| vcuuv_link(n, hose));
    PlantParams {
        name: "vcuuv".into(),
        orifice_law: OrificeLaw::Full,
        p_reg_pa: 5.0e4,
        substeps: 5,
        end_stop_stiffness_n_per_m: 2.0e7,
        end_stop_damping_n_s_per_m: 2.0e4,
        links,
        load: LoadParams::Chain {
            chain: TailChain::table_2_3(),
        },
        hpu: vcuuv_hpu(),
        sensors: vcuuv_sensors(),
        contacts: Contacts::default(),
    }
}

/// `vcuuv`'s link `n` (0-based) on hoses of `hose` m^3: area scaled with Kt, Table 2.1 valve,
/// friction and drag scaled from link 3's.
fn vcuuv_link(n: usize, hose: f64) -> ActuatorParams {
    let load_b = [6000.0, 1700.0, 1000.0, 150.0];
    let coulomb = [30.0, 20.0, 10.0, 6.0];
    let area = A3_M2 * KT_TABLE_2_1[n] / KT_TABLE_2_1[2];
    ActuatorParams {
        area_m2: area,
        volume_m3: 2.0 * area * STROKE_M + hose,
        bulk_modulus_pa: BE_PA,
        valve: ValveParams {
            kt: kt_from_sqrt_psi(KT_TABLE_2_1[n]),
            dead_zone: 0.02,
            dynamics: SpoolDynamics::SecondOrder {
                bandwidth_hz: 60.0,
                damping: 0.7,
            },
        },
        ka_rad_per_m: ka_rad(n),
        crank_m: CRANK_M[n],
        seal_viscous_n_s_per_m: 100.0 * area / A3_M2,
        seal_coulomb_n: coulomb[n],
        load_viscous_n_s_per_m: load_b[n],
        stroke_m: Some(STROKE_M),
        leakage_m3_s_per_pa: 1.0e-14,
    }
}

/// `vcuuv`'s HPU: 1200 psi +-50 psi bang-bang on a 1 L accumulator.
fn vcuuv_hpu() -> HpuParams {
    let ps = psi(1200.0);
    HpuParams::BangBang {
        setpoint_pa: ps,
        band_pa: psi(50.0),
        pump_rate_pa_s: psi(200.0),
        decay_pa_s: psi(25.0),
        drop_pa_per_m3: ps / 1.0e-3,
        transient_pa: psi(30.0),
        transient_tau_s: 0.08,
    }
}

/// `vcuuv`'s sensor noise and resolution: load cell, DVRT, supply transducer.
fn vcuuv_sensors() -> SensorParams {
    SensorParams {
        force: Channel {
            noise_std: 1.0,
            lsb: 0.5,
        },
        position: Channel {
            noise_std: 5.0e-6,
            lsb: 2.0e-6,
        },
        supply: Channel {
            noise_std: 2.0e4,
            lsb: 1.0e4,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_matlab_is_defcons() {
        let p = thesis_matlab();
        p.validate().unwrap();
        // Appendix B: "Meff = 2*(Itot*Ka/d); % Effective mass of water/tail (kg)" = 342
        assert!((p.meff(2) - 342.0).abs() < 0.5, "{}", p.meff(2));
        assert_eq!(p.links[2].valve.kt, 9.6e-9);
        assert_eq!(p.hpu.nominal_pa(), 8.27e6);
        // the "ballpark" Vt gives ~2.2 rad/s
        let wh = p.links[2].hydraulic_wn(p.meff(2));
        assert!((wh - 2.2).abs() < 0.1, "{wh}");
    }

    #[test]
    fn vcuuv_link3_resonates_at_4_hz() {
        let p = vcuuv();
        p.validate().unwrap();
        let meff3 = p.meff(2);
        assert!((meff3 - 342.0).abs() < 5.0, "{meff3}");
        let f = p.links[2].hydraulic_wn(meff3) / std::f64::consts::TAU;
        assert!((f - 4.0).abs() < 1e-9, "{f}");
        assert!((p.links[2].volume_m3 - 1.57e-4).abs() < 0.01e-4);
    }

    #[test]
    fn toml_round_trip_and_field_named_errors() {
        let text = toml::to_string(&vcuuv()).unwrap();
        assert_eq!(from_toml(&text, "x").unwrap(), vcuuv());
        let bad = text.replacen("area_m2 = ", "area_m2 = -", 1);
        let e = from_toml(&bad, "bad.toml").unwrap_err().to_string();
        assert!(e.contains("links[0].area_m2"), "{e}");
        let unknown = format!("bogus = 1\n{text}");
        assert!(from_toml(&unknown, "u.toml")
            .unwrap_err()
            .to_string()
            .contains("bogus"));
        assert!(matches!(load("nope"), Err(PlantError::Unknown(_))));
    }
}
