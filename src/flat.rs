//! One configuration table read into two structs: `[link.estimates]` holds the hydraulic
//! [`crate::control::model::Estimates`] beside what an identification adds, `[link.ident]` an
//! [`crate::control::excitation::ExcitationConfig`] beside the experiment's own keys.
//!
//! serde's `flatten` cannot refuse unknown keys (it hands every key it does not know to the
//! inner struct, which then ignores it), and refusing them is what every configuration table
//! does. So [`split`] reads the table once, gives each struct the keys it names (asked of its
//! own derived `Deserialize`, so no list of names is kept twice) and refuses a key neither names,
//! listing both structs' keys. Writing flattens with serde's own `flatten`.
//!
//! Configuration loading only (start-up, reload, a command): it allocates.

use serde::de::{DeserializeOwned, Deserializer, Error as _, Visitor};
use serde::Deserialize;

/// The field names `T`'s derived `Deserialize` asks for: serde hands them to
/// `deserialize_struct`, which this deserializer records before it refuses to go on.
pub fn field_names<T: DeserializeOwned>() -> &'static [&'static str] {
    let mut names: &'static [&'static str] = &[];
    let _ = T::deserialize(Probe(&mut names));
    names
}

/// Records the field list serde asks a struct deserializer for; refuses everything.
struct Probe<'a>(&'a mut &'static [&'static str]);

impl<'de> Deserializer<'de> for Probe<'_> {
    type Error = serde::de::value::Error;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Self::Error> {
        Err(Self::Error::custom("field-name probe"))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        fields: &'static [&'static str],
        _visitor: V,
    ) -> Result<V::Value, Self::Error> {
        *self.0 = fields;
        Err(Self::Error::custom("field-name probe"))
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier
        ignored_any
    }
}

/// Read one table into `Own` (the keys it names) and `Inner` (the keys `Inner` names); a key
/// that neither names is refused with both lists, as `deny_unknown_fields` would.
pub fn split<'de, D, Own, Inner>(d: D) -> Result<(Own, Inner), D::Error>
where
    D: Deserializer<'de>,
    Own: DeserializeOwned,
    Inner: DeserializeOwned,
{
    let mut own = toml::Table::deserialize(d)?;
    let (own_keys, inner_keys) = (field_names::<Own>(), field_names::<Inner>());
    if let Some(k) = own
        .keys()
        .find(|k| !own_keys.contains(&k.as_str()) && !inner_keys.contains(&k.as_str()))
    {
        let expected: Vec<String> = inner_keys
            .iter()
            .chain(own_keys)
            .map(|n| format!("`{n}`"))
            .collect();
        return Err(D::Error::custom(format_args!(
            "unknown field `{k}`, expected one of {}",
            expected.join(", ")
        )));
    }
    let inner: toml::Table = inner_keys
        .iter()
        .filter_map(|k| own.remove(*k).map(|v| (k.to_string(), v)))
        .collect();
    let inner = Inner::deserialize(toml::Value::Table(inner)).map_err(D::Error::custom)?;
    let own = Own::deserialize(toml::Value::Table(own)).map_err(D::Error::custom)?;
    Ok((own, inner))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Serialize;

    #[derive(Debug, PartialEq, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        a: f64,
        #[serde(default)]
        b: Option<f64>,
    }

    #[derive(Debug, PartialEq, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    struct Own {
        #[serde(default)]
        c: u32,
    }

    #[derive(Debug, PartialEq, Serialize)]
    struct Both {
        #[serde(flatten)]
        own: Own,
        #[serde(flatten)]
        inner: Inner,
    }

    impl<'de> Deserialize<'de> for Both {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            split(d).map(|(own, inner)| Both { own, inner })
        }
    }

    fn parse(text: &str) -> Result<Both, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    #[test]
    fn field_names_are_what_serde_asks_for() {
        assert_eq!(field_names::<Inner>(), ["a", "b"]);
        assert_eq!(field_names::<Own>(), ["c"]);
    }

    #[test]
    fn each_key_goes_to_the_struct_that_names_it() {
        let b = parse("a = 1.5\nc = 3").unwrap();
        assert_eq!(b.own, Own { c: 3 });
        assert_eq!(b.inner, Inner { a: 1.5, b: None });
    }

    #[test]
    fn an_unknown_key_is_refused_naming_both_structs_keys() {
        let e = parse("a = 1.0\nd = 2.0").unwrap_err();
        assert!(
            e.contains("unknown field `d`, expected one of `a`, `b`, `c`"),
            "{e}"
        );
    }

    #[test]
    fn a_missing_or_mistyped_key_is_named() {
        assert!(parse("c = 1").unwrap_err().contains("missing field `a`"));
        let e = parse("a = \"x\"").unwrap_err();
        assert!(e.contains("invalid type: string \"x\""), "{e}");
    }

    #[test]
    fn writing_flattens_and_reads_back() {
        let b = parse("a = 2.0\nb = 0.5\nc = 7").unwrap();
        let text = toml::to_string(&b).unwrap();
        assert_eq!(parse(&text).unwrap(), b);
        assert!(!text.contains('['), "{text}");
    }
}
