//! The MCAP reader: a log mapped, decoded in one or two passes, resampled onto
//! the step clock, and its episodes assembled.

use super::clock::{clock, streams, Alignment};
use super::decode::{camera, decode_all, decode_frames, Decoded, KEPT_FRAME_BYTES};
use super::messages::until_damaged;
use super::messages::{absent, roles, Log, Role};
use super::steps::{Emitter, PlannedEpisode, PlannedStep};
use crate::error::IngestError;
use crate::mapping::{MappingError, TopicMapping};
use crate::resample::{split_on_gap, Matching};
use crate::source::{EpisodeMeta, EpisodeSummary, SourceMeta, SourceReader, StepSink};
use serde_json::json;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The messages of each topic, as the summary's statistics declare them (`None`:
/// the log has no statistics record).
fn declared_counts(summary: &mcap::read::Summary) -> Option<BTreeMap<String, u64>> {
    let stats = summary.stats.as_ref()?;
    let mut by_topic: BTreeMap<String, u64> = BTreeMap::new();
    for (id, n) in &stats.channel_message_counts {
        if let Some(ch) = summary.channels.get(id) {
            *by_topic.entry(ch.topic.clone()).or_default() += n;
        }
    }
    Some(by_topic)
}

/// Checks the messages read of each mapped topic (`roles`) against what the
/// summary `declared`: a log whose index leaves messages out is refused, not read
/// short.
fn check_counts(
    file: &str,
    declared: &BTreeMap<String, u64>,
    roles: &BTreeMap<String, Vec<Role>>,
    read: &BTreeMap<String, u64>,
) -> Result<(), IngestError> {
    for topic in roles.keys() {
        let (want, got) = (declared.get(topic), read.get(topic).copied().unwrap_or(0));
        if let Some(&want) = want.filter(|w| **w != got) {
            return Err(IngestError::invalid(
                file,
                format!("topic {topic}"),
                format!("the summary's statistics declare {want} messages; {got} were read"),
            ));
        }
    }
    Ok(())
}

/// The key of the topic mapping in an MCAP source's `attrs`.
pub const MAPPING_ATTR: &str = "mapping";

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
        let io = |error| IngestError::Io {
            file: file.clone(),
            error,
        };
        let f = std::fs::File::open(path).map_err(io)?;
        // Memory-mapped: pages are read as the stream reaches them, never the file at once.
        // SAFETY: mapping a file is unsound only if it changes while mapped (the
        // slice would change under the reader, or a truncation would SIGBUS). The map
        // is read-only and dropped before `read` returns, nothing in raidstore writes
        // a source it ingests, and a source is a finished log by contract (its sha256
        // is its identity), so no writer exists while it is read.
        let buf = unsafe { memmap2::Mmap::map(&f) }.map_err(io)?;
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
        let roles = roles(&self.mapping);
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
            decode_all(
                &file,
                until_damaged(log.messages()?, &salvage),
                &roles,
                self.frame_memory,
            )?
        } else {
            decode_all(&file, log.messages()?, &roles, self.frame_memory)?
        };
        let mut decoded = Decoded {
            salvage: salvage.into_inner(),
            ..decoded
        };
        // A salvaged log was read short on purpose; a whole one must hold what it declares.
        if let Some(declared) = summary.as_ref().and_then(declared_counts) {
            if decoded.salvage.is_none() {
                check_counts(&file, &declared, &roles, &decoded.counts)?;
            }
        }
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
            decode_frames(&log, &mut decoded.sizes, &mut emitter, sink)?;
        }
        Ok(SourceMeta {
            attrs: json!({ MAPPING_ATTR: &self.mapping, "indexed": summary.is_some() }),
            episodes,
        })
    }
}

impl McapReader {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_topic_read_short_of_its_declared_count_is_refused() {
        let roles = BTreeMap::from([("/cam".to_string(), vec![Role::Image])]);
        let declared = BTreeMap::from([("/cam".to_string(), 10), ("/other".to_string(), 3)]);
        let read = BTreeMap::from([("/cam".to_string(), 10)]);
        check_counts("log.mcap", &declared, &roles, &read).unwrap();
        let short = BTreeMap::from([("/cam".to_string(), 7)]);
        let err = check_counts("log.mcap", &declared, &roles, &short)
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "log.mcap: topic /cam: the summary's statistics declare 10 messages; 7 were read"
        );
    }
}
