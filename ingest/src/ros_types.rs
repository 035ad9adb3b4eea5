//! What the mapped ROS 2 message types mean for a step: frames, vectors, stamps.
//! Dispatch is by the channel's schema name; fields are read by name from the
//! decoded message, never by byte offset.

use crate::bounds::rgb_frame_bytes;
use crate::cdr::Value;
use crate::encoded_image::{decode_rgb, DecodeError};
use base64::Engine;
use thiserror::Error;

/// A field of a message that does not hold what its type promises. `field` is
/// empty when the message type itself is not supported.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{field}: {message}")]
pub struct FieldError {
    /// The field, e.g. `data` or `header.stamp`.
    pub field: String,
    /// Expected vs found.
    pub message: String,
}

impl FieldError {
    fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        FieldError {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// An upright RGB frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `height * width * 3` bytes, row 0 at the top.
    pub rgb: Vec<u8>,
}

/// The message's own time (`header.stamp`) in nanoseconds, when it has a header.
pub fn header_stamp(v: &Value) -> Option<u64> {
    let sec = v.get("header.stamp.sec")?.as_f64()?;
    let nsec = v
        .get("header.stamp.nanosec")
        .or_else(|| v.get("header.stamp.nsec"))?
        .as_f64()?;
    (sec >= 0.0).then(|| sec as u64 * 1_000_000_000 + nsec as u64)
}

/// Decodes an image message (`sensor_msgs/Image` or `sensor_msgs/CompressedImage`).
pub fn frame(type_name: &str, v: &Value) -> Result<Frame, FieldError> {
    match type_name {
        "sensor_msgs/Image" => raw_image(v),
        "sensor_msgs/CompressedImage" => compressed_image(v),
        other => Err(FieldError::new("", format!("unsupported image message type `{other}` (expected sensor_msgs/msg/Image or CompressedImage)"))),
    }
}

fn field<'a>(v: &'a Value, name: &str) -> Result<&'a Value, FieldError> {
    v.get(name)
        .ok_or_else(|| FieldError::new(name, "missing field"))
}

fn bytes(v: &Value, name: &str) -> Result<Vec<u8>, FieldError> {
    match field(v, name)? {
        Value::Bytes(b) => Ok(b.clone()),
        Value::Str(s) => base64::engine::general_purpose::STANDARD
            .decode(s)
            .map_err(|e| FieldError::new(name, format!("not base64: {e}"))),
        Value::Array(a) => a
            .iter()
            .map(|x| x.as_u64().filter(|b| *b < 256).map(|b| b as u8))
            .collect::<Option<Vec<u8>>>()
            .ok_or_else(|| FieldError::new(name, "expected an array of bytes")),
        _ => Err(FieldError::new(name, "expected bytes")),
    }
}

fn uint(v: &Value, name: &str) -> Result<usize, FieldError> {
    field(v, name)?
        .as_u64()
        .map(|x| x as usize)
        .ok_or_else(|| FieldError::new(name, "expected an unsigned integer"))
}

fn raw_image(v: &Value) -> Result<Frame, FieldError> {
    let (height, width, step) = (uint(v, "height")?, uint(v, "width")?, uint(v, "step")?);
    let encoding = field(v, "encoding")?
        .as_str()
        .unwrap_or_default()
        .to_string();
    let data = bytes(v, "data")?;
    let (channels, order): (usize, [usize; 3]) = match encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" | "8UC1" => (1, [0, 0, 0]),
        other => {
            return Err(FieldError::new(
                "encoding",
                format!("unsupported encoding `{other}` (rgb8, bgr8, rgba8, bgra8, mono8)"),
            ))
        }
    };
    if height == 0 || width == 0 {
        // Refused as a zero-size frame by the episode's validation.
        return Ok(Frame {
            height,
            width,
            rgb: Vec::new(),
        });
    }
    // The header's sizes are checked (against bounds, then the data) before the
    // frame is allocated.
    let frame_bytes = rgb_frame_bytes(height as u64, width as u64)
        .map_err(|e| FieldError::new("height", e.to_string()))?;
    if step < width * channels {
        return Err(FieldError::new(
            "step",
            format!("step {step} is less than width {width} x {channels} channels"),
        ));
    }
    let declared = height.checked_mul(step);
    if declared != Some(data.len()) {
        return Err(FieldError::new(
            "data",
            format!(
                "length {} does not match height x step = {height} x {step} = {}",
                data.len(),
                declared.map_or_else(|| "more than memory holds".into(), |n| n.to_string())
            ),
        ));
    }
    let mut rgb = vec![0u8; frame_bytes];
    let rows = rgb.chunks_exact_mut(width * 3).zip(data.chunks_exact(step));
    if channels == 3 && order == [0, 1, 2] {
        for (out, row) in rows {
            out.copy_from_slice(&row[..width * 3]);
        }
    } else {
        for (out, row) in rows {
            let pixels = out.chunks_exact_mut(3).zip(row.chunks_exact(channels));
            for (o, px) in pixels {
                o[0] = px[order[0]];
                o[1] = px[order[1]];
                o[2] = px[order[2]];
            }
        }
    }
    Ok(Frame { height, width, rgb })
}

fn compressed_image(v: &Value) -> Result<Frame, FieldError> {
    let format = field(v, "format")?
        .as_str()
        .unwrap_or_default()
        .to_ascii_lowercase();
    let data = bytes(v, "data")?;
    let fmt = if format.contains("jpeg") || format.contains("jpg") {
        image::ImageFormat::Jpeg
    } else if format.contains("png") {
        image::ImageFormat::Png
    } else {
        return Err(FieldError::new(
            "format",
            format!("unsupported compressed format `{format}` (jpeg, png)"),
        ));
    };
    let img = decode_rgb(&data, Some(fmt)).map_err(|e| {
        let why = match e {
            DecodeError::Header(e) | DecodeError::Corrupt(e) => {
                format!("corrupt {fmt:?} image: {e}")
            }
            DecodeError::Size(e) => format!("{fmt:?} image: {e}"),
        };
        FieldError::new("data", why)
    })?;
    Ok(Frame {
        height: img.height,
        width: img.width,
        rgb: img.rgb,
    })
}

/// The numbers a vector-like message carries: MultiArray `data`, JointState
/// `position`, Twist(Stamped) linear then angular, Float32/Float64 `data`.
pub fn vector(type_name: &str, v: &Value) -> Result<Vec<f64>, FieldError> {
    let nums = |name: &str| -> Result<Vec<f64>, FieldError> {
        field(v, name)?
            .as_f64_vec()
            .ok_or_else(|| FieldError::new(name, "expected a numeric array"))
    };
    let num = |name: &str| -> Result<f64, FieldError> {
        field(v, name)?
            .as_f64()
            .ok_or_else(|| FieldError::new(name, "expected a number"))
    };
    match type_name {
        "std_msgs/Float32MultiArray" | "std_msgs/Float64MultiArray" => nums("data"),
        "sensor_msgs/JointState" => nums("position"),
        "std_msgs/Float32" | "std_msgs/Float64" => Ok(vec![num("data")?]),
        "geometry_msgs/Twist" => ["linear.x", "linear.y", "linear.z", "angular.x", "angular.y", "angular.z"].iter().map(|f| num(f)).collect(),
        "geometry_msgs/TwistStamped" => {
            ["twist.linear.x", "twist.linear.y", "twist.linear.z", "twist.angular.x", "twist.angular.y", "twist.angular.z"]
                .iter()
                .map(|f| num(f))
                .collect()
        }
        other => Err(FieldError::new(
            "",
            format!("unsupported message type `{other}` (Float32/64MultiArray, JointState, Twist, TwistStamped, Float32/64)"),
        )),
    }
}

/// A JSON message as a [`Value`] (objects become structs, in key order).
pub fn from_json(j: &serde_json::Value) -> Value {
    match j {
        serde_json::Value::Null => Value::Struct(vec![]),
        serde_json::Value::Bool(b) => Value::Bool(*b),
        serde_json::Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => Value::UInt(u),
            (None, Some(i)) => Value::Int(i),
            _ => Value::Float(n.as_f64().unwrap_or(f64::NAN)),
        },
        serde_json::Value::String(s) => Value::Str(s.clone()),
        serde_json::Value::Array(a) => Value::Array(a.iter().map(from_json).collect()),
        serde_json::Value::Object(o) => {
            Value::Struct(o.iter().map(|(k, v)| (k.clone(), from_json(v))).collect())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn image(encoding: &str, w: usize, h: usize, step: usize, data: Vec<u8>) -> Value {
        from_json(
            &json!({"header": {"stamp": {"sec": 1, "nanosec": 5}}, "height": h, "width": w,
                          "encoding": encoding, "is_bigendian": 0, "step": step, "data": data}),
        )
    }

    #[test]
    fn bgr_with_row_padding_becomes_rgb() {
        // 2x2 bgr8 with 2 bytes of padding per row.
        let data = vec![1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        let f = frame("sensor_msgs/Image", &image("bgr8", 2, 2, 8, data)).unwrap();
        assert_eq!(f.rgb, vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
        assert_eq!(
            header_stamp(&image("mono8", 1, 1, 1, vec![9])),
            Some(1_000_000_005)
        );
    }

    #[test]
    fn mono_and_rgba_expand_to_rgb() {
        let f = frame("sensor_msgs/Image", &image("mono8", 2, 1, 2, vec![10, 20])).unwrap();
        assert_eq!(f.rgb, vec![10, 10, 10, 20, 20, 20]);
        let f = frame(
            "sensor_msgs/Image",
            &image("rgba8", 1, 1, 4, vec![1, 2, 3, 255]),
        )
        .unwrap();
        assert_eq!(f.rgb, vec![1, 2, 3]);
    }

    #[test]
    fn data_length_must_match_height_times_step() {
        let e = frame("sensor_msgs/Image", &image("rgb8", 2, 2, 6, vec![0; 11])).unwrap_err();
        assert_eq!(e.field, "data");
        assert!(e.message.contains("height x step = 2 x 6 = 12"), "{e}");
    }

    #[test]
    fn twist_maps_to_six_dims() {
        let v = from_json(
            &json!({"linear": {"x": 1.0, "y": 2.0, "z": 3.0}, "angular": {"x": 4.0, "y": 5.0, "z": 6.0}}),
        );
        assert_eq!(
            vector("geometry_msgs/Twist", &v).unwrap(),
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        );
    }
}
