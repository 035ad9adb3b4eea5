//! HDF5 attributes as JSON values, whatever their storage type.

use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};
use hdf5::{Attribute, Location};
use serde_json::{Map, Value};

/// Reads one attribute as JSON: strings as strings (JSON-looking text stays text),
/// numbers as numbers, arrays as arrays. Unsupported types become `null`.
pub fn attr_to_json(attr: &Attribute) -> hdf5::Result<Value> {
    let desc = attr.dtype()?.to_descriptor()?;
    let scalar = attr.is_scalar();
    let v = match desc {
        TypeDescriptor::VarLenUnicode => strings(
            attr,
            scalar,
            |a| a.read_scalar::<VarLenUnicode>().map(|s| s.to_string()),
            |a| {
                a.read_raw::<VarLenUnicode>()
                    .map(|v| v.iter().map(|s| s.to_string()).collect())
            },
        )?,
        TypeDescriptor::VarLenAscii => strings(
            attr,
            scalar,
            |a| a.read_scalar::<VarLenAscii>().map(|s| s.to_string()),
            |a| {
                a.read_raw::<VarLenAscii>()
                    .map(|v| v.iter().map(|s| s.to_string()).collect())
            },
        )?,
        TypeDescriptor::FixedAscii(_) => strings(
            attr,
            scalar,
            |a| a.read_scalar::<FixedAscii<4096>>().map(|s| s.to_string()),
            |a| {
                a.read_raw::<FixedAscii<4096>>()
                    .map(|v| v.iter().map(|s| s.to_string()).collect())
            },
        )?,
        TypeDescriptor::FixedUnicode(_) => strings(
            attr,
            scalar,
            |a| a.read_scalar::<FixedUnicode<4096>>().map(|s| s.to_string()),
            |a| {
                a.read_raw::<FixedUnicode<4096>>()
                    .map(|v| v.iter().map(|s| s.to_string()).collect())
            },
        )?,
        TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) | TypeDescriptor::Enum(_) => {
            if scalar {
                Value::from(attr.read_scalar::<i64>()?)
            } else {
                Value::from(attr.read_raw::<i64>()?)
            }
        }
        TypeDescriptor::Boolean => {
            if scalar {
                Value::from(attr.read_scalar::<bool>()?)
            } else {
                Value::from(attr.read_raw::<bool>()?)
            }
        }
        TypeDescriptor::Float(_) => {
            if scalar {
                float(attr.read_scalar::<f64>()?)
            } else {
                Value::Array(attr.read_raw::<f64>()?.into_iter().map(float).collect())
            }
        }
        _ => Value::Null,
    };
    Ok(v)
}

fn float(x: f64) -> Value {
    serde_json::Number::from_f64(x)
        .map(Value::Number)
        .unwrap_or(Value::Null)
}

fn strings(
    attr: &Attribute,
    scalar: bool,
    one: impl Fn(&Attribute) -> hdf5::Result<String>,
    many: impl Fn(&Attribute) -> hdf5::Result<Vec<String>>,
) -> hdf5::Result<Value> {
    Ok(if scalar {
        Value::String(one(attr)?)
    } else {
        Value::from(many(attr)?)
    })
}

/// All attributes of a group or dataset, by name.
pub fn attrs_to_json(loc: &Location) -> hdf5::Result<Map<String, Value>> {
    let mut out = Map::new();
    for name in loc.attr_names()? {
        out.insert(name.clone(), attr_to_json(&loc.attr(&name)?)?);
    }
    Ok(out)
}
