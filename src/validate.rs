//! Parameter validation shared by every configuration type.
//!
//! Configuration is parsed with serde (`deny_unknown_fields`) and then validated whole; a bad
//! value is rejected with the dotted path of its field and the allowed range, never clamped.
//! This runs at start-up or on reload only, so it may allocate.

use thiserror::Error;

/// A configuration value outside its allowed range.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field} = {value}: must be {allowed}")]
pub struct InvalidParam {
    /// Dotted path of the offending field, e.g. `links[2].area_m2`.
    pub field: String,
    /// The rejected value, as written.
    pub value: String,
    /// The allowed range or set, in words.
    pub allowed: String,
}

/// The most of a rejected value an error repeats, characters.
const SHOWN_CHARS: usize = 64;

/// `value`, or its first [`SHOWN_CHARS`] characters and its length when it is longer.
fn shown(value: String) -> String {
    clip(value, SHOWN_CHARS)
}

/// `text`, or its first `max` characters and its length when it is longer: what a message
/// repeats of a user's input (a parser's quoted line, a value) stays readable.
pub fn clip(text: String, max: usize) -> String {
    match text.char_indices().nth(max) {
        None => text,
        Some((cut, _)) => format!("{}... ({} bytes)", &text[..cut], text.len()),
    }
}

impl InvalidParam {
    /// A new error for `field`; a long value is shown by its start and its length.
    pub fn new(field: impl Into<String>, value: impl ToString, allowed: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            value: shown(value.to_string()),
            allowed: allowed.into(),
        }
    }

    /// The same error with `prefix.` put before its field.
    pub fn within(mut self, prefix: &str) -> Self {
        self.field = format!("{prefix}.{}", self.field);
        self
    }

    /// The field of link `n` (0-based), named as operators count them: `link 3: ks_n_per_m`
    /// for the third `[[link]]`.
    pub fn within_link(mut self, n: usize) -> Self {
        self.field = format!("link {}: {}", n + 1, self.field);
        self
    }
}

/// A bound as people write it: `13`, `0.25`, `100000`; exponent form only for the very small
/// or very large (`1e-9`, `2.5e10`).
pub fn num(x: f64) -> String {
    if x == 0.0 || (1e-4..1e7).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// `value` must be finite and lie in `[lo, hi]`.
pub fn in_range(field: &str, value: f64, lo: f64, hi: f64) -> Result<(), InvalidParam> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(InvalidParam::new(
            field,
            value,
            format!("in [{}, {}]", num(lo), num(hi)),
        ))
    }
}

/// `value` must be finite and strictly positive, and at most `hi`.
pub fn positive(field: &str, value: f64, hi: f64) -> Result<(), InvalidParam> {
    if value.is_finite() && value > 0.0 && value <= hi {
        Ok(())
    } else {
        Err(InvalidParam::new(
            field,
            value,
            format!("in (0, {}]", num(hi)),
        ))
    }
}

/// `value` must be finite and not negative, and at most `hi`.
pub fn non_negative(field: &str, value: f64, hi: f64) -> Result<(), InvalidParam> {
    in_range(field, value, 0.0, hi)
}

/// Serde `deserialize_with` for a fixed-length array: exactly `N` elements, or an error naming
/// the count (serde's own array impl takes the first `N` of a longer list silently).
pub fn exact_array<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    use serde::de::Error as _;
    let v: Vec<T> = serde::Deserialize::deserialize(d)?;
    let len = v.len();
    v.try_into()
        .map_err(|_| D::Error::invalid_length(len, &format!("exactly {N} values").as_str()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_value_is_shown_by_its_start_and_length() {
        let e = InvalidParam::new("interface", "x".repeat(1 << 20), "short");
        assert!(e.to_string().len() < 200, "{e}");
        assert!(e.value.ends_with("... (1048576 bytes)"), "{}", e.value);
        assert_eq!(
            InvalidParam::new("a", "é".repeat(64), "b").value,
            "é".repeat(64)
        );
    }

    #[test]
    fn names_field_and_range() {
        let e = positive("links[2].area_m2", -1.0, 1.0).unwrap_err();
        assert_eq!(e.field, "links[2].area_m2");
        assert!(
            e.to_string()
                .contains("links[2].area_m2 = -1: must be in (0, 1]"),
            "{e}"
        );
        assert!(positive("x", f64::NAN, 1.0).is_err());
        assert_eq!(
            in_range("x0_mm", 20.0, -13.0, 13.0).unwrap_err().allowed,
            "in [-13, 13]"
        );
        assert_eq!(num(1e5), "100000");
        assert_eq!(num(0.25), "0.25");
        assert_eq!(num(1e-9), "1e-9");
        assert_eq!(num(2.5e10), "2.5e10");
        assert!(in_range("x", 0.5, 0.0, 1.0).is_ok());
        assert_eq!(
            positive("a", 0.0, 1.0).unwrap_err().within("p").field,
            "p.a"
        );
    }
}
