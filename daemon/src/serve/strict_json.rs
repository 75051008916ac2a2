//! JSON for the control protocol, parsed strictly: a key that appears twice in one
//! object is an error (serde_json's own `Value` keeps the last one without a word, so
//! `{"v":1,"cmd":"status","cmd":"estop"}` would be an estop). Everything else is
//! serde_json's parser: the same numbers, escapes, nesting limit and error positions.

use std::fmt;

use serde::de::{self, DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Number, Value};

/// Longest key or value echoed in a message (characters).
const MAX_ECHO_CHARS: usize = 64;

/// `text` as a [`Value`], refusing duplicate keys at any depth.
pub fn from_str(text: &str) -> Result<Value, serde_json::Error> {
    let mut de = serde_json::Deserializer::from_str(text);
    let value = Strict.deserialize(&mut de)?;
    de.end()?;
    Ok(value)
}

/// `s`, cut to [`MAX_ECHO_CHARS`] characters (with `…` when cut).
pub fn shorten(s: &str) -> String {
    if s.chars().count() <= MAX_ECHO_CHARS {
        return s.to_owned();
    }
    let mut out: String = s.chars().take(MAX_ECHO_CHARS).collect();
    out.push('…');
    out
}

/// Builds a `Value` like serde_json's, with the duplicate-key check in maps.
struct Strict;

impl<'de> DeserializeSeed<'de> for Strict {
    type Value = Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Strict {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }

    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::Number(v.into()))
    }

    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(Value::Number(v.into()))
    }

    fn visit_f64<E>(self, v: f64) -> Result<Value, E> {
        // serde_json never hands over a non-finite number; `Null` as its own Value does.
        Ok(Number::from_f64(v).map_or(Value::Null, Value::Number))
    }

    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_owned()))
    }

    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }

    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }

    fn visit_none<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut out = Vec::new();
        while let Some(v) = seq.next_element_seed(Strict)? {
            out.push(v);
        }
        Ok(Value::Array(out))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut out = Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if out.contains_key(&key) {
                return Err(de::Error::custom(format!(
                    "duplicate key `{}` in an object: each key may appear once",
                    shorten(&key)
                )));
            }
            let value = map.next_value_seed(Strict)?;
            out.insert(key, value);
        }
        Ok(Value::Object(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duplicate_keys_are_refused_at_any_depth_and_the_rest_parses_as_serde_json() {
        let e = from_str(r#"{"v":1,"cmd":"status","cmd":"estop"}"#).expect_err("duplicate");
        let m = e.to_string();
        assert!(m.contains("duplicate key `cmd`"), "{m}");
        assert!(m.contains("column"), "the position is kept: {m}");
        assert!(from_str(r#"{"a":{"b":1,"b":2}}"#).is_err());
        assert!(
            from_str(r#"[{"x":1},{"x":2}]"#).is_ok(),
            "one key per object"
        );
        for text in [
            r#"{"v":1,"cmd":"move-to","x_m":0.01,"y_m":-2e-3,"theta_deg":5,"id":[1,"a",null,true]}"#,
            r#"{"n":18446744073709551615,"i":-9223372036854775808,"s":"\u00e9\n"}"#,
            "[]",
            "3.5",
        ] {
            let ours = from_str(text).expect("valid");
            let theirs: Value = serde_json::from_str(text).expect("valid");
            assert_eq!(ours, theirs, "{text}");
        }
        assert!(from_str("{} {}").is_err(), "trailing characters");
        let long = format!(r#"{{"{0}":1,"{0}":2}}"#, "k".repeat(1000));
        let m = from_str(&long).expect_err("duplicate").to_string();
        assert!(m.len() < 300, "a long key is not echoed in full: {m}");
    }
}
