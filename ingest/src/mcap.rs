//! Reader for ROS 2 MCAP logs: decodes the mapped topics by their schemas (CDR with
//! `ros2msg` definitions, or JSON), resamples them onto one clock and yields one
//! episode per file (or per run of actions, with `split_on_gap`).

use crate::cdr;
use crate::error::IngestError;
use crate::mapping::{MappingError, TopicMapping};
use crate::resample::{fixed_clock, median_period, split_on_gap, Matching, Stream};
use crate::ros2msg::{self, normalise};
use crate::ros_types::{self, FieldError, Frame};
use crate::source::{EpisodeData, EpisodeMeta, Matrix, SourceData, SourceReader, StepData};
use crate::validate::validate_steps;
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
}

impl McapReader {
    /// A reader for `mapping` (checked: image and action topics are required).
    pub fn new(mapping: TopicMapping) -> Result<McapReader, MappingError> {
        mapping.validate()?;
        Ok(McapReader {
            mapping,
            salvage: false,
        })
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

/// Everything decoded from the mapped topics.
#[derive(Default)]
struct Decoded {
    images: Vec<(u64, Frame)>,
    wrist: Vec<(u64, Frame)>,
    vectors: HashMap<Role, Vec<(u64, Vec<f64>, u64)>>,
    counts: BTreeMap<String, u64>,
    /// Set when the log was damaged and salvaged.
    salvage: Option<Salvage>,
}

impl SourceReader for McapReader {
    fn format(&self) -> &'static str {
        FORMAT
    }

    fn extensions(&self) -> &'static [&'static str] {
        &["mcap"]
    }

    fn read(&self, path: &Path, dataset: Option<&str>) -> Result<SourceData, IngestError> {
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
        let messages = messages(&buf, summary.as_ref(), &roles, self.salvage)
            .map_err(|e| unreadable(format!("not a readable MCAP file: {e}")))?;
        let salvage = std::cell::RefCell::new(None);
        let decoded = if self.salvage {
            self.decode_all(&file, until_damaged(messages, &salvage), &roles)?
        } else {
            self.decode_all(&file, messages, &roles)?
        };
        let decoded = Decoded {
            salvage: salvage.into_inner(),
            ..decoded
        };
        let episodes = self.assemble(&file, path, dataset, decoded, summary.is_some())?;
        Ok(SourceData {
            attrs: json!({ "mapping": &self.mapping, "indexed": summary.is_some() }),
            episodes,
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

    fn decode_all<'a>(
        &self,
        file: &str,
        stream: impl Iterator<Item = mcap::McapResult<mcap::Message<'a>>>,
        roles: &BTreeMap<String, Vec<Role>>,
    ) -> Result<Decoded, IngestError> {
        let mut channels: HashMap<u16, Option<Channel>> = HashMap::new();
        let mut out = Decoded::default();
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
            // Decided once per channel: unmapped channels stay `None` and are skipped.
            let ch = match channels.entry(msg.channel.id) {
                Entry::Occupied(e) => e.into_mut(),
                Entry::Vacant(e) => e.insert(
                    roles
                        .get(topic)
                        .map(|r| channel_for(file, &msg.channel, r.clone()))
                        .transpose()?,
                ),
            };
            let Some(ch) = ch.as_ref() else { continue };
            let index = out.counts.entry(topic.to_string()).or_default();
            let i = *index;
            *index += 1;
            let value = match &ch.decoder {
                Decoder::Cdr(schema) => cdr::decode(schema, &msg.data).map_err(|e| {
                    IngestError::invalid(file, at(topic, i, ""), format!("cannot decode CDR: {e}"))
                })?,
                Decoder::Json => {
                    let j: serde_json::Value = serde_json::from_slice(&msg.data).map_err(|e| {
                        IngestError::invalid(file, at(topic, i, ""), format!("invalid JSON: {e}"))
                    })?;
                    ros_types::from_json(&j)
                }
            };
            let stamp = ros_types::header_stamp(&value).unwrap_or(msg.log_time);
            let bad = |e: FieldError| IngestError::invalid(file, at(topic, i, &e.field), e.message);
            for &role in &ch.roles {
                match role {
                    Role::Image | Role::Wrist => {
                        let frame = ros_types::frame(&ch.type_name, &value).map_err(bad)?;
                        let list = if role == Role::Image {
                            &mut out.images
                        } else {
                            &mut out.wrist
                        };
                        if let Some((_, first)) = list.first() {
                            if (first.height, first.width) != (frame.height, frame.width) {
                                return Err(bad(FieldError {
                                    field: "height".into(),
                                    message: format!(
                                        "frame is {}x{}, earlier frames are {}x{}",
                                        frame.height, frame.width, first.height, first.width
                                    ),
                                }));
                            }
                        }
                        list.push((stamp, frame));
                    }
                    role => {
                        let v = ros_types::vector(&ch.type_name, &value).map_err(bad)?;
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

    /// Resamples the decoded topics onto the clock: one episode per run of actions.
    fn assemble(
        &self,
        file: &str,
        path: &Path,
        dataset: Option<&str>,
        mut d: Decoded,
        indexed: bool,
    ) -> Result<Vec<EpisodeData>, IngestError> {
        let m = &self.mapping;
        let action_topic = m.action_topic.as_deref().unwrap_or_default();
        let s = streams(file, action_topic, &mut d)?;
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
        let mut episodes = Vec::new();
        for (k, (start, end)) in runs.into_iter().enumerate() {
            let tol = al.tolerance;
            let times = ticks
                .iter()
                .copied()
                .filter(|t| *t + tol >= start && *t <= end + tol);
            let run = s.run(times, &al);
            if run.steps.len == 0 {
                continue;
            }
            if run.dropped > 0 {
                tracing::warn!(
                    "{file}: episode {k}: dropped {} steps with a mapped topic missing within {} ms ({} match)",
                    run.dropped,
                    tol / 1_000_000,
                    al.how
                );
            }
            let meta = EpisodeMeta {
                demo_key: format!("episode_{k}"),
                dataset: dataset.clone(),
                task_index: raid_schemas::tasks::task_index(&dataset, &task_name),
                task_name: task_name.clone(),
                language: m.language.clone().unwrap_or_default(),
                fps: 1e9 / al.period as f64,
                image_convention: "upright".into(),
                attrs: self.attrs(&al, run.dropped, &d, indexed),
            };
            episodes.push(self.episode(file, meta, run, s.wrist.is_some())?);
        }
        if episodes.is_empty() {
            return Err(IngestError::invalid(
                file,
                format!("topic {action_topic}"),
                "no step has every mapped topic within the tolerance",
            ));
        }
        Ok(episodes)
    }

    /// Finishes and validates the steps of one run as an episode.
    fn episode(
        &self,
        file: &str,
        meta: EpisodeMeta,
        run: Run,
        has_wrist: bool,
    ) -> Result<EpisodeData, IngestError> {
        let Run {
            mut steps,
            joint_rows,
            wrist,
            ..
        } = run;
        let n = steps.len;
        steps.rewards = vec![0.0; n];
        steps.dones = (0..n).map(|i| i + 1 == n).collect();
        steps.eye_in_hand = has_wrist.then_some(wrist);
        if let Some(width) = joint_rows.first().map(Vec::len) {
            if joint_rows.iter().any(|r| r.len() != width) {
                let topic = self.mapping.joint_topic.as_deref().unwrap_or_default();
                return Err(IngestError::invalid(
                    file,
                    format!("topic {topic}"),
                    "joint vectors change length between messages",
                ));
            }
            steps.joint_states = Some(Matrix {
                width,
                values: joint_rows.concat(),
            });
        }
        let demo_key = meta.demo_key.clone();
        validate_steps(&steps, file, &|f| format!("{demo_key} ({f})"))?;
        Ok(EpisodeData { meta, steps })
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
            "indexed": indexed,
            "salvage": d.salvage.as_ref().map(|s| json!({
                "salvaged": true,
                "recovered_messages": s.recovered_messages,
                "lost": format!("every record from the first damaged one on ({})", s.damage),
            })),
        })
    }
}

/// The mapped topics as streams, ready to be sampled at step times.
struct Streams {
    images: Stream<Frame>,
    wrist: Option<Stream<Frame>>,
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

/// The samples one step takes: indices into the streams, and the gripper value.
struct Picked {
    image: usize,
    action: usize,
    wrist: Option<usize>,
    joint: Option<usize>,
    gripper: f64,
}

/// The steps of one run, before rewards, dones and validation.
#[derive(Default)]
struct Run {
    steps: StepData,
    joint_rows: Vec<Vec<f64>>,
    wrist: Vec<u8>,
    dropped: u64,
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
    let wrist = std::mem::take(&mut d.wrist);
    Ok(Streams {
        images: Stream::from_unsorted(std::mem::take(&mut d.images)),
        wrist: (!wrist.is_empty()).then(|| Stream::from_unsorted(wrist)),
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
    /// The samples of step time `t`, or `None` when a mapped topic has none in reach.
    fn pick(&self, t: u64, al: &Alignment) -> Option<Picked> {
        let image = al.sample(&self.images, t)?;
        let action = al.sample(&self.actions, t)?;
        let wrist = match &self.wrist {
            Some(w) => Some(al.sample(w, t)?),
            None => None,
        };
        let joint = match &self.joints {
            Some(j) => Some(al.sample(j, t)?),
            None => None,
        };
        let a = &self.actions.values[action];
        let gripper = if a.len() == 6 {
            let g = self.gripper.as_ref()?;
            g.values[al.sample(g, t)?]
        } else {
            a[6]
        };
        Some(Picked {
            image,
            action,
            wrist,
            joint,
            gripper,
        })
    }

    /// The steps at `times`, dropping (and counting) those missing a mapped topic.
    fn run(&self, times: impl Iterator<Item = u64>, al: &Alignment) -> Run {
        let mut r = Run::default();
        for t in times {
            let Some(p) = self.pick(t, al) else {
                r.dropped += 1;
                continue;
            };
            let a = &self.actions.values[p.action];
            r.steps.actions.extend(a[..6].iter().map(|x| *x as f32));
            r.steps.actions.push(p.gripper as f32);
            let frame = &self.images.values[p.image];
            r.steps.height = frame.height;
            r.steps.width = frame.width;
            r.steps.agentview.extend_from_slice(&frame.rgb);
            if let (Some(w), Some(i)) = (&self.wrist, p.wrist) {
                r.wrist.extend_from_slice(&w.values[i].rgb);
            }
            if let (Some(j), Some(i)) = (&self.joints, p.joint) {
                r.joint_rows.push(j.values[i].clone());
            }
            r.steps.len += 1;
        }
        r
    }
}

/// A message owning its data, seen as one that may borrow from the file.
fn borrowed<'a>(m: mcap::Message<'static>) -> mcap::Message<'a> {
    m
}

type Messages<'a> = Box<dyn Iterator<Item = mcap::McapResult<mcap::Message<'a>>> + 'a>;

/// The messages of the file in order: through the chunk index when the file has
/// one (skipping chunks without a mapped channel), else by streaming every record.
/// Chunk CRCs are checked either way.
fn messages<'a>(
    buf: &'a [u8],
    summary: Option<&'a mcap::read::Summary>,
    roles: &BTreeMap<String, Vec<Role>>,
    salvage: bool,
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
    Ok(Box::new(chunks.into_iter().flat_map(
        move |c| -> Messages<'a> {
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
