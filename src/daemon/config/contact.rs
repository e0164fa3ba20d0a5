//! The `[contact]` keys: when a link is in contact with something (`control::contact`).
//!
//! Each link's threshold is on its external force at the rod, N, the units of its load cell.
//! The defaults are 1.5 times the largest estimate of four hours of the example's wave swum
//! with the vcuuv plant's sensor noise (1 and 2 Hz, nominal estimates and Be -50 %, Kt -30 %),
//! rounded up to 5 N; `tools/contact-report` measures them again and says where the rule and
//! these differ (docs/contact.md). A quieter or noisier vehicle wants its own.
//!
//! The reflex is per link, for the link found in contact: `give` (a soft virtual spring
//! around where the rod is, its force within `give_force_n`, ramped in bumplessly), `hold` (a
//! stiff spring there, `safety.ks_max_n_per_m`, within the link's own force limit), `neutral`
//! (valve neutral) or `report` (nothing but the event). The other links hold as `hold` does,
//! or swim on (`others`). The contact is latched until a reset of the link, or until it has
//! been clear for `clear_after_s`; then every link returns to its configured mode bumplessly.

use serde::{Deserialize, Serialize};

use crate::model::N_LINKS;
use crate::validate::{exact_array, in_range, InvalidParam};

/// Contact detection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactConfig {
    /// Per link, hull to fin: the external force at the rod beyond which it is in contact, N.
    #[serde(default = "d_threshold", deserialize_with = "exact_array")]
    pub threshold_n: [f64; N_LINKS],
    /// Consecutive cycles beyond the threshold that declare a contact.
    #[serde(default = "d_cycles")]
    pub cycles: u32,
    /// Per link, what the link found in contact does: give, hold, neutral or report.
    #[serde(default = "d_reflex", deserialize_with = "exact_array")]
    pub reflex: [Reflex; N_LINKS],
    /// What the other links do meanwhile: hold (where they are) or swim (on as configured).
    #[serde(default)]
    pub others: Others,
    /// Per link: the `give` spring's stiffness, N/m at the rod.
    #[serde(default = "d_give_ks", deserialize_with = "exact_array")]
    pub give_ks_n_per_m: [f64; N_LINKS],
    /// Per link: the most force the `give` spring pushes with, N at the rod.
    #[serde(default = "d_give_force", deserialize_with = "exact_array")]
    pub give_force_n: [f64; N_LINKS],
    /// Resume by itself once the contact has been clear (every estimate within its threshold)
    /// for this long, s; 0: only a reset resumes.
    #[serde(default)]
    pub clear_after_s: f64,
}

/// What the link in contact does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Reflex {
    /// A soft virtual spring around where the rod is, its force within `give_force_n`.
    #[default]
    Give,
    /// A stiff spring around where the rod is.
    Hold,
    /// Valve neutral.
    Neutral,
    /// Nothing: the event alone.
    Report,
}

/// What the links not in contact do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Others {
    /// Hold where they are (a stiff spring).
    #[default]
    Hold,
    /// Swim on as configured.
    Swim,
}

/// The smallest threshold accepted, N: below the estimate's noise every cycle is a contact.
pub const MIN_THRESHOLD_N: f64 = 5.0;

fn d_threshold() -> [f64; N_LINKS] {
    [60.0, 70.0, 65.0, 45.0]
}
fn d_cycles() -> u32 {
    1
}
fn d_reflex() -> [Reflex; N_LINKS] {
    [Reflex::Give; N_LINKS]
}
fn d_give_ks() -> [f64; N_LINKS] {
    [2000.0; N_LINKS]
}
fn d_give_force() -> [f64; N_LINKS] {
    d_threshold()
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            threshold_n: d_threshold(),
            cycles: d_cycles(),
            reflex: d_reflex(),
            others: Others::default(),
            give_ks_n_per_m: d_give_ks(),
            give_force_n: d_give_force(),
            clear_after_s: 0.0,
        }
    }
}

impl ContactConfig {
    /// Check every key; the error names it (`contact.threshold_n[3]`).
    pub fn validate(&self) -> Result<(), InvalidParam> {
        for (n, t) in self.threshold_n.iter().enumerate() {
            in_range(
                &format!("contact.threshold_n[{n}]"),
                *t,
                MIN_THRESHOLD_N,
                1.0e5,
            )?;
        }
        in_range("contact.cycles", f64::from(self.cycles), 1.0, 400.0)?;
        for n in 0..N_LINKS {
            in_range(
                &format!("contact.give_ks_n_per_m[{n}]"),
                self.give_ks_n_per_m[n],
                0.0,
                1.0e6,
            )?;
            in_range(
                &format!("contact.give_force_n[{n}]"),
                self.give_force_n[n],
                1.0,
                1.0e5,
            )?;
        }
        in_range("contact.clear_after_s", self.clear_after_s, 0.0, 3600.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_and_cycles_are_checked_by_name() {
        assert!(ContactConfig::default().validate().is_ok());
        let mut c = ContactConfig::default();
        c.threshold_n[3] = 1.0;
        assert_eq!(c.validate().unwrap_err().field, "contact.threshold_n[3]");
        c.threshold_n[3] = f64::NAN;
        assert_eq!(c.validate().unwrap_err().field, "contact.threshold_n[3]");
        let c = ContactConfig {
            cycles: 0,
            ..ContactConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().field, "contact.cycles");
        let mut c = ContactConfig::default();
        c.give_force_n[1] = 0.0;
        assert_eq!(c.validate().unwrap_err().field, "contact.give_force_n[1]");
        let c = ContactConfig {
            clear_after_s: -1.0,
            ..ContactConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().field, "contact.clear_after_s");
    }

    #[test]
    fn a_config_names_an_unknown_key() {
        let e = toml::from_str::<ContactConfig>("threshold = 3").unwrap_err();
        assert!(e.to_string().contains("threshold"), "{e}");
        let c: ContactConfig = toml::from_str("cycles = 3").unwrap();
        assert_eq!(c.threshold_n, d_threshold());
        let c: ContactConfig =
            toml::from_str(r#"reflex = ["give", "hold", "neutral", "report"]"#).unwrap();
        assert_eq!(c.reflex[2], Reflex::Neutral);
        let e =
            toml::from_str::<ContactConfig>(r#"reflex = ["give", "hold", "neutral"]"#).unwrap_err();
        assert!(e.to_string().contains('4'), "{e}");
        let e = toml::from_str::<ContactConfig>(r#"others = "stop""#).unwrap_err();
        assert!(e.to_string().contains("hold"), "{e}");
    }
}
