//! A JSON object that keeps its keys in insertion order (serde_json's own map sorts
//! them), for the files whose key order a reader shows: `info.json`'s features and
//! the data files' `huggingface` schema.

use serde::ser::{Serialize, SerializeMap, Serializer};
use serde_json::Value;

/// Keys and values, serialised as a JSON object in this order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ordered(pub Vec<(String, Entry)>);

/// A value of an [`Ordered`] object: plain JSON, or another ordered object.
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    /// Any JSON value (its own object keys sorted).
    Json(Value),
    /// An object whose keys keep their order.
    Object(Ordered),
}

impl Ordered {
    /// Appends `key` with a plain JSON value.
    pub fn push(&mut self, key: &str, value: impl Into<Value>) -> &mut Self {
        self.0.push((key.to_string(), Entry::Json(value.into())));
        self
    }

    /// Appends `key` with an ordered object.
    pub fn push_object(&mut self, key: &str, value: Ordered) -> &mut Self {
        self.0.push((key.to_string(), Entry::Object(value)));
        self
    }

    /// The object as indented JSON text (4 spaces, as lerobot writes its metadata).
    pub fn to_pretty(&self) -> String {
        let mut out = Vec::new();
        let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
        let mut ser = serde_json::Serializer::with_formatter(&mut out, fmt);
        self.serialize(&mut ser).expect("JSON to memory");
        String::from_utf8(out).expect("JSON is UTF-8")
    }
}

impl Serialize for Ordered {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            match v {
                Entry::Json(j) => map.serialize_entry(k, j)?,
                Entry::Object(o) => map.serialize_entry(k, o)?,
            }
        }
        map.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_keep_their_order() {
        let mut inner = Ordered::default();
        inner.push("z", 1).push("a", 2);
        let mut o = Ordered::default();
        o.push("b", "x").push_object("a", inner);
        assert_eq!(
            serde_json::to_string(&o).unwrap(),
            r#"{"b":"x","a":{"z":1,"a":2}}"#
        );
        assert!(o.to_pretty().contains("\n    \"b\": \"x\""));
    }
}
