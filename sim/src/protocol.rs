//! The framing between raidstore and a simulator worker (the Python side is
//! `sim/python/raidsim_protocol.py`): a message is a `u32` little-endian length,
//! then a `u32` header length, a small UTF-8 JSON header, and the raw blobs the
//! header lists under `blobs`, back to back. Frames travel as raw bytes, never as
//! JSON lists of pixels.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::io::{self, Read, Write};

/// Version of the protocol both sides speak (checked by `hello`).
pub const PROTOCOL: u32 = 1;
/// Largest message either side accepts (a frame of 4K RGB is ~25 MB).
pub const MAX_MESSAGE: usize = 256 << 20;

/// How one blob is described in the header.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BlobInfo {
    /// Name, e.g. a camera (`agentview`) or `sim_state`.
    pub name: String,
    /// Element type: `u8`, `f32` or `f64` (little-endian).
    pub dtype: String,
    /// Shape in elements.
    pub shape: Vec<usize>,
    /// Length in bytes.
    pub len: usize,
}

/// One message: a JSON header (an object) and its blobs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Message {
    /// The header fields, without `blobs` (which [`Message::blobs`] carries).
    pub header: Map<String, Value>,
    /// The blobs, in order, with their descriptions.
    pub blobs: Vec<(BlobInfo, Vec<u8>)>,
}

/// Why a message could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The stream ended (the worker exited or closed its output).
    #[error("the worker closed its output")]
    Closed,
    /// Reading failed.
    #[error("reading from the worker: {0}")]
    Io(#[from] io::Error),
    /// The bytes are not a message.
    #[error("malformed message from the worker: {0}")]
    Malformed(String),
}

impl Message {
    /// A message with header `fields` (a JSON object) and no blobs.
    pub fn new(fields: Value) -> Self {
        let header = match fields {
            Value::Object(map) => map,
            other => Map::from_iter([("value".to_string(), other)]),
        };
        Message {
            header,
            blobs: Vec::new(),
        }
    }

    /// The blob named `name`, with its description.
    pub fn blob(&self, name: &str) -> Option<&(BlobInfo, Vec<u8>)> {
        self.blobs.iter().find(|(info, _)| info.name == name)
    }

    /// Writes the message as one frame.
    pub fn write_to(&self, w: &mut impl Write) -> io::Result<()> {
        let mut header = self.header.clone();
        let infos: Vec<BlobInfo> = self.blobs.iter().map(|(info, _)| info.clone()).collect();
        header.insert("blobs".into(), serde_json::to_value(infos)?);
        let head = serde_json::to_vec(&Value::Object(header))?;
        let body_len = 4 + head.len() + self.blobs.iter().map(|(_, b)| b.len()).sum::<usize>();
        let mut frame = Vec::with_capacity(4 + body_len);
        frame.extend_from_slice(&u32_len(body_len)?.to_le_bytes());
        frame.extend_from_slice(&u32_len(head.len())?.to_le_bytes());
        frame.extend_from_slice(&head);
        for (_, bytes) in &self.blobs {
            frame.extend_from_slice(bytes);
        }
        w.write_all(&frame)?;
        w.flush()
    }

    /// Reads one frame.
    pub fn read_from(r: &mut impl Read) -> Result<Message, FrameError> {
        let mut len = [0u8; 4];
        read_exact_or_closed(r, &mut len)?;
        let n = u32::from_le_bytes(len) as usize;
        if !(4..=MAX_MESSAGE).contains(&n) {
            return Err(FrameError::Malformed(format!(
                "message length {n} out of range"
            )));
        }
        let mut body = vec![0u8; n];
        read_exact_or_closed(r, &mut body)?;
        Self::parse(&body)
    }

    fn parse(body: &[u8]) -> Result<Message, FrameError> {
        let bad = |m: String| FrameError::Malformed(m);
        let h = u32::from_le_bytes(body[..4].try_into().expect("4 bytes")) as usize;
        let head = body.get(4..4 + h).ok_or_else(|| {
            bad(format!(
                "header length {h} past the end ({} bytes)",
                body.len()
            ))
        })?;
        let mut header: Map<String, Value> = match serde_json::from_slice(head) {
            Ok(Value::Object(map)) => map,
            Ok(_) => return Err(bad("header is not a JSON object".into())),
            Err(e) => return Err(bad(format!("header is not JSON: {e}"))),
        };
        let infos: Vec<BlobInfo> = match header.remove("blobs") {
            Some(v) => serde_json::from_value(v).map_err(|e| bad(format!("blob list: {e}")))?,
            None => Vec::new(),
        };
        let mut at = 4 + h;
        let mut blobs = Vec::with_capacity(infos.len());
        for info in infos {
            let bytes = body.get(at..at + info.len).ok_or_else(|| {
                bad(format!(
                    "blob `{}` of {} bytes runs past the end of the message",
                    info.name, info.len
                ))
            })?;
            at += info.len;
            blobs.push((info, bytes.to_vec()));
        }
        if at != body.len() {
            return Err(bad(format!(
                "{} stray bytes after the blobs",
                body.len() - at
            )));
        }
        Ok(Message { header, blobs })
    }
}

fn u32_len(n: usize) -> io::Result<u32> {
    u32::try_from(n)
        .ok()
        .filter(|&n| n as usize <= MAX_MESSAGE)
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "message too large"))
}

fn read_exact_or_closed(r: &mut impl Read, buf: &mut [u8]) -> Result<(), FrameError> {
    match r.read_exact(buf) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => Err(FrameError::Closed),
        Err(e) => Err(FrameError::Io(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use serde_json::json;

    fn blob(name: &str, bytes: Vec<u8>) -> (BlobInfo, Vec<u8>) {
        let info = BlobInfo {
            name: name.into(),
            dtype: "u8".into(),
            shape: vec![bytes.len()],
            len: bytes.len(),
        };
        (info, bytes)
    }

    proptest! {
        #[test]
        fn messages_round_trip(op in "[a-z]{1,8}", x in any::<f64>().prop_filter("finite", |x| x.is_finite()),
                               blobs in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 0..4)) {
            let mut m = Message::new(json!({"op": op, "x": x}));
            m.blobs = blobs.into_iter().enumerate().map(|(i, b)| blob(&format!("b{i}"), b)).collect();
            let mut buf = Vec::new();
            m.write_to(&mut buf).unwrap();
            let back = Message::read_from(&mut buf.as_slice()).unwrap();
            prop_assert_eq!(back, m);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = Message::read_from(&mut bytes.as_slice());
        }
    }

    #[test]
    fn a_blob_past_the_end_is_malformed_and_names_the_blob() {
        let mut m = Message::new(json!({"op": "step"}));
        m.blobs.push(blob("agentview", vec![1, 2, 3]));
        let mut buf = Vec::new();
        m.write_to(&mut buf).unwrap();
        // Cut the last blob byte and fix up the outer length.
        buf.pop();
        let n = (buf.len() - 4) as u32;
        buf[..4].copy_from_slice(&n.to_le_bytes());
        let err = Message::read_from(&mut buf.as_slice())
            .unwrap_err()
            .to_string();
        assert!(err.contains("agentview"), "{err}");
    }

    #[test]
    fn end_of_stream_is_closed() {
        assert!(matches!(
            Message::read_from(&mut &[][..]),
            Err(FrameError::Closed)
        ));
        assert!(matches!(
            Message::read_from(&mut &[9, 0][..]),
            Err(FrameError::Closed)
        ));
    }
}
