//! The configuration and fault reference (`docs/reference.md`, `finforced --reference`),
//! generated from the code so that it cannot drift: every key of `finforced.toml` with its
//! description (the field's doc comment, read from the source compiled into this binary), its
//! default (what the parser fills in when the key is left out) and the values it accepts (found
//! by asking the configuration's own parser, validator and [`Params::build`] on the annotated
//! example: ranges that depend on other keys are those of the example); then every fault code
//! with what it means and what to do.
//!
//! Off the control path: it allocates freely and takes a few seconds.

use std::fmt::Write as _;

use toml::Value;

use super::config::{Config, EXAMPLE_TOML};
use super::params::Params;
use crate::contract::FaultCode;

/// The sources whose doc comments describe the keys: (table, struct, file text).
const SECTIONS: [(&str, &str, &str); 9] = [
    ("", "Config", include_str!("config/mod.rs")),
    ("rt", "RtConfig", include_str!("config/mod.rs")),
    ("safety", "SafetyConfig", include_str!("config/mod.rs")),
    ("faults", "FaultConfig", include_str!("config/mod.rs")),
    (
        "contact",
        "ContactConfig",
        include_str!("config/contact.rs"),
    ),
    ("swim", "SwimParams", include_str!("../control/swim.rs")),
    ("link", "LinkConfig", include_str!("config/mod.rs")),
    (
        "link.estimates",
        "LinkEstimates",
        include_str!("../control/model.rs"),
    ),
    ("link.ident", "IdentConfig", include_str!("ident.rs")),
];

/// Structs whose keys sit flat in the table of the field that holds them (`#[serde(flatten)]`,
/// [`crate::flat`]): (struct, file text).
const FLATTENED: [(&str, &str); 3] = [
    ("ExcitationConfig", include_str!("../control/excitation.rs")),
    ("Estimates", include_str!("../control/model.rs")),
    ("Identified", include_str!("../control/model.rs")),
];

/// The link the per-link keys are probed on: the example's spring link (link 3).
const PROBE_LINK: usize = 2;

/// One field of a configuration struct, as its source declares it.
#[derive(Debug, Clone, PartialEq)]
struct Field {
    name: String,
    ty: String,
    doc: String,
}

/// The items of the block that opens with `head` in `src` (a struct's fields, an enum's
/// variants), in order, each line after its doc comment handed to `item` with that comment.
fn documented<T>(src: &str, head: &str, mut item: impl FnMut(&str, String) -> Option<T>) -> Vec<T> {
    let Some(start) = src.find(head) else {
        return vec![];
    };
    let mut out = vec![];
    let mut doc = String::new();
    for line in src[start + head.len()..].lines() {
        let l = line.trim();
        if l == "}" {
            break;
        }
        if let Some(d) = l.strip_prefix("///") {
            if !doc.is_empty() {
                doc.push(' ');
            }
            doc.push_str(d.trim());
        } else if !l.starts_with("#[") && !l.is_empty() {
            out.extend(item(l, std::mem::take(&mut doc)));
        }
    }
    out
}

/// The fields of `pub struct NAME` in `src`, in order, with their doc comments.
fn fields(src: &str, name: &str) -> Vec<Field> {
    documented(src, &format!("pub struct {name} {{"), |l, doc| {
        let (n, ty) = l.strip_prefix("pub ")?.split_once(':')?;
        Some(Field {
            name: n.trim().to_string(),
            ty: ty.trim().trim_end_matches(',').to_string(),
            doc,
        })
    })
}

/// The keys of `pub struct NAME` in `src`: its fields, a flattened one's in its place.
fn keys(src: &str, name: &str) -> Vec<Field> {
    fields(src, name)
        .into_iter()
        .flat_map(|f| match FLATTENED.iter().find(|(ty, _)| *ty == f.ty) {
            Some((ty, inner)) => keys(inner, ty),
            None => vec![f],
        })
        .collect()
}

/// The example as a TOML tree, with empty `ident` and (the nominal) `estimates` tables on the
/// probed link so that their keys can be probed too.
fn base() -> Value {
    let mut v: Value = toml::from_str(EXAMPLE_TOML).expect("the example parses");
    if let Some(l) = v
        .get_mut("link")
        .and_then(|l| l.get_mut(PROBE_LINK))
        .and_then(Value::as_table_mut)
    {
        l.insert("ident".into(), Value::Table(Default::default()));
        // a force wave's amplitude is probed on a wave that has a frequency
        l.insert("force_freq_hz".into(), Value::Float(1.0));
    }
    v
}

/// The table `table` of the tree (a `[[link]]` array: the probed link's).
fn slot<'a>(v: &'a mut Value, table: &str) -> Option<&'a mut toml::Table> {
    let mut t = v.as_table_mut()?;
    for part in table.split('.').filter(|p| !p.is_empty()) {
        let next = t.get_mut(part)?;
        t = match next {
            Value::Array(a) => a.get_mut(PROBE_LINK)?.as_table_mut()?,
            other => other.as_table_mut()?,
        };
    }
    Some(t)
}

/// What the parser, the validator and the parameter build say of the tree.
fn verdict(v: &Value) -> Result<Config, String> {
    let text = toml::to_string(v).map_err(|e| e.to_string())?;
    let cfg = Config::from_toml(&text, "probe").map_err(|e| e.to_string())?;
    Params::build(&cfg).map_err(|e| e.to_string())?;
    Ok(cfg)
}

fn with(v: &Value, table: &str, key: &str, x: Option<Value>) -> Value {
    let mut v = v.clone();
    if let Some(t) = slot(&mut v, table) {
        match x {
            Some(x) => t.insert(key.into(), x),
            None => t.remove(key),
        };
    }
    v
}

/// The value the parser fills in for a left-out key, or why it cannot be left out.
fn default_of(v: &Value, table: &str, key: &str) -> String {
    let without = with(v, table, key, None);
    let text = toml::to_string(&without).unwrap_or_default();
    match toml::from_str::<Config>(&text) {
        Err(e) if e.to_string().contains("missing field") => "required".into(),
        Err(e) => format!(
            "(does not parse without it: {})",
            first_line(&e.to_string())
        ),
        Ok(cfg) => {
            let tree = Value::try_from(&cfg).unwrap_or(Value::Table(Default::default()));
            let mut tree = tree;
            match slot(&mut tree, table).and_then(|t| t.get(key).cloned()) {
                Some(x) => format!("`{}`", show(&x)),
                None => "none".into(),
            }
        }
    }
}

fn first_line(s: &str) -> &str {
    s.lines().next().unwrap_or(s).trim()
}

fn show(x: &Value) -> String {
    match x {
        Value::String(s) => format!("\"{s}\""),
        other => other.to_string(),
    }
}

/// The accepted values of a key, asked of the code.
fn accepted(v: &Value, table: &str, f: &Field) -> String {
    let mut probe = v.clone();
    let current = slot(&mut probe, table).and_then(|t| t.get(&f.name).cloned());
    let ty = f.ty.as_str();
    if ty == "bool" {
        return "`true` or `false`".into();
    }
    if ty.starts_with("[f64") {
        return numeric_range(v, table, &f.name, true, current.as_ref())
            .map_or_else(|| "numbers".into(), |r| format!("each {r}"));
    }
    if matches!(ty, "f64" | "Option<f64>") {
        return numeric_range(v, table, &f.name, false, current.as_ref())
            .unwrap_or_else(|| "a number".into());
    }
    if matches!(ty, "u8" | "u32" | "u64" | "usize" | "Option<usize>") {
        return integer_range(v, table, &f.name).unwrap_or_else(|| "a whole number".into());
    }
    if ty == "String" {
        return "text".into();
    }
    match variants(v, table, &f.name) {
        Some(vs) => vs,
        None => format!("see the description (`{ty}`)"),
    }
}

/// `one of "a", "b"` from the parser's refusal of an unknown word.
fn variants(v: &Value, table: &str, key: &str) -> Option<String> {
    let probe = with(v, table, key, Some(Value::String("?".into())));
    let e = verdict(&probe).err()?;
    let i = e.find("expected ")? + "expected ".len();
    let list = e[i..].split(['\n', '|']).next()?.trim();
    // a key read through a flattened table is named after the list
    let list = list.split(" in `").next().unwrap_or(list);
    let list = list
        .strip_prefix("one of ")
        .unwrap_or(list)
        .replace(" or ", ", ");
    Some(format!("one of {}", list.replace('`', "\"")))
}

fn accepts_f(v: &Value, table: &str, key: &str, array: bool, x: f64) -> bool {
    let val = if array {
        Value::Array(vec![Value::Float(x); 4])
    } else {
        Value::Float(x)
    };
    verdict(&with(v, table, key, Some(val))).is_ok()
}

/// `lo..=hi` (or one-sided) of a numeric key, from an accepted start; `None` when the
/// example's value is not itself a plain number the probe can move.
fn numeric_range(
    v: &Value,
    table: &str,
    key: &str,
    array: bool,
    current: Option<&Value>,
) -> Option<String> {
    let start = match current {
        Some(Value::Float(x)) => *x,
        Some(Value::Integer(i)) => *i as f64,
        Some(Value::Array(a)) => a.first().and_then(Value::as_float).unwrap_or(0.0),
        _ => [1.0, 0.0, 0.5, 10.0]
            .into_iter()
            .find(|&x| accepts_f(v, table, key, array, x))?,
    };
    if !accepts_f(v, table, key, array, start) {
        return None;
    }
    let edge = |far: f64| -> Option<f64> {
        if accepts_f(v, table, key, array, far) {
            return None;
        }
        let (mut ok, mut bad) = (start, far);
        for _ in 0..60 {
            let mid = 0.5 * (ok + bad);
            if accepts_f(v, table, key, array, mid) {
                ok = mid;
            } else {
                bad = mid;
            }
        }
        Some(nice(ok, bad))
    };
    let bound = |b: Option<f64>, below: bool| -> Option<String> {
        let b = b?;
        let inclusive = accepts_f(v, table, key, array, b);
        Some(match (below, inclusive) {
            (true, true) => format!("≥ {}", num(b)),
            (true, false) => format!("> {}", num(b)),
            (false, true) => format!("≤ {}", num(b)),
            (false, false) => format!("< {}", num(b)),
        })
    };
    let lo = bound(edge(-1.0e9), true);
    let hi = bound(edge(1.0e9), false);
    Some(match (lo, hi) {
        (Some(l), Some(h)) => format!("{l} and {h}"),
        (Some(l), None) => l,
        (None, Some(h)) => h,
        (None, None) => "any number".into(),
    })
}

/// The shortest decimal at the edge between the last accepted and the first refused value
/// (to a millionth of it): 0 when the edge is there.
fn nice(ok: f64, bad: f64) -> f64 {
    let (lo, hi) = (ok.min(bad), ok.max(bad));
    let tol = (hi - lo).max(1e-6 * ok.abs());
    if lo - tol <= 0.0 && 0.0 <= hi + tol {
        return 0.0;
    }
    for digits in 1..16 {
        let s: f64 = format!("{:.*e}", digits - 1, ok).parse().unwrap_or(ok);
        if (lo - tol..=hi + tol).contains(&s) {
            return s;
        }
    }
    ok
}

fn num(x: f64) -> String {
    let s = format!("{x}");
    if s.len() > 12 {
        format!("{x:.6e}")
    } else {
        s
    }
}

fn integer_range(v: &Value, table: &str, key: &str) -> Option<String> {
    let ok = |x: i64| verdict(&with(v, table, key, Some(Value::Integer(x)))).is_ok();
    let start = (0..=100).find(|&x| ok(x))?;
    let search = |far: i64| -> Option<i64> {
        if ok(far) {
            return None;
        }
        let (mut good, mut bad) = (start, far);
        while (bad - good).abs() > 1 {
            let mid = good + (bad - good) / 2;
            if ok(mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        Some(good)
    };
    let lo = search(-1_000_000_000);
    let hi = search(1_000_000_000_000);
    Some(match (lo, hi) {
        (Some(l), Some(h)) => format!("{l} to {h}"),
        (Some(l), None) => format!("≥ {l}"),
        (None, Some(h)) => format!("≤ {h}"),
        (None, None) => "any whole number".into(),
    })
}

/// The reference page.
pub fn markdown() -> String {
    let v = base();
    let mut s = String::new();
    let _ = writeln!(s, "# finforced reference\n");
    let _ = writeln!(
        s,
        "Generated from the code by `tools/reference` (`finforced --reference`); do not edit. \
         Method: each key's description is its field's doc comment; its default is what \
         finforced fills in when the key is left out of the annotated example \
         (`systemd/finforced.toml`); the accepted values are found by asking finforced's own \
         parser, validator and parameter build, with every other key as in the example (per-link \
         keys on link {}, the example's spring). Where a limit depends on other keys (the soft \
         position limit, the plant, the rate), it is the limit in the example's context, and \
         finforced names the key to change when a file goes past it.\n",
        PROBE_LINK + 1
    );
    let _ = writeln!(s, "## Configuration keys\n");
    for (table, name, src) in SECTIONS {
        section(&mut s, &v, table, name, src);
    }
    faults(&mut s);
    s
}

/// One table's rows: each key with its description, default and accepted values.
fn section(s: &mut String, v: &Value, table: &str, name: &str, src: &str) {
    let heading = match table {
        "" => "Top level".to_string(),
        "link" => "`[[link]]` (four, tail root first)".to_string(),
        t => format!("`[{t}]`"),
    };
    let _ = writeln!(s, "### {heading}\n");
    let _ = writeln!(s, "| key | description | default | accepted |");
    let _ = writeln!(s, "|---|---|---|---|");
    for f in keys(src, name) {
        if table.is_empty()
            && matches!(
                f.name.as_str(),
                "rt" | "safety" | "faults" | "contact" | "swim" | "link"
            )
        {
            continue;
        }
        if table == "link" && matches!(f.name.as_str(), "estimates" | "ident") {
            let _ = writeln!(
                s,
                "| `{}` | {} | none | a table: see `[link.{}]` |",
                f.name,
                f.doc.replace('|', "\\|"),
                f.name
            );
            continue;
        }
        let probe_base = if table == "link.estimates" {
            with_estimates(v)
        } else {
            v.clone()
        };
        let _ = writeln!(
            s,
            "| `{}` | {} | {} | {} |",
            f.name,
            f.doc.replace('|', "\\|"),
            default_of(&probe_base, table, &f.name),
            accepted(&probe_base, table, &f).replace('|', "\\|"),
        );
    }
    let _ = writeln!(s);
}

/// The example with the probed link's nominal estimates written out (so that each of its
/// keys can be changed alone).
fn with_estimates(v: &Value) -> Value {
    let cfg = Config::example();
    let plant = crate::model::presets::load(&cfg.plant).expect("the example's plant loads");
    let e = crate::control::design::nominal_estimates(&plant, PROBE_LINK);
    let le = crate::control::model::LinkEstimates::hydraulic(e);
    let mut v = v.clone();
    if let (Some(t), Ok(x)) = (slot(&mut v, "link"), Value::try_from(le)) {
        t.insert("estimates".into(), x);
    }
    v
}

fn faults(s: &mut String) {
    let src = include_str!("../contract.rs");
    let docs = variant_docs(src, "FaultCode");
    let _ = writeln!(s, "## Fault codes\n");
    let _ = writeln!(
        s,
        "A fault latches on its link: the valve goes neutral and stays there until `finctl reset \
         LINK` (or the attach view's reset key) once the cause has cleared. The code is in \
         `finctl status`, the attach view, the heartbeat frame (`FINFORCED_STATUS.FaultCode`) \
         and finlog's files.\n"
    );
    let _ = writeln!(s, "| code | name | what it means | what to do |");
    let _ = writeln!(s, "|---|---|---|---|");
    for c in FaultCode::ALL {
        let meaning = docs
            .iter()
            .find(|(n, _)| *n == format!("{c:?}"))
            .map_or("", |(_, d)| d.as_str());
        let _ = writeln!(
            s,
            "| {} | `{}` | {} | {} |",
            c as u8,
            c.name(),
            meaning,
            c.remedy()
        );
    }
}

/// (variant, doc) of `pub enum NAME` in `src`.
fn variant_docs(src: &str, name: &str) -> Vec<(String, String)> {
    documented(src, &format!("pub enum {name} {{"), |l, doc| {
        let (n, _) = l.split_once('=')?;
        Some((n.trim().to_string(), doc))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_configuration_struct_is_found_with_its_docs() {
        for (table, name, src) in SECTIONS {
            let f = fields(src, name);
            assert!(!f.is_empty(), "{table}: {name}");
            for x in &f {
                assert!(!x.doc.is_empty(), "{name}.{}: no doc comment", x.name);
            }
        }
        assert_eq!(
            variant_docs(include_str!("../contract.rs"), "FaultCode").len(),
            16
        );
    }

    #[test]
    fn a_range_is_what_the_validator_says() {
        let v = base();
        let f = Field {
            name: "u_max".into(),
            ty: "f64".into(),
            doc: String::new(),
        };
        // safety.u_max: a fraction of the full opening
        assert_eq!(accepted(&v, "safety", &f), "≥ 0.3 and ≤ 1");
        assert_eq!(default_of(&v, "safety", "u_max"), "`1.0`");
        assert_eq!(default_of(&v, "link", "mode"), "required");
    }

    #[test]
    fn docs_reference_md_is_what_the_code_says() {
        let committed = include_str!("../../docs/reference.md");
        assert!(
            committed == markdown(),
            "docs/reference.md is out of date: run tools/reference"
        );
    }
}
