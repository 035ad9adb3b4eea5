//! Payload segments: the raw transitions of some episodes in one content-addressed
//! Arrow IPC file (`banks/<name>/segments/<sha256>.arrow`), shared by a bank's
//! snapshots, and the plan of which segments a new snapshot keeps from its parent.
//!
//! A segment holds only what an episode's transitions are in the store (features,
//! actions), never what a snapshot derives from its selection (split, served rows,
//! keys, normalised actions): those are made when a snapshot loads. An episode's
//! transitions under one encoder, camera and alignment never change (episode ids
//! hash the source bytes, and a step's feature is written once), so a segment
//! written for one snapshot is right for every later one that selects its episodes.

use crate::columns::{fsl, fsl_values, i64_values, string_values};
use crate::error::BankError;
use deltalake::arrow::array::{ArrayRef, Int64Array, StringArray};
use deltalake::arrow::ipc::reader::FileReader;
use deltalake::arrow::ipc::writer::FileWriter;
use deltalake::arrow::record_batch::RecordBatch;
use raid_schemas::bank::SegmentInfo;
use raid_schemas::columns::bank_payload as c;
use raid_schemas::ids::sha256_hex;
use raid_schemas::schema::{bank_segment_schema, ACTION_DIM};
use raid_schemas::EpisodeId;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::ops::Range;

const A: usize = ACTION_DIM as usize;
/// Rows per record batch in the file.
const ROWS_PER_BATCH: usize = 8192;
/// `payload.format` of a segmented snapshot.
pub const SEGMENTS_FORMAT: &str = "arrow-ipc-segments";
/// Most segments a snapshot lists: a build that would list more compacts them into one.
pub const MAX_SEGMENTS: usize = 16;

/// The raw transitions of some episodes; [`Segment::sorted`] orders them by
/// episode and step, the order of the file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Segment {
    /// Width of `feat_t` / `feat_next`.
    pub feat_dim: usize,
    /// Episode of each row.
    pub episode_id: Vec<String>,
    /// Step t.
    pub step: Vec<i64>,
    /// Step t+1.
    pub next_step: Vec<i64>,
    /// Task index.
    pub task: Vec<i64>,
    /// rows x feat_dim.
    pub feat_t: Vec<f32>,
    /// rows x feat_dim.
    pub feat_next: Vec<f32>,
    /// rows x 7, raw.
    pub action: Vec<f32>,
}

/// One transition, borrowed from where it was read.
pub struct Row<'a> {
    /// Episode the transition belongs to.
    pub episode_id: &'a str,
    /// Step t.
    pub step: i64,
    /// Step t+1.
    pub next_step: i64,
    /// Task index.
    pub task: i64,
    /// Feature of frame t.
    pub feat_t: &'a [f32],
    /// Feature of frame t+1.
    pub feat_next: &'a [f32],
    /// The action as recorded under the bank's alignment (7 values).
    pub action: &'a [f32],
}

impl Segment {
    /// An empty segment of features `feat_dim` wide.
    pub fn new(feat_dim: usize) -> Self {
        Segment {
            feat_dim,
            ..Default::default()
        }
    }

    /// Transitions held (one row each).
    pub fn len(&self) -> usize {
        self.episode_id.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.episode_id.is_empty()
    }

    /// Appends one transition.
    pub fn push(&mut self, r: Row<'_>) {
        self.episode_id.push(r.episode_id.to_string());
        self.step.push(r.step);
        self.next_step.push(r.next_step);
        self.task.push(r.task);
        self.feat_t.extend_from_slice(r.feat_t);
        self.feat_next.extend_from_slice(r.feat_next);
        self.action.extend_from_slice(r.action);
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> Row<'_> {
        let d = self.feat_dim;
        Row {
            episode_id: &self.episode_id[i],
            step: self.step[i],
            next_step: self.next_step[i],
            task: self.task[i],
            feat_t: &self.feat_t[i * d..(i + 1) * d],
            feat_next: &self.feat_next[i * d..(i + 1) * d],
            action: &self.action[i * A..(i + 1) * A],
        }
    }

    /// The same rows ordered by episode, then step.
    pub fn sorted(&self) -> Segment {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_by(|&a, &b| {
            (self.episode_id[a].as_str(), self.step[a])
                .cmp(&(self.episode_id[b].as_str(), self.step[b]))
        });
        let mut out = Segment::new(self.feat_dim);
        for i in order {
            out.push(self.row(i));
        }
        out
    }

    /// Transitions per episode.
    pub fn episode_rows(&self) -> BTreeMap<EpisodeId, usize> {
        let mut out = BTreeMap::new();
        for id in &self.episode_id {
            *out.entry(EpisodeId::from_stored(id)).or_default() += 1;
        }
        out
    }

    /// The rows of each episode, a range as the rows are grouped by episode.
    pub fn ranges(&self) -> HashMap<&str, Range<usize>> {
        let mut out: HashMap<&str, Range<usize>> = HashMap::new();
        for (i, id) in self.episode_id.iter().enumerate() {
            out.entry(id.as_str())
                .and_modify(|r| r.end = i + 1)
                .or_insert(i..i + 1);
        }
        out
    }

    /// Its manifest entry, `bytes` being its encoding.
    pub fn info(&self, bytes: &[u8]) -> SegmentInfo {
        SegmentInfo {
            sha256: sha256_hex(bytes),
            bytes: bytes.len() as u64,
            episodes: self.episode_rows(),
        }
    }

    /// The segment as Arrow IPC file bytes (deterministic for equal segments).
    pub fn to_ipc(&self) -> Result<Vec<u8>, BankError> {
        let d = self.feat_dim;
        let schema = bank_segment_schema(d as i32);
        let mut w = FileWriter::try_new(Vec::new(), &schema)?;
        for r0 in (0..self.len().max(1)).step_by(ROWS_PER_BATCH) {
            let r1 = (r0 + ROWS_PER_BATCH).min(self.len());
            let cols: Vec<ArrayRef> = vec![
                std::sync::Arc::new(StringArray::from(self.episode_id[r0..r1].to_vec())),
                std::sync::Arc::new(Int64Array::from(self.step[r0..r1].to_vec())),
                std::sync::Arc::new(Int64Array::from(self.next_step[r0..r1].to_vec())),
                std::sync::Arc::new(Int64Array::from(self.task[r0..r1].to_vec())),
                fsl(&self.feat_t[r0 * d..r1 * d], d)?,
                fsl(&self.feat_next[r0 * d..r1 * d], d)?,
                fsl(&self.action[r0 * A..r1 * A], A)?,
            ];
            w.write(&RecordBatch::try_new(schema.clone(), cols)?)?;
        }
        w.finish()?;
        Ok(w.into_inner()?)
    }

    /// Decodes Arrow IPC file bytes written by [`Segment::to_ipc`].
    pub fn from_ipc(bytes: Vec<u8>, feat_dim: usize) -> Result<Segment, BankError> {
        let reader = FileReader::try_new(std::io::Cursor::new(bytes), None)?;
        let mut s = Segment::new(feat_dim);
        for b in reader {
            let b = b?;
            s.episode_id.extend(string_values(&b, c::EPISODE_ID)?);
            s.step.extend(i64_values(&b, c::STEP)?);
            s.next_step.extend(i64_values(&b, c::NEXT_STEP)?);
            s.task.extend(i64_values(&b, c::TASK)?);
            s.feat_t.extend(fsl_values(&b, c::FEAT_T, feat_dim)?);
            s.feat_next.extend(fsl_values(&b, c::FEAT_NEXT, feat_dim)?);
            s.action.extend(fsl_values(&b, c::ACTION, A)?);
        }
        Ok(s)
    }
}

/// `payload.sha256` of a segmented snapshot: the sha256 of its segments' hashes,
/// one per line, in order.
pub fn segments_digest(segments: &[SegmentInfo]) -> String {
    let mut text = String::new();
    for s in segments {
        text.push_str(&s.sha256);
        text.push('\n');
    }
    sha256_hex(text.as_bytes())
}

/// Which segments a new snapshot lists, and the episodes a new segment must hold.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SegmentPlan {
    /// Segments of the parent kept, in the parent's order.
    pub kept: Vec<SegmentInfo>,
    /// Selected episodes in no kept segment, sorted.
    pub missing: Vec<EpisodeId>,
}

/// Plans the segments of a snapshot of episodes `wanted` whose parent lists
/// `parent`: keep each parent segment that holds a wanted episode, and put the
/// episodes none holds into one new segment. Compacts (keeps nothing, so one
/// segment holds every episode) when that would list more than [`MAX_SEGMENTS`],
/// or when more than a quarter of the kept rows belong to episodes not selected.
pub fn plan(parent: &[SegmentInfo], wanted: &[EpisodeId]) -> SegmentPlan {
    let wanted_set: HashSet<&EpisodeId> = wanted.iter().collect();
    let mut covered: HashSet<&EpisodeId> = HashSet::new();
    let (mut kept, mut kept_rows, mut used_rows) = (Vec::new(), 0usize, 0usize);
    for s in parent {
        if !s.episodes.keys().any(|e| wanted_set.contains(e)) {
            continue;
        }
        for (e, rows) in &s.episodes {
            if wanted_set.contains(e) && covered.insert(e) {
                used_rows += rows;
            }
        }
        kept_rows += s.rows();
        kept.push(s.clone());
    }
    let mut missing: Vec<EpisodeId> = wanted
        .iter()
        .filter(|e| !covered.contains(e))
        .cloned()
        .collect();
    missing.sort();
    missing.dedup();
    let listed = kept.len() + usize::from(!missing.is_empty());
    if listed > MAX_SEGMENTS || 4 * (kept_rows - used_rows) > kept_rows {
        let mut all = wanted.to_vec();
        all.sort();
        all.dedup();
        return SegmentPlan {
            kept: Vec::new(),
            missing: all,
        };
    }
    SegmentPlan { kept, missing }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(sha: &str, episodes: &[(&str, usize)]) -> SegmentInfo {
        SegmentInfo {
            sha256: sha.into(),
            bytes: 1,
            episodes: episodes
                .iter()
                .map(|(e, n)| (EpisodeId::from_stored(e), *n))
                .collect(),
        }
    }

    fn ids(v: &[&str]) -> Vec<EpisodeId> {
        v.iter().map(|e| EpisodeId::from_stored(e)).collect()
    }

    #[test]
    fn a_grown_selection_keeps_the_parent_and_adds_only_the_new_episodes() {
        let parent = vec![seg("s1", &[("a", 10), ("b", 10)]), seg("s2", &[("c", 5)])];
        let p = plan(&parent, &ids(&["c", "a", "b", "e", "d"]));
        assert_eq!(p.kept, parent);
        assert_eq!(p.missing, ids(&["d", "e"]));
        // Nothing new: the parent's segments as they are.
        let p = plan(&parent, &ids(&["a", "b", "c"]));
        assert_eq!((p.kept.len(), p.missing.len()), (2, 0));
    }

    #[test]
    fn segments_without_selected_episodes_are_dropped_and_waste_compacts() {
        let parent = vec![
            seg("s1", &[("a", 10), ("b", 10)]),
            seg("s2", &[("c", 5), ("x", 1)]),
        ];
        // s1 holds nothing selected: dropped; s2 wastes 1 row of 6: kept.
        let p = plan(&parent, &ids(&["c", "d"]));
        assert_eq!(p.kept, vec![parent[1].clone()]);
        assert_eq!(p.missing, ids(&["d"]));
        // b alone uses half of s1's rows: compact into one segment of everything.
        let p = plan(&parent, &ids(&["b", "c"]));
        assert_eq!(p.kept, vec![]);
        assert_eq!(p.missing, ids(&["b", "c"]));
    }

    #[test]
    fn too_many_segments_compact_into_one() {
        let parent: Vec<SegmentInfo> = (0..MAX_SEGMENTS)
            .map(|i| seg(&format!("s{i}"), &[(&format!("e{i:02}"), 3)]))
            .collect();
        let mut wanted: Vec<String> = (0..MAX_SEGMENTS).map(|i| format!("e{i:02}")).collect();
        let refs: Vec<&str> = wanted.iter().map(|s| s.as_str()).collect();
        assert_eq!(plan(&parent, &ids(&refs)).kept.len(), MAX_SEGMENTS);
        wanted.push("new".into());
        let refs: Vec<&str> = wanted.iter().map(|s| s.as_str()).collect();
        let p = plan(&parent, &ids(&refs));
        assert!(p.kept.is_empty());
        assert_eq!(p.missing.len(), MAX_SEGMENTS + 1);
    }

    #[test]
    fn a_segment_round_trips_sorted_and_knows_its_episodes() {
        let mut s = Segment::new(2);
        let a = [0.5f32; 7];
        for (e, step) in [("b", 1), ("a", 2), ("b", 0), ("a", 1)] {
            let f = [step as f32, 1.0];
            s.push(Row {
                episode_id: e,
                step,
                next_step: step + 1,
                task: 3,
                feat_t: &f,
                feat_next: &f,
                action: &a,
            });
        }
        let sorted = s.sorted();
        assert_eq!(sorted.episode_id, vec!["a", "a", "b", "b"]);
        assert_eq!(sorted.step, vec![1, 2, 0, 1]);
        assert_eq!(sorted.feat_t[..4], [1.0, 1.0, 2.0, 1.0]);
        let bytes = sorted.to_ipc().unwrap();
        let back = Segment::from_ipc(bytes.clone(), 2).unwrap();
        assert_eq!(back, sorted);
        assert_eq!(sorted.to_ipc().unwrap(), bytes, "deterministic");
        assert_eq!(back.ranges()["b"], 2..4);
        let info = back.info(&bytes);
        assert_eq!((info.rows(), info.episodes.len()), (4, 2));
        assert_eq!(info.sha256, sha256_hex(&bytes));
    }
}
