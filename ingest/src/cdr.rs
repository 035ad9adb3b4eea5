//! Schema-driven decoding of CDR (XCDR1, plain, little or big endian) payloads, as
//! ROS 2 writes them, into a dynamic [`Value`].

use crate::ros2msg::{Arity, FieldType, MsgDef, Schema};
use thiserror::Error;

/// Why a CDR payload does not decode against its schema. `what` is the field path,
/// e.g. `sensor_msgs/JointState.position`.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CdrError {
    /// The payload is shorter than the 4-byte encapsulation header.
    #[error("payload of {len} bytes has no CDR header")]
    NoHeader {
        /// Payload length in bytes.
        len: usize,
    },
    /// The encapsulation header names a representation other than plain CDR.
    #[error("unsupported CDR encapsulation kind 0x{:02x}{:02x}", kind[0], kind[1])]
    Encapsulation {
        /// The first two header bytes.
        kind: [u8; 2],
    },
    /// A field runs past the end of the payload.
    #[error("{what}: needs {needed} bytes at offset {offset}, payload has {len}")]
    Truncated {
        /// The field.
        what: String,
        /// Bytes the field needs.
        needed: usize,
        /// Where the field starts (after the header).
        offset: usize,
        /// Payload length after the header.
        len: usize,
    },
    /// A sequence's length prefix is larger than the whole payload.
    #[error("{what}: sequence length {n} exceeds the payload")]
    SequenceTooLong {
        /// The field.
        what: String,
        /// The length prefix.
        n: usize,
    },
}

/// A decoded message or field.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `bool`
    Bool(bool),
    /// Any signed integer.
    Int(i64),
    /// Any unsigned integer.
    UInt(u64),
    /// `float32` / `float64`.
    Float(f64),
    /// `string`
    Str(String),
    /// `uint8[]` / `byte[]`: kept as bytes (frames).
    Bytes(Vec<u8>),
    /// Any other array.
    Array(Vec<Value>),
    /// A nested message: fields in order.
    Struct(Vec<(String, Value)>),
}

impl Value {
    /// Field `path` (dot-separated) of a struct.
    pub fn get(&self, path: &str) -> Option<&Value> {
        let mut v = self;
        for part in path.split('.') {
            match v {
                Value::Struct(fields) => v = &fields.iter().find(|(n, _)| n == part)?.1,
                _ => return None,
            }
        }
        Some(v)
    }

    /// As a float, when numeric.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Float(f) => Some(*f),
            Value::Int(i) => Some(*i as f64),
            Value::UInt(u) => Some(*u as f64),
            Value::Bool(b) => Some(*b as u8 as f64),
            _ => None,
        }
    }

    /// As an unsigned integer, when integral and non-negative.
    pub fn as_u64(&self) -> Option<u64> {
        match self {
            Value::UInt(u) => Some(*u),
            Value::Int(i) if *i >= 0 => Some(*i as u64),
            Value::Float(f) if *f >= 0.0 && f.fract() == 0.0 => Some(*f as u64),
            _ => None,
        }
    }

    /// As a vector of floats, when a numeric array.
    pub fn as_f64_vec(&self) -> Option<Vec<f64>> {
        match self {
            Value::Array(a) => a.iter().map(Value::as_f64).collect(),
            Value::Bytes(b) => Some(b.iter().map(|x| *x as f64).collect()),
            _ => None,
        }
    }

    /// As text.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }
}

/// Decodes one CDR payload (with its 4-byte encapsulation header) against `schema`.
pub fn decode(schema: &Schema, payload: &[u8]) -> Result<Value, CdrError> {
    decode_prefix(schema, payload, usize::MAX)
}

/// [`decode`] of only the first `fields` fields of the message (its `header`, say,
/// without the image data after it).
pub fn decode_prefix(schema: &Schema, payload: &[u8], fields: usize) -> Result<Value, CdrError> {
    if payload.len() < 4 {
        return Err(CdrError::NoHeader { len: payload.len() });
    }
    let little = match payload[1] {
        0x00 => false,
        0x01 => true,
        k => {
            return Err(CdrError::Encapsulation {
                kind: [payload[0], k],
            })
        }
    };
    let mut r = Reader {
        buf: &payload[4..],
        pos: 0,
        little,
    };
    r.fields(schema, schema.root_def(), &schema.root, fields)
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

impl Reader<'_> {
    fn align(&mut self, n: usize) {
        self.pos = self.pos.div_ceil(n) * n;
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&[u8], CdrError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|e| *e <= self.buf.len())
            .ok_or_else(|| CdrError::Truncated {
                what: what.to_string(),
                needed: n,
                offset: self.pos,
                len: self.buf.len(),
            })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self, what: &str) -> Result<[u8; N], CdrError> {
        self.align(N.min(8));
        let mut b: [u8; N] = self.take(N, what)?.try_into().expect("length checked");
        if !self.little {
            b.reverse();
        }
        Ok(b)
    }

    fn u32(&mut self, what: &str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.fixed::<4>(what)?))
    }

    fn message(&mut self, schema: &Schema, def: &MsgDef, name: &str) -> Result<Value, CdrError> {
        self.fields(schema, def, name, usize::MAX)
    }

    /// The first `limit` fields of a message of `def`.
    fn fields(
        &mut self,
        schema: &Schema,
        def: &MsgDef,
        name: &str,
        limit: usize,
    ) -> Result<Value, CdrError> {
        let mut fields = Vec::with_capacity(def.fields.len().min(limit));
        for f in def.fields.iter().take(limit) {
            let what = format!("{name}.{}", f.name);
            let v = match f.arity {
                Arity::Single => self.one(schema, &f.ty, &what)?,
                Arity::Fixed(n) => self.many(schema, &f.ty, n, &what)?,
                Arity::Sequence => {
                    let n = self.u32(&what)? as usize;
                    if n > self.buf.len() {
                        return Err(CdrError::SequenceTooLong { what, n });
                    }
                    self.many(schema, &f.ty, n, &what)?
                }
            };
            fields.push((f.name.clone(), v));
        }
        Ok(Value::Struct(fields))
    }

    fn many(
        &mut self,
        schema: &Schema,
        ty: &FieldType,
        n: usize,
        what: &str,
    ) -> Result<Value, CdrError> {
        if *ty == FieldType::U8 {
            return Ok(Value::Bytes(self.take(n, what)?.to_vec()));
        }
        let mut out = Vec::with_capacity(n.min(1 << 16));
        for _ in 0..n {
            out.push(self.one(schema, ty, what)?);
        }
        Ok(Value::Array(out))
    }

    fn one(&mut self, schema: &Schema, ty: &FieldType, what: &str) -> Result<Value, CdrError> {
        Ok(match ty {
            FieldType::Bool => Value::Bool(self.fixed::<1>(what)?[0] != 0),
            FieldType::I8 => Value::Int(self.fixed::<1>(what)?[0] as i8 as i64),
            FieldType::U8 => Value::UInt(self.fixed::<1>(what)?[0] as u64),
            FieldType::I16 => Value::Int(i16::from_le_bytes(self.fixed(what)?) as i64),
            FieldType::U16 => Value::UInt(u16::from_le_bytes(self.fixed(what)?) as u64),
            FieldType::I32 => Value::Int(i32::from_le_bytes(self.fixed(what)?) as i64),
            FieldType::U32 => Value::UInt(u32::from_le_bytes(self.fixed(what)?) as u64),
            FieldType::I64 => Value::Int(i64::from_le_bytes(self.fixed(what)?)),
            FieldType::U64 => Value::UInt(u64::from_le_bytes(self.fixed(what)?)),
            FieldType::F32 => Value::Float(f32::from_le_bytes(self.fixed(what)?) as f64),
            FieldType::F64 => Value::Float(f64::from_le_bytes(self.fixed(what)?)),
            FieldType::String => {
                let n = self.u32(what)? as usize;
                let bytes = self.take(n, what)?;
                let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
                Value::Str(String::from_utf8_lossy(text).into_owned())
            }
            FieldType::Message(m) => self.message(schema, &schema.defs[m], m)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2msg::parse;
    use proptest::prelude::*;

    /// A minimal CDR writer for tests: little endian, XCDR1 alignment.
    struct W(Vec<u8>);
    impl W {
        fn new() -> W {
            W(vec![0, 1, 0, 0])
        }
        fn align(&mut self, n: usize) {
            while !(self.0.len() - 4).is_multiple_of(n) {
                self.0.push(0);
            }
        }
        fn u32(&mut self, v: u32) {
            self.align(4);
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        fn i32(&mut self, v: i32) {
            self.align(4);
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        fn f64(&mut self, v: f64) {
            self.align(8);
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        fn str(&mut self, s: &str) {
            self.u32(s.len() as u32 + 1);
            self.0.extend_from_slice(s.as_bytes());
            self.0.push(0);
        }
    }

    const JOINT_STATE: &str = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n\
=====\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";

    fn joint_state(sec: i32, nsec: u32, frame: &str, names: &[String], pos: &[f64]) -> Vec<u8> {
        let mut w = W::new();
        w.i32(sec);
        w.u32(nsec);
        w.str(frame);
        w.u32(names.len() as u32);
        for n in names {
            w.str(n);
        }
        w.u32(pos.len() as u32);
        for p in pos {
            w.f64(*p);
        }
        w.u32(0);
        w.u32(0);
        w.0
    }

    #[test]
    fn joint_state_decodes_by_name() {
        let s = parse("sensor_msgs/msg/JointState", JOINT_STATE).unwrap();
        let v = decode(
            &s,
            &joint_state(3, 500, "base", &["j1".into()], &[0.25, -1.0]),
        )
        .unwrap();
        assert_eq!(v.get("header.stamp.sec"), Some(&Value::Int(3)));
        assert_eq!(
            v.get("header.frame_id").and_then(Value::as_str),
            Some("base")
        );
        assert_eq!(
            v.get("position").and_then(Value::as_f64_vec),
            Some(vec![0.25, -1.0])
        );
    }

    #[test]
    fn truncated_payload_names_the_field() {
        let s = parse("sensor_msgs/msg/JointState", JOINT_STATE).unwrap();
        let mut p = joint_state(1, 2, "f", &[], &[1.0, 2.0]);
        p.truncate(p.len() - 12);
        let e = decode(&s, &p).unwrap_err();
        assert!(
            e.to_string().contains("sensor_msgs/JointState.position"),
            "{e}"
        );
    }

    proptest! {
        #[test]
        fn joint_state_round_trips(sec in any::<i32>(), nsec in any::<u32>(), frame in "[a-z_]{0,12}",
                                   names in proptest::collection::vec("[a-z0-9]{1,8}", 0..6),
                                   pos in proptest::collection::vec(-1e6f64..1e6, 0..10)) {
            let s = parse("sensor_msgs/msg/JointState", JOINT_STATE).unwrap();
            let v = decode(&s, &joint_state(sec, nsec, &frame, &names, &pos)).unwrap();
            prop_assert_eq!(v.get("header.stamp.sec"), Some(&Value::Int(sec as i64)));
            prop_assert_eq!(v.get("header.stamp.nanosec"), Some(&Value::UInt(nsec as u64)));
            prop_assert_eq!(v.get("header.frame_id").and_then(Value::as_str), Some(frame.as_str()));
            prop_assert_eq!(v.get("position").and_then(Value::as_f64_vec), Some(pos));
            let got: Vec<String> = match v.get("name") { Some(Value::Array(a)) => a.iter().map(|x| x.as_str().unwrap().to_string()).collect(), _ => vec![] };
            prop_assert_eq!(got, names);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let s = parse("sensor_msgs/msg/JointState", JOINT_STATE).unwrap();
            let _ = decode(&s, &bytes);
        }
    }
}
