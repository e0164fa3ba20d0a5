//! CSV fields as RFC 4180 has them: `finlog export` writes them and `finsim fit` reads them
//! back, with one rule in one place. A field holding a comma, a double quote, a CR or an LF
//! goes in double quotes with its quotes doubled; every other field goes as it is.
//!
//! Constraints: none (offline tools only).

use std::borrow::Cow;

/// One field as it goes in a line.
pub fn quote(field: &str) -> Cow<'_, str> {
    if field.contains([',', '"', '\n', '\r']) {
        Cow::Owned(format!("\"{}\"", field.replace('"', "\"\"")))
    } else {
        Cow::Borrowed(field)
    }
}

/// One line of fields, joined.
pub fn line<'a>(fields: impl IntoIterator<Item = &'a str>) -> String {
    fields.into_iter().map(quote).collect::<Vec<_>>().join(",")
}

/// The fields of one line (a quoted field may not span lines here: finlog writes none that
/// does, since its values hold no line break), or why it is not a CSV line.
pub fn split(line: &str) -> Result<Vec<String>, String> {
    let mut out = vec![];
    let mut chars = line.chars().peekable();
    loop {
        let mut field = String::new();
        if chars.peek() == Some(&'"') {
            chars.next();
            loop {
                match chars.next() {
                    Some('"') if chars.peek() == Some(&'"') => {
                        chars.next();
                        field.push('"');
                    }
                    Some('"') => break,
                    Some(c) => field.push(c),
                    None => return Err(format!("a quoted field is not closed: {line:?}")),
                }
            }
            match chars.next() {
                None => {
                    out.push(field);
                    return Ok(out);
                }
                Some(',') => out.push(field),
                Some(c) => return Err(format!("{c:?} after a quoted field: {line:?}")),
            }
        } else {
            loop {
                match chars.next() {
                    None => {
                        out.push(field);
                        return Ok(out);
                    }
                    Some(',') => break,
                    Some('"') => return Err(format!("a quote inside a bare field: {line:?}")),
                    Some(c) => field.push(c),
                }
            }
            out.push(field);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn fields_that_need_quotes_get_them() {
        assert_eq!(quote("spring"), "spring");
        assert_eq!(quote("a,b"), "\"a,b\"");
        assert_eq!(quote("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(
            split("1,,\"x,y\",\"q\"\"\"").unwrap(),
            ["1", "", "x,y", "q\""]
        );
        assert_eq!(split("").unwrap(), [""]);
        for bad in ["\"open", "a\"b", "\"x\"y"] {
            assert!(split(bad).is_err(), "{bad}");
        }
    }

    proptest! {
        #[test]
        fn a_line_splits_back_into_its_fields(
            fields in prop::collection::vec("[a-z0-9 ,\".:-]{0,8}", 1..8)
        ) {
            let l = line(fields.iter().map(String::as_str));
            prop_assert_eq!(split(&l).unwrap(), fields);
        }
    }
}
