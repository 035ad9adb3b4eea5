//! A bank's payload: one row per transition of the selection, assembled from the
//! snapshot's segments when it loads; as an uncompressed Arrow IPC file (readable
//! by pyarrow as it is) it is `bank export`'s output and a format-1 snapshot.

use crate::columns::{bool_values, fsl, fsl_values, i64_values, string_values};
use crate::error::BankError;
use crate::retrieval::{normalise, Index};
use crate::segment::{Row, Segment};
use deltalake::arrow::array::{ArrayRef, BooleanArray, Int64Array, StringArray};
use deltalake::arrow::ipc::reader::FileReader;
use deltalake::arrow::ipc::writer::FileWriter;
use deltalake::arrow::record_batch::RecordBatch;
use raid_schemas::bank::{DimNorm, Splits};
use raid_schemas::columns::bank_payload as c;
use raid_schemas::schema::{bank_payload_schema, ACTION_DIM};
use raid_schemas::Protocol;
use std::collections::HashMap;
use std::sync::Arc;

const A: usize = ACTION_DIM as usize;
/// Rows per record batch in the file.
const ROWS_PER_BATCH: usize = 8192;
/// Split name of training rows.
pub const TRAIN: &str = "train";
/// Split name of validation rows.
pub const VAL: &str = "val";

/// The payload's columns, decoded.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Payload {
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
    /// Whether the row is in the training split.
    pub train: Vec<bool>,
    /// Whether the retrieval index serves the row.
    pub served: Vec<bool>,
    /// rows x feat_dim.
    pub feat_t: Vec<f32>,
    /// rows x feat_dim.
    pub feat_next: Vec<f32>,
    /// rows x 2 feat_dim, unit rows.
    pub key: Vec<f32>,
    /// rows x 7, raw.
    pub action: Vec<f32>,
    /// rows x 7, z-scored.
    pub action_norm: Vec<f32>,
}

impl Payload {
    /// Rows.
    pub fn len(&self) -> usize {
        self.episode_id.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.episode_id.is_empty()
    }

    /// The payload as Arrow IPC file bytes (deterministic for equal payloads).
    pub fn to_ipc(&self) -> Result<Vec<u8>, BankError> {
        let d = self.feat_dim;
        let schema = bank_payload_schema(d as i32);
        let mut w = FileWriter::try_new(Vec::new(), &schema)?;
        for r0 in (0..self.len().max(1)).step_by(ROWS_PER_BATCH) {
            let r1 = (r0 + ROWS_PER_BATCH).min(self.len());
            let split: Vec<&str> = self.train[r0..r1]
                .iter()
                .map(|t| if *t { TRAIN } else { VAL })
                .collect();
            let cols: Vec<ArrayRef> = vec![
                Arc::new(StringArray::from(self.episode_id[r0..r1].to_vec())),
                Arc::new(Int64Array::from(self.step[r0..r1].to_vec())),
                Arc::new(Int64Array::from(self.next_step[r0..r1].to_vec())),
                Arc::new(Int64Array::from(self.task[r0..r1].to_vec())),
                Arc::new(StringArray::from(split)),
                Arc::new(BooleanArray::from(self.served[r0..r1].to_vec())),
                fsl(&self.feat_t[r0 * d..r1 * d], d)?,
                fsl(&self.feat_next[r0 * d..r1 * d], d)?,
                fsl(&self.key[r0 * 2 * d..r1 * 2 * d], 2 * d)?,
                fsl(&self.action[r0 * A..r1 * A], A)?,
                fsl(&self.action_norm[r0 * A..r1 * A], A)?,
            ];
            w.write(&RecordBatch::try_new(schema.clone(), cols)?)?;
        }
        w.finish()?;
        Ok(w.into_inner()?)
    }

    /// Decodes Arrow IPC file bytes written by [`Payload::to_ipc`].
    pub fn from_ipc(bytes: Vec<u8>, feat_dim: usize) -> Result<Payload, BankError> {
        let reader = FileReader::try_new(std::io::Cursor::new(bytes), None)?;
        let mut p = Payload {
            feat_dim,
            ..Default::default()
        };
        let d = feat_dim;
        for b in reader {
            let b = b?;
            p.episode_id.extend(string_values(&b, c::EPISODE_ID)?);
            p.step.extend(i64_values(&b, c::STEP)?);
            p.next_step.extend(i64_values(&b, c::NEXT_STEP)?);
            p.task.extend(i64_values(&b, c::TASK)?);
            p.train
                .extend(string_values(&b, c::SPLIT)?.iter().map(|s| s == TRAIN));
            p.served.extend(bool_values(&b, c::SERVED)?);
            p.feat_t.extend(fsl_values(&b, c::FEAT_T, d)?);
            p.feat_next.extend(fsl_values(&b, c::FEAT_NEXT, d)?);
            p.key.extend(fsl_values(&b, c::KEY, 2 * d)?);
            p.action.extend(fsl_values(&b, c::ACTION, A)?);
            p.action_norm.extend(fsl_values(&b, c::ACTION_NORM, A)?);
        }
        Ok(p)
    }

    /// The payload of a snapshot from its segments: the train episodes in split
    /// order, then the validation ones (served only under `paper`), each episode's
    /// rows by step; a row's key is the L2-normalised concatenation of its two
    /// features and its normalised action is z-scored by `dims`. An episode found
    /// in no segment has no rows.
    pub fn assemble(
        segments: &[Segment],
        splits: &Splits,
        dims: &[DimNorm],
        protocol: Protocol,
        feat_dim: usize,
    ) -> Payload {
        let ranges: Vec<_> = segments.iter().map(Segment::ranges).collect();
        let mut p = Payload {
            feat_dim,
            ..Default::default()
        };
        for (ids, train) in [(&splits.train, true), (&splits.val, false)] {
            let served = train || protocol == Protocol::Paper;
            for id in ids {
                let found = segments
                    .iter()
                    .zip(&ranges)
                    .find_map(|(s, r)| r.get(id.as_str()).map(|range| (s, range.clone())));
                if let Some((segment, range)) = found {
                    for i in range {
                        p.push_row(segment.row(i), train, served, dims);
                    }
                }
            }
        }
        p
    }

    /// Appends transition `r`, with its key and its action normalised by `dims`.
    fn push_row(&mut self, r: Row<'_>, train: bool, served: bool, dims: &[DimNorm]) {
        self.episode_id.push(r.episode_id.to_string());
        self.step.push(r.step);
        self.next_step.push(r.next_step);
        self.task.push(r.task);
        self.train.push(train);
        self.served.push(served);
        let mut key = [r.feat_t, r.feat_next].concat();
        normalise(&mut key);
        self.key.extend(key);
        self.feat_t.extend_from_slice(r.feat_t);
        self.feat_next.extend_from_slice(r.feat_next);
        for (a, d) in r.action.iter().zip(dims) {
            self.action_norm
                .push(((*a as f64 - d.mean) / d.std_used) as f32);
        }
        self.action.extend_from_slice(r.action);
    }

    /// Key of row `r`.
    pub fn key(&self, r: usize) -> &[f32] {
        let w = 2 * self.feat_dim;
        &self.key[r * w..(r + 1) * w]
    }

    /// The retrieval index over the served rows, and the payload row of each
    /// index row.
    pub fn index(&self) -> Result<(Index, Vec<usize>, EpisodeCodes), BankError> {
        let codes = EpisodeCodes::of(&self.episode_id);
        let w = 2 * self.feat_dim;
        let rows: Vec<usize> = (0..self.len()).filter(|r| self.served[*r]).collect();
        let mut keys = Vec::with_capacity(rows.len() * w);
        let mut actions = Vec::with_capacity(rows.len() * A);
        for &r in &rows {
            keys.extend_from_slice(self.key(r));
            actions.extend_from_slice(&self.action_norm[r * A..(r + 1) * A]);
        }
        let episode = rows
            .iter()
            .map(|r| codes.code(&self.episode_id[*r]).expect("own episode"))
            .collect();
        let task = rows.iter().map(|r| self.task[*r]).collect();
        let index = Index::new(w, keys, episode, task, actions)?;
        Ok((index, rows, codes))
    }
}

/// Dense codes of a bank's episodes (for exclusion by episode).
#[derive(Debug, Clone, Default)]
pub struct EpisodeCodes {
    codes: HashMap<String, u32>,
}

impl EpisodeCodes {
    /// Codes in first-appearance order of `ids`.
    pub fn of(ids: &[String]) -> Self {
        let mut codes = HashMap::new();
        for id in ids {
            let n = codes.len() as u32;
            codes.entry(id.clone()).or_insert(n);
        }
        EpisodeCodes { codes }
    }

    /// Code of episode `id` (`None`: not in the bank).
    pub fn code(&self, id: &str) -> Option<u32> {
        self.codes.get(id).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use raid_schemas::EpisodeId;

    fn segment(rows: &[(&str, i64, f32)]) -> Segment {
        let mut s = Segment::new(2);
        for &(e, step, a) in rows {
            s.push(Row {
                episode_id: e,
                step,
                next_step: step + 1,
                task: 0,
                feat_t: &[3.0, 0.0],
                feat_next: &[0.0, 4.0],
                action: &[a; 7],
            });
        }
        s.sorted()
    }

    fn norm(mean: f64, std_used: f64) -> DimNorm {
        DimNorm {
            count: 1,
            mean,
            std: std_used,
            std_used,
            min: 0.0,
            max: 0.0,
            quantiles: vec![],
        }
    }

    #[test]
    fn assembly_follows_the_splits_and_derives_keys_and_normalised_actions() {
        let segments = [
            segment(&[("a", 1, 1.0), ("a", 0, 3.0), ("x", 0, 0.0)]),
            segment(&[("b", 0, 5.0)]),
        ];
        let splits = Splits {
            train: vec![EpisodeId::from_stored("b"), EpisodeId::from_stored("a")],
            val: vec![EpisodeId::from_stored("c")],
        };
        let dims = vec![norm(1.0, 2.0); 7];
        let p = Payload::assemble(&segments, &splits, &dims, Protocol::Honest, 2);
        // Train episodes in split order, steps ascending; `x` is not selected and
        // `c` is in no segment, so neither has rows.
        assert_eq!(p.episode_id, vec!["b", "a", "a"]);
        assert_eq!(p.step, vec![0, 0, 1]);
        assert_eq!(
            (p.train.clone(), p.served.clone()),
            (vec![true; 3], vec![true; 3])
        );
        assert_eq!(p.key(0), &[0.6, 0.0, 0.0, 0.8]);
        assert_eq!(&p.action_norm[..7], &[2.0; 7]);
        assert_eq!(&p.action_norm[7..14], &[1.0; 7]);

        let splits = Splits {
            train: vec![EpisodeId::from_stored("a")],
            val: vec![EpisodeId::from_stored("b")],
        };
        let honest = Payload::assemble(&segments, &splits, &dims, Protocol::Honest, 2);
        assert_eq!(honest.served, vec![true, true, false]);
        assert_eq!(honest.train, vec![true, true, false]);
        let paper = Payload::assemble(&segments, &splits, &dims, Protocol::Paper, 2);
        assert_eq!(paper.served, vec![true; 3]);
    }
}
