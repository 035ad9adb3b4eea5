//! The log's messages: read through the chunk index or streamed, cut at the
//! first damaged record when salvaging, and the mapped channels with their decoders.

use crate::cdr;
use crate::cdr::Value;
use crate::error::IngestError;
use crate::mapping::TopicMapping;
use crate::ros2msg::{self, normalise};
use crate::ros_types;
use mcap::read::Options;
use std::collections::hash_map::Entry;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// What salvage recovered of a damaged log: the messages read before the first
/// damaged record, and that record's error. How many messages came after it is
/// not recorded anywhere in a log cut short (the counts live in its summary, which
/// a crashed recorder never writes), so the loss is given as where it begins.
#[derive(Debug, Clone, Default)]
pub(super) struct Salvage {
    pub(super) recovered_messages: u64,
    pub(super) damage: String,
}

/// What a mapped topic feeds.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub(super) enum Role {
    Image,
    Wrist,
    Action,
    Joint,
    Gripper,
}

/// How a channel's messages are decoded.
pub(super) enum Decoder {
    Cdr(ros2msg::Schema),
    Json,
}

pub(super) struct Channel {
    pub(super) roles: Vec<Role>,
    pub(super) type_name: String,
    pub(super) decoder: Decoder,
}

/// What each mapped topic feeds; one topic may feed several roles (a
/// JointState topic for both joints and gripper, say).
pub(super) fn roles(m: &TopicMapping) -> BTreeMap<String, Vec<Role>> {
    let mut out: BTreeMap<String, Vec<Role>> = BTreeMap::new();
    for (t, r) in [
        (&m.image_topic, Role::Image),
        (&m.wrist_image_topic, Role::Wrist),
        (&m.action_topic, Role::Action),
        (&m.joint_topic, Role::Joint),
        (&m.gripper_topic, Role::Gripper),
    ] {
        if let Some(t) = t {
            out.entry(t.clone()).or_default().push(r);
        }
    }
    out
}

/// One mapped log: its bytes, its summary when it has one, and what its topics feed.
pub(super) struct Log<'a> {
    pub(super) file: &'a str,
    pub(super) buf: &'a [u8],
    pub(super) summary: Option<&'a mcap::read::Summary>,
    pub(super) roles: &'a BTreeMap<String, Vec<Role>>,
    /// Read past a missing end (a log cut short).
    pub(super) salvage: bool,
    /// Drops the pages of a range of the file read to its end.
    pub(super) release: &'a dyn Fn(u64, u64),
}

impl<'a> Log<'a> {
    /// The log's messages, from the start (see [`messages`]).
    pub(super) fn messages(&self) -> Result<Messages<'a>, IngestError> {
        messages(
            self.buf,
            self.summary,
            self.roles,
            self.salvage,
            self.release,
        )
        .map_err(|e| IngestError::Unreadable {
            file: self.file.to_string(),
            message: format!("not a readable MCAP file: {e}"),
        })
    }
}

/// The error of a mapped topic the log does not have.
pub(super) fn absent(file: &str, topic: &str, present: &BTreeSet<&str>) -> IngestError {
    let list: Vec<&str> = present.iter().copied().collect();
    IngestError::invalid(
        file,
        format!("topic {topic}"),
        format!(
            "mapped topic is absent from the file (topics: {})",
            list.join(", ")
        ),
    )
}

/// Where message `index` of `topic` (and its `field`) is, for an error.
pub(super) fn at(topic: &str, index: u64, field: &str) -> String {
    if field.is_empty() {
        format!("topic {topic}, message {index}")
    } else {
        format!("topic {topic}, message {index}, field {field}")
    }
}

/// The mapped channel a message is on, decided once per channel (unmapped ones are
/// `None`).
pub(super) fn mapped_channel<'c>(
    channels: &'c mut HashMap<u16, Option<Channel>>,
    file: &str,
    msg: &mcap::Message<'_>,
    roles: &BTreeMap<String, Vec<Role>>,
) -> Result<Option<&'c Channel>, IngestError> {
    let ch = match channels.entry(msg.channel.id) {
        Entry::Occupied(e) => e.into_mut(),
        Entry::Vacant(e) => e.insert(
            roles
                .get(msg.channel.topic.as_str())
                .map(|r| channel_for(file, &msg.channel, r.clone()))
                .transpose()?,
        ),
    };
    Ok(ch.as_ref())
}

/// Decodes message `i` of its topic by the channel's schema (of a CDR message,
/// only its first `fields` fields).
pub(super) fn decode_value(
    file: &str,
    ch: &Channel,
    (topic, i): (&str, u64),
    data: &[u8],
    fields: usize,
) -> Result<Value, IngestError> {
    match &ch.decoder {
        Decoder::Cdr(schema) => cdr::decode_prefix(schema, data, fields).map_err(|e| {
            IngestError::invalid(file, at(topic, i, ""), format!("cannot decode CDR: {e}"))
        }),
        Decoder::Json => {
            let j: serde_json::Value = serde_json::from_slice(data).map_err(|e| {
                IngestError::invalid(file, at(topic, i, ""), format!("invalid JSON: {e}"))
            })?;
            Ok(ros_types::from_json(&j))
        }
    }
}

/// How many leading fields of an image message the first pass decodes when it does
/// not keep the frame: its `header` alone when the message starts with one.
pub(super) fn header_fields(ch: &Channel) -> usize {
    match &ch.decoder {
        Decoder::Cdr(schema)
            if schema
                .root_def()
                .fields
                .first()
                .is_some_and(|f| f.name == "header") =>
        {
            1
        }
        _ => usize::MAX,
    }
}

/// A message owning its data, seen as one that may borrow from the file.
pub(super) fn borrowed<'a>(m: mcap::Message<'static>) -> mcap::Message<'a> {
    m
}

pub(super) type Messages<'a> = Box<dyn Iterator<Item = mcap::McapResult<mcap::Message<'a>>> + 'a>;

/// The messages of the file in order: through the chunk index when the file has
/// one (skipping chunks without a mapped channel), else by streaming every record.
/// Chunk CRCs are checked either way. `release(offset, len)` is told of each
/// indexed chunk read to its end.
pub(super) fn messages<'a>(
    buf: &'a [u8],
    summary: Option<&'a mcap::read::Summary>,
    roles: &BTreeMap<String, Vec<Role>>,
    salvage: bool,
    release: &'a dyn Fn(u64, u64),
) -> mcap::McapResult<Messages<'a>> {
    let Some(s) = summary.filter(|s| !s.chunk_indexes.is_empty()) else {
        let options = if salvage {
            Options::ValidateChunkCrcs | Options::IgnoreEndMagic
        } else {
            Options::ValidateChunkCrcs.into()
        };
        let stream = mcap::MessageStream::new_with_options(buf, options)?;
        return Ok(Box::new(stream.map(|r| r.map(borrowed))));
    };
    let wanted: BTreeSet<u16> = s
        .channels
        .values()
        .filter(|c| roles.contains_key(&c.topic))
        .map(|c| c.id)
        .collect();
    let mut chunks: Vec<_> = s
        .chunk_indexes
        .iter()
        .filter(|c| {
            c.message_index_offsets.is_empty()
                || c.message_index_offsets.keys().any(|k| wanted.contains(k))
        })
        .collect();
    chunks.sort_by_key(|c| c.chunk_start_offset);
    let mut read: Option<(u64, u64)> = None;
    Ok(Box::new(chunks.into_iter().flat_map(
        move |c| -> Messages<'a> {
            // The chunk before this one is done with: its pages may go.
            if let Some((offset, len)) = read.replace((c.chunk_start_offset, c.chunk_length)) {
                release(offset, len);
            }
            match s.stream_chunk(buf, c) {
                Ok(it) => Box::new(it),
                Err(e) => Box::new(std::iter::once(Err(e))),
            }
        },
    )))
}

/// `messages` up to its first error, which ends the stream and is kept, with the
/// count of messages before it, in `salvage`.
pub(super) fn until_damaged<'a, 's>(
    messages: Messages<'a>,
    salvage: &'s std::cell::RefCell<Option<Salvage>>,
) -> impl Iterator<Item = mcap::McapResult<mcap::Message<'a>>> + 's
where
    'a: 's,
{
    let mut read = 0u64;
    messages
        .map_while(move |m| match m {
            Ok(m) => {
                read += 1;
                Some(m)
            }
            Err(e) => {
                *salvage.borrow_mut() = Some(Salvage {
                    recovered_messages: read,
                    damage: e.to_string(),
                });
                None
            }
        })
        .map(Ok)
}

/// The mapped channel `ch` with its decoder, from its schema.
pub(super) fn channel_for(
    file: &str,
    ch: &mcap::Channel,
    roles: Vec<Role>,
) -> Result<Channel, IngestError> {
    let topic = &ch.topic;
    let bad = |m: String| IngestError::invalid(file, format!("topic {topic}"), m);
    let schema = ch
        .schema
        .as_ref()
        .ok_or_else(|| bad("channel has no schema".into()))?;
    let type_name = normalise(&schema.name);
    let decoder = match (ch.message_encoding.as_str(), schema.encoding.as_str()) {
        ("cdr", "ros2msg") => {
            let text = std::str::from_utf8(&schema.data).map_err(|_| bad("schema is not UTF-8".into()))?;
            Decoder::Cdr(ros2msg::parse(&schema.name, text).map_err(|e| bad(format!("bad ros2msg schema: {e}")))?)
        }
        ("json", _) => Decoder::Json,
        (m, s) => return Err(bad(format!("unknown schema: message encoding `{m}` with schema encoding `{s}` (supported: cdr + ros2msg, json)"))),
    };
    Ok(Channel {
        roles,
        type_name,
        decoder,
    })
}
