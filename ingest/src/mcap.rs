//! Reader for ROS 2 MCAP logs: decodes the mapped topics by their schemas (CDR with
//! `ros2msg` definitions, or JSON), resamples them onto one clock and yields one
//! episode per file (or per run of actions, with `split_on_gap`).

use crate::cdr;
use crate::cdr::Value;
use crate::error::IngestError;
use crate::mapping::{MappingError, TopicMapping};
use crate::mcap_steps::{Camera, Emitter, PlannedEpisode, PlannedStep};
use crate::resample::{fixed_clock, median_period, split_on_gap, Matching, Stream};
use crate::ros2msg::{self, normalise};
use crate::ros_types::{self, FieldError, Frame};
use crate::source::{EpisodeMeta, EpisodeSummary, SourceMeta, SourceReader, StepSink};
use mcap::read::Options;
use serde_json::json;
use std::collections::hash_map::Entry;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

/// `source_format` of episodes read by [`McapReader`].
pub const FORMAT: &str = "ros2_mcap";

/// Reads MCAP logs with a fixed topic mapping.
#[derive(Debug, Clone)]
pub struct McapReader {
    mapping: TopicMapping,
    salvage: bool,
    frame_memory: usize,
}

impl McapReader {
    /// A reader for `mapping` (checked: image and action topics are required).
    pub fn new(mapping: TopicMapping) -> Result<McapReader, MappingError> {
        mapping.validate()?;
        Ok(McapReader {
            mapping,
            salvage: false,
            frame_memory: KEPT_FRAME_BYTES,
        })
    }

    /// Keeps at most `bytes` of frames from the first pass over a log (default
    /// [`KEPT_FRAME_BYTES`]); a log with more is read in two passes, its frames
    /// decoded chunk by chunk in the second.
    pub fn with_frame_memory(mut self, bytes: usize) -> McapReader {
        self.frame_memory = bytes;
        self
    }

    /// With `salvage`, a truncated or damaged log (a recorder that crashed) yields
    /// the messages before its first damaged record instead of being refused, and
    /// its episodes' attrs say so (`attrs.salvage`).
    pub fn with_salvage(mut self, salvage: bool) -> McapReader {
        self.salvage = salvage;
        self
    }
}

/// What salvage recovered of a damaged log: the messages read before the first
/// damaged record, and that record's error. How many messages came after it is
/// not recorded anywhere in a log cut short (the counts live in its summary, which
/// a crashed recorder never writes), so the loss is given as where it begins.
#[derive(Debug, Clone, Default)]
struct Salvage {
    recovered_messages: u64,
    damage: String,
}

#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
enum Role {
    Image,
    Wrist,
    Action,
    Joint,
    Gripper,
}

enum Decoder {
    Cdr(ros2msg::Schema),
    Json,
}

struct Channel {
    roles: Vec<Role>,
    type_name: String,
    decoder: Decoder,
}

/// Pixels the first pass keeps by default, at most: a log whose frames fit is decoded once;
/// a longer one keeps only its frames' stamps, and a second pass over the file
/// decodes each frame as the chunk that needs it is built, so resident memory stays
/// bounded however long the log is.
pub const KEPT_FRAME_BYTES: usize = 256 << 20;

/// An image message: its place among its topic's messages, and its frame when the
/// first pass kept it.
struct ImageRef {
    index: u64,
    frame: Option<Frame>,
}

/// Everything decoded from the mapped topics.
struct Decoded {
    images: Vec<(u64, ImageRef)>,
    wrist: Vec<(u64, ImageRef)>,
    vectors: HashMap<Role, Vec<(u64, Vec<f64>, u64)>>,
    counts: BTreeMap<String, u64>,
    /// Bytes of the frames kept so far (counting the one that went past the budget).
    kept_bytes: usize,
    /// Most bytes of frames to keep.
    budget: usize,
    /// Each camera's frame size, from its first decoded frame.
    sizes: HashMap<Role, (usize, usize)>,
    /// Set when the log was damaged and salvaged.
    salvage: Option<Salvage>,
    /// The action topic's message type and its first message's width.
    action: Option<(String, usize)>,
}

impl Decoded {
    /// Nothing decoded yet; at most `budget` bytes of frames to keep.
    fn new(budget: usize) -> Self {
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
    fn keeping(&self) -> bool {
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

impl SourceReader for McapReader {
    fn format(&self) -> &'static str {
        FORMAT
    }

    fn extensions(&self) -> &'static [&'static str] {
        &["mcap"]
    }

    fn read_into(
        &self,
        path: &Path,
        dataset: Option<&str>,
        sink: &mut dyn StepSink,
    ) -> Result<SourceMeta, IngestError> {
        let file = path.display().to_string();
        let unreadable = |m: String| IngestError::Unreadable {
            file: file.clone(),
            message: m,
        };
        let f = std::fs::File::open(path).map_err(|e| unreadable(e.to_string()))?;
        // Memory-mapped: pages are read as the stream reaches them, never the file at once.
        // SAFETY: mapping a file is unsound only if it changes while mapped (the
        // slice would change under the reader, or a truncation would SIGBUS). The map
        // is read-only and dropped before `read` returns, nothing in raidstore writes
        // a source it ingests, and a source is a finished log by contract (its sha256
        // is its identity), so no writer exists while it is read.
        let buf = unsafe { memmap2::Mmap::map(&f) }.map_err(|e| unreadable(e.to_string()))?;
        let summary = match mcap::read::Summary::read(&buf) {
            Ok(summary) => summary,
            // A crashed recorder leaves no summary and no end magic: stream the data.
            Err(_) if self.salvage => None,
            Err(e) => {
                return Err(unreadable(format!(
                    "not a readable MCAP file (truncated, or not MCAP? --salvage reads what is complete): {e}"
                )))
            }
        };
        let roles = self.roles();
        if let Some(s) = &summary {
            let present: BTreeSet<&str> = s.channels.values().map(|c| c.topic.as_str()).collect();
            for topic in roles.keys() {
                if !present.contains(topic.as_str()) {
                    return Err(absent(&file, topic, &present));
                }
            }
        }
        let release = |offset: u64, len: u64| {
            // SAFETY: the map is a read-only view of a file; dropping its pages only
            // makes a later read fault them in again from the page cache or the file.
            // Resident memory would otherwise grow to the whole log as it is read.
            let dropped = unsafe {
                buf.unchecked_advise_range(
                    memmap2::UncheckedAdvice::DontNeed,
                    offset as usize,
                    len as usize,
                )
            };
            if let Err(e) = dropped {
                tracing::debug!("{file}: madvise: {e}");
            }
        };
        let log = Log {
            file: &file,
            buf: &buf,
            summary: summary.as_ref(),
            roles: &roles,
            salvage: self.salvage,
            release: &release,
        };
        let salvage = std::cell::RefCell::new(None);
        let decoded = if self.salvage {
            self.decode_all(&file, until_damaged(log.messages()?, &salvage), &roles)?
        } else {
            self.decode_all(&file, log.messages()?, &roles)?
        };
        let mut decoded = Decoded {
            salvage: salvage.into_inner(),
            ..decoded
        };
        let (episodes, plan) =
            self.assemble(&file, path, dataset, &mut decoded, summary.is_some())?;
        let mut emitter = Emitter::new(&file, plan);
        for (role, refs) in [(Role::Image, decoded.images), (Role::Wrist, decoded.wrist)] {
            for (_, r) in refs {
                if let Some(frame) = r.frame {
                    emitter.offer((camera(role), r.index), frame, sink)?;
                }
            }
        }
        if !emitter.done() {
            self.decode_frames(&log, &mut decoded.sizes, &mut emitter, sink)?;
        }
        Ok(SourceMeta {
            attrs: json!({ "mapping": &self.mapping, "indexed": summary.is_some() }),
            episodes,
        })
    }
}

/// The camera an image role feeds.
fn camera(role: Role) -> Camera {
    if role == Role::Wrist {
        Camera::Wrist
    } else {
        Camera::Agent
    }
}

/// One mapped log: its bytes, its summary when it has one, and what its topics feed.
struct Log<'a> {
    file: &'a str,
    buf: &'a [u8],
    summary: Option<&'a mcap::read::Summary>,
    roles: &'a BTreeMap<String, Vec<Role>>,
    /// Read past a missing end (a log cut short).
    salvage: bool,
    /// Drops the pages of a range of the file read to its end.
    release: &'a dyn Fn(u64, u64),
}

impl<'a> Log<'a> {
    /// The log's messages, from the start (see [`messages`]).
    fn messages(&self) -> Result<Messages<'a>, IngestError> {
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

fn absent(file: &str, topic: &str, present: &BTreeSet<&str>) -> IngestError {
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

fn at(topic: &str, index: u64, field: &str) -> String {
    if field.is_empty() {
        format!("topic {topic}, message {index}")
    } else {
        format!("topic {topic}, message {index}, field {field}")
    }
}

/// The mapped channel a message is on, decided once per channel (unmapped ones are
/// `None`).
fn mapped_channel<'c>(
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
fn decode_value(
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
fn header_fields(ch: &Channel) -> usize {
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

impl McapReader {
    /// What each mapped topic feeds; one topic may feed several roles (a
    /// JointState topic for both joints and gripper, say).
    fn roles(&self) -> BTreeMap<String, Vec<Role>> {
        let m = &self.mapping;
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

    /// The first pass: every mapped message decoded; frames kept while they fit
    /// the frame memory, else only their stamps.
    fn decode_all<'a>(
        &self,
        file: &str,
        stream: impl Iterator<Item = mcap::McapResult<mcap::Message<'a>>>,
        roles: &BTreeMap<String, Vec<Role>>,
    ) -> Result<Decoded, IngestError> {
        let mut channels: HashMap<u16, Option<Channel>> = HashMap::new();
        let mut out = Decoded::new(self.frame_memory);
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
    fn decode_frames(
        &self,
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

    /// Resamples the decoded topics onto the clock: one episode per run of actions,
    /// each with its steps planned.
    fn assemble(
        &self,
        file: &str,
        path: &Path,
        dataset: Option<&str>,
        d: &mut Decoded,
        indexed: bool,
    ) -> Result<(Vec<EpisodeSummary>, Vec<PlannedEpisode>), IngestError> {
        let m = &self.mapping;
        let action_topic = m.action_topic.as_deref().unwrap_or_default();
        let s = streams(file, action_topic, d)?;
        let (ticks, al) = clock(m, &s);
        let runs = match m.split_on_gap {
            Some(gap) => split_on_gap(&s.actions.stamps, (gap * 1e9) as u64),
            None => vec![(0, u64::MAX - al.tolerance)],
        };
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("log");
        let dataset = dataset
            .map(str::to_string)
            .or_else(|| m.dataset.clone())
            .unwrap_or_else(|| "mcap".into());
        let task_name = m.task_name.clone().unwrap_or_else(|| stem.to_string());
        for w in self.warnings(d) {
            tracing::warn!("{file}: {w}");
        }
        let (mut episodes, mut plan) = (Vec::new(), Vec::new());
        for (k, (start, end)) in runs.into_iter().enumerate() {
            let tol = al.tolerance;
            let times = ticks
                .iter()
                .copied()
                .filter(|t| *t + tol >= start && *t <= end + tol);
            let (steps, dropped) = s.plan(times, &al);
            if steps.is_empty() {
                continue;
            }
            if dropped > 0 {
                tracing::warn!(
                    "{file}: episode {k}: dropped {dropped} steps with a mapped topic missing within {} ms ({} match)",
                    tol / 1_000_000,
                    al.how
                );
            }
            let demo_key = format!("episode_{k}");
            self.check_joints(file, &steps)?;
            let meta = EpisodeMeta {
                demo_key: demo_key.clone(),
                dataset: dataset.clone(),
                task_index: raid_schemas::tasks::task_index(&dataset, &task_name),
                task_name: task_name.clone(),
                language: m.language.clone().unwrap_or_default(),
                fps: 1e9 / al.period as f64,
                image_convention: "upright".into(),
                attrs: self.attrs(&al, dropped, d, indexed),
            };
            episodes.push(EpisodeSummary {
                meta,
                len: steps.len(),
            });
            plan.push(PlannedEpisode { demo_key, steps });
        }
        if episodes.is_empty() {
            return Err(IngestError::invalid(
                file,
                format!("topic {action_topic}"),
                "no step has every mapped topic within the tolerance",
            ));
        }
        Ok((episodes, plan))
    }

    /// Refuses an episode whose joint vectors change length.
    fn check_joints(&self, file: &str, steps: &[PlannedStep]) -> Result<(), IngestError> {
        let mut widths = steps.iter().filter_map(|s| s.joints.as_ref().map(Vec::len));
        if let Some(width) = widths.next() {
            if widths.any(|w| w != width) {
                let topic = self.mapping.joint_topic.as_deref().unwrap_or_default();
                return Err(IngestError::invalid(
                    file,
                    format!("topic {topic}"),
                    "joint vectors change length between messages",
                ));
            }
        }
        Ok(())
    }

    /// What the mapping asks that the log makes surprising: a `gripper_topic` that a
    /// 7-value action leaves unused, and joint positions stored as the action.
    fn warnings(&self, d: &Decoded) -> Vec<String> {
        let m = &self.mapping;
        let mut out = Vec::new();
        let Some((type_name, width)) = &d.action else {
            return out;
        };
        if let (Some(g), 7) = (&m.gripper_topic, width) {
            out.push(format!(
                "gripper_topic {g} is not used: the action topic's messages carry 7 values, the 7th is the gripper"
            ));
        }
        if type_name.ends_with("JointState") {
            out.push(format!(
                "action_topic {} is a {type_name}: its joint positions are stored as the action, not a commanded end-effector delta",
                m.action_topic.as_deref().unwrap_or_default()
            ));
        }
        out
    }

    /// The episode's `attrs`: the mapping, how topics were aligned, message counts.
    fn attrs(&self, al: &Alignment, dropped: u64, d: &Decoded, indexed: bool) -> serde_json::Value {
        let pairing = match al.how {
            Matching::Nearest => "sample nearest in time to each step time, either side (header stamp, else log time)",
            Matching::Latest => "latest sample at or before each step time (header stamp, else log time)",
        };
        json!({
            "mapping": &self.mapping,
            "alignment": {
                "clock": if self.mapping.rate.is_some() { "fixed_rate" } else { "image_topic" },
                "period_s": al.period as f64 / 1e9,
                "tolerance_s": al.tolerance as f64 / 1e9,
                "match": al.how.as_str(),
                "pairing": pairing,
                "dropped_steps": dropped,
            },
            "messages": d.counts,
            "warnings": self.warnings(d),
            "indexed": indexed,
            "salvage": d.salvage.as_ref().map(|s| json!({
                "salvaged": true,
                "recovered_messages": s.recovered_messages,
                "lost": format!("every record from the first damaged one on ({})", s.damage),
            })),
        })
    }
}

/// The mapped topics as streams, ready to be sampled at step times. Image streams
/// hold each message's place in its topic (its frame, if kept, stays in [`Decoded`]).
struct Streams {
    images: Stream<u64>,
    wrist: Option<Stream<u64>>,
    actions: Stream<Vec<f64>>,
    joints: Option<Stream<Vec<f64>>>,
    gripper: Option<Stream<f64>>,
}

/// The clock period and the rule every topic is sampled by.
struct Alignment {
    period: u64,
    tolerance: u64,
    how: Matching,
}

impl Alignment {
    /// Index of the sample of `s` that step time `t` takes, if one is in reach.
    fn sample<T>(&self, s: &Stream<T>, t: u64) -> Option<usize> {
        s.at(t, self.tolerance, self.how)
    }
}

/// Moves the decoded topics into streams, checking every action's length.
fn streams(file: &str, action_topic: &str, d: &mut Decoded) -> Result<Streams, IngestError> {
    let gripper = d.vectors.get(&Role::Gripper).map(|v| {
        Stream::from_unsorted(
            v.iter()
                .map(|(t, x, _)| (*t, x.first().copied().unwrap_or(0.0)))
                .collect(),
        )
    });
    let actions = d.vectors.remove(&Role::Action).unwrap_or_default();
    for (_, a, i) in &actions {
        let ok = a.len() == 7 || (a.len() == 6 && gripper.is_some());
        if !ok {
            let field = if a.len() == 6 { "gripper" } else { "data" };
            return Err(IngestError::invalid(
                file,
                at(action_topic, *i, field),
                format!(
                    "action has {} values, expected 7 (or 6 from a Twist plus --gripper-topic)",
                    a.len()
                ),
            ));
        }
    }
    let places = |refs: &[(u64, ImageRef)]| {
        Stream::from_unsorted(refs.iter().map(|(t, r)| (*t, r.index)).collect())
    };
    Ok(Streams {
        images: places(&d.images),
        wrist: (!d.wrist.is_empty()).then(|| places(&d.wrist)),
        actions: Stream::from_unsorted(actions.into_iter().map(|(t, a, _)| (t, a)).collect()),
        joints: d
            .vectors
            .remove(&Role::Joint)
            .map(|v| Stream::from_unsorted(v.into_iter().map(|(t, x, _)| (t, x)).collect())),
        gripper,
    })
}

/// The step times (the image stamps, or a fixed rate) and how samples are paired
/// with them; the default tolerance depends on the matching rule.
fn clock(m: &TopicMapping, s: &Streams) -> (Vec<u64>, Alignment) {
    let period = match m.rate {
        Some(hz) => (1e9 / hz) as u64,
        None => median_period(&s.images.stamps).unwrap_or(50_000_000),
    };
    let how = m.matching.unwrap_or_default();
    let tolerance = m
        .tolerance
        .map(|s| (s * 1e9) as u64)
        .unwrap_or_else(|| how.default_tolerance(period));
    let times = match m.rate {
        Some(_) => {
            let images = &s.images.stamps;
            let start = images[0].max(s.actions.stamps.first().copied().unwrap_or(0));
            fixed_clock(start, *images.last().unwrap_or(&start), period)
        }
        None => s.images.stamps.clone(),
    };
    let al = Alignment {
        period,
        tolerance,
        how,
    };
    (times, al)
}

impl Streams {
    /// What step time `t` takes, or `None` when a mapped topic has no sample in reach.
    fn pick(&self, t: u64, al: &Alignment) -> Option<PlannedStep> {
        let image = al.sample(&self.images, t)?;
        let a = &self.actions.values[al.sample(&self.actions, t)?];
        let wrist = match &self.wrist {
            Some(w) => Some((Camera::Wrist, w.values[al.sample(w, t)?])),
            None => None,
        };
        let joints = match &self.joints {
            Some(j) => Some(j.values[al.sample(j, t)?].clone()),
            None => None,
        };
        let gripper = if a.len() == 6 {
            let g = self.gripper.as_ref()?;
            g.values[al.sample(g, t)?]
        } else {
            a[6]
        };
        let mut action = [0f32; 7];
        for (x, v) in action.iter_mut().zip(&a[..6]) {
            *x = *v as f32;
        }
        action[6] = gripper as f32;
        Some(PlannedStep {
            agent: (Camera::Agent, self.images.values[image]),
            wrist,
            action,
            joints,
        })
    }

    /// The steps at `times`, dropping (and counting) those missing a mapped topic.
    fn plan(&self, times: impl Iterator<Item = u64>, al: &Alignment) -> (Vec<PlannedStep>, u64) {
        let (mut steps, mut dropped) = (Vec::new(), 0);
        for t in times {
            match self.pick(t, al) {
                Some(step) => steps.push(step),
                None => dropped += 1,
            }
        }
        (steps, dropped)
    }
}

/// A message owning its data, seen as one that may borrow from the file.
fn borrowed<'a>(m: mcap::Message<'static>) -> mcap::Message<'a> {
    m
}

type Messages<'a> = Box<dyn Iterator<Item = mcap::McapResult<mcap::Message<'a>>> + 'a>;

/// The messages of the file in order: through the chunk index when the file has
/// one (skipping chunks without a mapped channel), else by streaming every record.
/// Chunk CRCs are checked either way. `release(offset, len)` is told of each
/// indexed chunk read to its end.
fn messages<'a>(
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
fn until_damaged<'a, 's>(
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

fn channel_for(file: &str, ch: &mcap::Channel, roles: Vec<Role>) -> Result<Channel, IngestError> {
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
