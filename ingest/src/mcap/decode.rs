//! The two decoding passes: every mapped message decoded, frames kept while they
//! fit the frame memory, and the frames not kept decoded again as the steps need them.

use super::messages::{
    absent, at, decode_value, header_fields, mapped_channel, Channel, Log, Role, Salvage,
};
use super::steps::{Camera, Emitter};
use crate::error::IngestError;
use crate::ros_types::{self, FieldError, Frame};
use crate::source::StepSink;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Pixels the first pass keeps by default, at most: a log whose frames fit is decoded once;
/// a longer one keeps only its frames' stamps, and a second pass over the file
/// decodes each frame as the chunk that needs it is built, so resident memory stays
/// bounded however long the log is.
pub const KEPT_FRAME_BYTES: usize = 256 << 20;

/// An image message: its place among its topic's messages, and its frame when the
/// first pass kept it.
pub(super) struct ImageRef {
    pub(super) index: u64,
    pub(super) frame: Option<Frame>,
}

/// Everything decoded from the mapped topics.
pub(super) struct Decoded {
    pub(super) images: Vec<(u64, ImageRef)>,
    pub(super) wrist: Vec<(u64, ImageRef)>,
    pub(super) vectors: HashMap<Role, Vec<(u64, Vec<f64>, u64)>>,
    pub(super) counts: BTreeMap<String, u64>,
    /// Bytes of the frames kept so far (counting the one that went past the budget).
    pub(super) kept_bytes: usize,
    /// Most bytes of frames to keep.
    pub(super) budget: usize,
    /// Each camera's frame size, from its first decoded frame.
    pub(super) sizes: HashMap<Role, (usize, usize)>,
    /// Set when the log was damaged and salvaged.
    pub(super) salvage: Option<Salvage>,
    /// The action topic's message type and its first message's width.
    pub(super) action: Option<(String, usize)>,
}

impl Decoded {
    /// Nothing decoded yet; at most `budget` bytes of frames to keep.
    pub(super) fn new(budget: usize) -> Self {
        Decoded {
            images: Vec::new(),
            wrist: Vec::new(),
            vectors: HashMap::new(),
            counts: BTreeMap::new(),
            kept_bytes: 0,
            budget,
            sizes: HashMap::new(),
            action: None,
            salvage: None,
        }
    }

    /// Whether every image message's frame is kept so far.
    pub(super) fn keeping(&self) -> bool {
        self.kept_bytes <= self.budget
    }

    /// Keeps `frame` while the kept frames fit the budget; past that, drops every
    /// kept frame (the second pass decodes them).
    fn keep(&mut self, frame: Frame) -> Option<Frame> {
        self.kept_bytes += frame.rgb.len();
        if self.keeping() {
            return Some(frame);
        }
        for (_, r) in self.images.iter_mut().chain(self.wrist.iter_mut()) {
            r.frame = None;
        }
        None
    }
}

/// Checks that `frame` has the size of its camera's first frame.
fn same_size(
    sizes: &mut HashMap<Role, (usize, usize)>,
    role: Role,
    frame: &Frame,
) -> Result<(), FieldError> {
    let (h, w) = *sizes.entry(role).or_insert((frame.height, frame.width));
    if (h, w) != (frame.height, frame.width) {
        return Err(FieldError {
            field: "height".into(),
            message: format!(
                "frame is {}x{}, earlier frames are {h}x{w}",
                frame.height, frame.width
            ),
        });
    }
    Ok(())
}

/// The camera an image role feeds.
pub(super) fn camera(role: Role) -> Camera {
    if role == Role::Wrist {
        Camera::Wrist
    } else {
        Camera::Agent
    }
}

/// The first pass: every mapped message decoded; frames kept while they fit
/// the frame memory, else only their stamps.
pub(super) fn decode_all<'a>(
    file: &str,
    stream: impl Iterator<Item = mcap::McapResult<mcap::Message<'a>>>,
    roles: &BTreeMap<String, Vec<Role>>,
    frame_memory: usize,
) -> Result<Decoded, IngestError> {
    let mut channels: HashMap<u16, Option<Channel>> = HashMap::new();
    let mut out = Decoded::new(frame_memory);
    let mut seen_topics = BTreeSet::new();
    for (seen, msg) in stream.enumerate() {
        let msg = msg.map_err(|e| {
            IngestError::invalid(
                file,
                format!("after message {seen}"),
                format!("corrupt MCAP data: {e}"),
            )
        })?;
        let topic = msg.channel.topic.as_str();
        if !seen_topics.contains(topic) {
            seen_topics.insert(topic.to_string());
        }
        let Some(ch) = mapped_channel(&mut channels, file, &msg, roles)? else {
            continue;
        };
        let index = out.counts.entry(topic.to_string()).or_default();
        let i = *index;
        *index += 1;
        let images_only = ch
            .roles
            .iter()
            .all(|r| matches!(r, Role::Image | Role::Wrist));
        // Only the stamp of a frame not kept is needed: the second pass decodes it.
        let fields = if images_only && !out.keeping() {
            header_fields(ch)
        } else {
            usize::MAX
        };
        let value = decode_value(file, ch, (topic, i), &msg.data, fields)?;
        let stamp = ros_types::header_stamp(&value).unwrap_or(msg.log_time);
        let bad = |e: FieldError| IngestError::invalid(file, at(topic, i, &e.field), e.message);
        for &role in &ch.roles {
            match role {
                Role::Image | Role::Wrist => {
                    let frame = if out.keeping() {
                        let frame = ros_types::frame(&ch.type_name, &value).map_err(bad)?;
                        same_size(&mut out.sizes, role, &frame).map_err(bad)?;
                        out.keep(frame)
                    } else {
                        None
                    };
                    let list = if role == Role::Image {
                        &mut out.images
                    } else {
                        &mut out.wrist
                    };
                    list.push((stamp, ImageRef { index: i, frame }));
                }
                role => {
                    let v = ros_types::vector(&ch.type_name, &value).map_err(bad)?;
                    if role == Role::Action && out.action.is_none() {
                        out.action = Some((ch.type_name.clone(), v.len()));
                    }
                    out.vectors.entry(role).or_default().push((stamp, v, i));
                }
            }
        }
    }
    for topic in roles.keys() {
        if !out.counts.contains_key(topic) {
            let present: BTreeSet<&str> = seen_topics.iter().map(String::as_str).collect();
            return Err(absent(file, topic, &present));
        }
    }
    Ok(out)
}

/// The second pass: the frames the first did not keep, decoded in file order and
/// offered to `emitter`, until every step is pushed.
pub(super) fn decode_frames(
    log: &Log<'_>,
    sizes: &mut HashMap<Role, (usize, usize)>,
    emitter: &mut Emitter<'_>,
    sink: &mut dyn StepSink,
) -> Result<(), IngestError> {
    let file = log.file;
    let mut channels: HashMap<u16, Option<Channel>> = HashMap::new();
    let mut counts: HashMap<String, u64> = HashMap::new();
    for msg in log.messages()? {
        // The first pass read this far without damage; a salvaged log's steps
        // all lie before its first damaged record.
        let Ok(msg) = msg else { break };
        let Some(ch) = mapped_channel(&mut channels, file, &msg, log.roles)? else {
            continue;
        };
        let topic = msg.channel.topic.as_str();
        let index = counts.entry(topic.to_string()).or_default();
        let i = *index;
        *index += 1;
        let images: Vec<Role> = ch
            .roles
            .iter()
            .copied()
            .filter(|r| matches!(r, Role::Image | Role::Wrist))
            .collect();
        if images.is_empty() {
            continue;
        }
        // Every frame is decoded, used or not, so a log is refused for a bad
        // frame whichever pass decodes it.
        let bad = |e: FieldError| IngestError::invalid(file, at(topic, i, &e.field), e.message);
        let value = decode_value(file, ch, (topic, i), &msg.data, usize::MAX)?;
        let frame = ros_types::frame(&ch.type_name, &value).map_err(bad)?;
        for &role in &images {
            same_size(sizes, role, &frame).map_err(bad)?;
        }
        let wanted: Vec<Role> = images
            .into_iter()
            .filter(|&r| emitter.wants((camera(r), i)))
            .collect();
        if let Some((&last, rest)) = wanted.split_last() {
            for &role in rest {
                emitter.offer((camera(role), i), frame.clone(), sink)?;
            }
            emitter.offer((camera(last), i), frame, sink)?;
        }
    }
    if emitter.done() {
        return Ok(());
    }
    Err(IngestError::invalid(
        file,
        "frames",
        "frames the first pass found are missing in the second (did the file change while it was read?)",
    ))
}
