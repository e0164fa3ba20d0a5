//! The `[contact]` keys: when a link is in contact with something (`control::contact`).
//!
//! Each link's threshold is on its external force at the rod, N, the units of its load cell.
//! The defaults are 1.5 times the largest estimate of four hours of the example's wave swum
//! with the vcuuv plant's sensor noise (1 and 2 Hz, nominal estimates and Be -50 %, Kt -30 %),
//! rounded up to 5 N; `tools/contact-report` measures them again and says where the rule and
//! these differ (docs/contact.md). A quieter or noisier vehicle wants its own.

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
}

/// The smallest threshold accepted, N: below the estimate's noise every cycle is a contact.
pub const MIN_THRESHOLD_N: f64 = 5.0;

fn d_threshold() -> [f64; N_LINKS] {
    [60.0, 45.0, 45.0, 30.0]
}
fn d_cycles() -> u32 {
    1
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            threshold_n: d_threshold(),
            cycles: d_cycles(),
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
        in_range("contact.cycles", f64::from(self.cycles), 1.0, 400.0)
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
    }

    #[test]
    fn a_config_names_an_unknown_key() {
        let e = toml::from_str::<ContactConfig>("threshold = 3").unwrap_err();
        assert!(e.to_string().contains("threshold"), "{e}");
        let c: ContactConfig = toml::from_str("cycles = 3").unwrap();
        assert_eq!(c.threshold_n, d_threshold());
    }
}
