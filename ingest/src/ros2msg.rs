//! ROS 2 message definitions (`ros2msg` schema encoding): the root definition
//! followed by the nested definitions ROS 2 writers embed after `====` lines as
//! `MSG: pkg/Name` sections.

use std::collections::HashMap;
use thiserror::Error;

/// Why a `ros2msg` schema does not parse. `owner` is the normalised name of the
/// definition the problem is in, e.g. `sensor_msgs/Image`.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum MsgDefError {
    /// A line is neither a field, a constant nor a comment.
    #[error("{owner}: cannot parse line `{line}`")]
    BadLine {
        /// The definition.
        owner: String,
        /// The line, comment stripped.
        line: String,
    },
    /// An array type without its closing bracket.
    #[error("{owner}: bad array type `{token}`")]
    BadArrayType {
        /// The definition.
        owner: String,
        /// The type token.
        token: String,
    },
    /// A fixed array whose size is not a number.
    #[error("{owner}: bad array size in `{token}`")]
    BadArraySize {
        /// The definition.
        owner: String,
        /// The type token.
        token: String,
    },
    /// A `wstring` field (not supported).
    #[error("{owner}: wstring fields are not supported")]
    WString {
        /// The definition.
        owner: String,
    },
    /// A field refers to a message type the schema does not define.
    #[error("{owner}.{field}: type `{ty}` is not defined in the schema")]
    Undefined {
        /// The definition holding the field.
        owner: String,
        /// The field that names the undefined type.
        field: String,
        /// The missing type.
        ty: String,
    },
}

/// Primitive or nested type of a field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FieldType {
    /// `bool`
    Bool,
    /// `int8`
    I8,
    /// `uint8`, `byte`, `char`
    U8,
    /// `int16`
    I16,
    /// `uint16`
    U16,
    /// `int32`
    I32,
    /// `uint32`
    U32,
    /// `int64`
    I64,
    /// `uint64`
    U64,
    /// `float32`
    F32,
    /// `float64`
    F64,
    /// `string` (optionally bounded)
    String,
    /// A nested message, by normalised name `pkg/Name`.
    Message(String),
}

/// Array-ness of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arity {
    /// One value, not an array.
    Single,
    /// `T[N]`: exactly N values, no length prefix.
    Fixed(usize),
    /// `T[]` or `T[<=N]`: a length-prefixed sequence.
    Sequence,
}

/// One field of a message definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldDef {
    /// Field name.
    pub name: String,
    /// Element type.
    pub ty: FieldType,
    /// Single, fixed array or sequence.
    pub arity: Arity,
}

/// A message definition: its fields in order (constants are dropped).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct MsgDef {
    /// Fields in wire order.
    pub fields: Vec<FieldDef>,
}

/// A parsed schema: the root message and every nested one it refers to.
#[derive(Debug, Clone, PartialEq)]
pub struct Schema {
    /// Normalised name of the root, e.g. `sensor_msgs/Image`.
    pub root: String,
    /// Definitions by normalised name.
    pub defs: HashMap<String, MsgDef>,
}

impl Schema {
    /// The root definition.
    pub fn root_def(&self) -> &MsgDef {
        &self.defs[&self.root]
    }
}

/// `pkg/msg/Name` and `pkg/Name` both become `pkg/Name`.
pub fn normalise(name: &str) -> String {
    let parts: Vec<&str> = name.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", n] => format!("{pkg}/{n}"),
        _ => name.to_string(),
    }
}

fn package_of(name: &str) -> &str {
    name.split('/').next().unwrap_or("")
}

/// Parses the `ros2msg` schema `text` of message type `name`; every referenced
/// type must be defined in it (builtin_interfaces Time and Duration are known).
pub fn parse(name: &str, text: &str) -> Result<Schema, MsgDefError> {
    let root = normalise(name);
    let mut defs = HashMap::new();
    let mut current = root.clone();
    let mut body = String::new();
    let mut sections = Vec::new();
    for line in text.lines() {
        let t = line.trim();
        if t.len() >= 3 && t.chars().all(|c| c == '=') {
            sections.push((current.clone(), std::mem::take(&mut body)));
            continue;
        }
        if let Some(n) = t.strip_prefix("MSG:") {
            current = normalise(n.trim());
            continue;
        }
        body.push_str(line);
        body.push('\n');
    }
    sections.push((current, body));
    for (n, b) in sections {
        if b.trim().is_empty() && n != root {
            continue;
        }
        let def = parse_def(&n, &b)?;
        defs.insert(n, def);
    }
    for (n, fields) in [
        ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec"),
        ("builtin_interfaces/Duration", "int32 sec\nuint32 nanosec"),
    ] {
        if !defs.contains_key(n) {
            defs.insert(n.to_string(), parse_def(n, fields)?);
        }
    }
    let schema = Schema { root, defs };
    for (n, d) in &schema.defs {
        for f in &d.fields {
            if let FieldType::Message(m) = &f.ty {
                if !schema.defs.contains_key(m) {
                    return Err(MsgDefError::Undefined {
                        owner: n.clone(),
                        field: f.name.clone(),
                        ty: m.clone(),
                    });
                }
            }
        }
    }
    Ok(schema)
}

fn parse_def(owner: &str, body: &str) -> Result<MsgDef, MsgDefError> {
    let mut fields = Vec::new();
    for raw in body.lines() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let mut parts = line.split_whitespace();
        let (Some(ty), Some(rest)) = (parts.next(), parts.next()) else {
            return Err(MsgDefError::BadLine {
                owner: owner.to_string(),
                line: line.to_string(),
            });
        };
        // `TYPE NAME=VALUE` (or `NAME = VALUE`) is a constant: not on the wire.
        let after: Vec<&str> = line[ty.len()..].split_whitespace().collect();
        if rest.contains('=') || after.get(1).is_some_and(|t| t.starts_with('=')) {
            continue;
        }
        let (ty, arity) = parse_type(owner, ty)?;
        fields.push(FieldDef {
            name: rest.to_string(),
            ty,
            arity,
        });
    }
    Ok(MsgDef { fields })
}

fn parse_type(owner: &str, token: &str) -> Result<(FieldType, Arity), MsgDefError> {
    let (base, arity) = match token.find('[') {
        None => (token, Arity::Single),
        Some(i) => {
            let inner =
                token[i + 1..]
                    .strip_suffix(']')
                    .ok_or_else(|| MsgDefError::BadArrayType {
                        owner: owner.to_string(),
                        token: token.to_string(),
                    })?;
            let arity = if inner.is_empty() || inner.starts_with("<=") {
                Arity::Sequence
            } else {
                Arity::Fixed(inner.parse().map_err(|_| MsgDefError::BadArraySize {
                    owner: owner.to_string(),
                    token: token.to_string(),
                })?)
            };
            (&token[..i], arity)
        }
    };
    // Bounded strings: `string<=10`.
    let base = base.split("<=").next().unwrap_or(base);
    let ty = match base {
        "bool" => FieldType::Bool,
        "int8" => FieldType::I8,
        "uint8" | "byte" | "char" => FieldType::U8,
        "int16" => FieldType::I16,
        "uint16" => FieldType::U16,
        "int32" => FieldType::I32,
        "uint32" => FieldType::U32,
        "int64" => FieldType::I64,
        "uint64" => FieldType::U64,
        "float32" => FieldType::F32,
        "float64" => FieldType::F64,
        "string" => FieldType::String,
        "wstring" => {
            return Err(MsgDefError::WString {
                owner: owner.to_string(),
            })
        }
        "time" => FieldType::Message("builtin_interfaces/Time".into()),
        "duration" => FieldType::Message("builtin_interfaces/Duration".into()),
        "Header" => FieldType::Message("std_msgs/Header".into()),
        other if other.contains('/') => FieldType::Message(normalise(other)),
        other => FieldType::Message(format!("{}/{other}", package_of(owner))),
    };
    Ok((ty, arity))
}

#[cfg(test)]
mod tests {
    use super::*;

    pub const IMAGE: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n\
================================================================================\nMSG: std_msgs/Header\n# comment\nbuiltin_interfaces/Time stamp\nstring frame_id\n";

    #[test]
    fn image_schema_parses_with_nested_header() {
        let s = parse("sensor_msgs/msg/Image", IMAGE).unwrap();
        assert_eq!(s.root, "sensor_msgs/Image");
        let f = &s.root_def().fields;
        assert_eq!(f.len(), 7);
        assert_eq!(f[0].ty, FieldType::Message("std_msgs/Header".into()));
        assert_eq!(
            (f[6].ty.clone(), f[6].arity),
            (FieldType::U8, Arity::Sequence)
        );
        assert_eq!(
            s.defs["std_msgs/Header"].fields[0].ty,
            FieldType::Message("builtin_interfaces/Time".into())
        );
    }

    #[test]
    fn constants_defaults_and_bounds() {
        let s = parse(
            "p/M",
            "int32 A=1\nfloat64 x 0.5\nstring<=5 s\nfloat32[3] v\nint8[<=4] q\n",
        )
        .unwrap();
        let f = &s.root_def().fields;
        assert_eq!(
            f.iter().map(|f| f.name.as_str()).collect::<Vec<_>>(),
            ["x", "s", "v", "q"]
        );
        assert_eq!(f[2].arity, Arity::Fixed(3));
        assert_eq!(f[3].arity, Arity::Sequence);
        assert_eq!(f[1].ty, FieldType::String);
    }

    #[test]
    fn undefined_nested_type_is_an_error() {
        let e = parse("p/M", "geometry_msgs/Vector3 linear\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "p/M.linear: type `geometry_msgs/Vector3` is not defined in the schema"
        );
    }
}
