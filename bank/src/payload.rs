//! A bank's payload: one row per transition of the selection, as an uncompressed
//! Arrow IPC file (memory-mappable, readable by pyarrow as it is).

use crate::error::BankError;
use crate::retrieval::Index;
use deltalake::arrow::array::{
    Array, ArrayRef, AsArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array,
    StringArray,
};
use deltalake::arrow::datatypes::{Field, Float32Type, Int64Type};
use deltalake::arrow::ipc::reader::FileReader;
use deltalake::arrow::ipc::writer::FileWriter;
use deltalake::arrow::record_batch::RecordBatch;
use raid_schemas::columns::bank_payload as c;
use raid_schemas::schema::{bank_payload_schema, ACTION_DIM};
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

fn fsl(values: &[f32], width: usize) -> Result<ArrayRef, BankError> {
    let item = Arc::new(Field::new(
        "item",
        deltalake::arrow::datatypes::DataType::Float32,
        true,
    ));
    Ok(Arc::new(FixedSizeListArray::try_new(
        item,
        width as i32,
        Arc::new(Float32Array::from(values.to_vec())),
        None,
    )?))
}

fn fsl_values(batch: &RecordBatch, name: &str, width: usize) -> Result<Vec<f32>, BankError> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| BankError::Invalid(format!("payload has no column `{name}`")))?;
    let list = col
        .as_fixed_size_list_opt()
        .filter(|l| l.value_length() as usize == width)
        .ok_or_else(|| {
            BankError::Invalid(format!(
                "payload column `{name}` is not a list of {width} f32"
            ))
        })?;
    let start = if list.is_empty() {
        0
    } else {
        list.value_offset(0) as usize
    };
    let v = list
        .values()
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| BankError::Invalid(format!("payload column `{name}` is not f32")))?;
    Ok(v.values()[start..start + list.len() * width].to_vec())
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
            let str_col = |name: &str| -> Result<Vec<String>, BankError> {
                let a = b
                    .column_by_name(name)
                    .and_then(|a| a.as_string_opt::<i32>().cloned())
                    .ok_or_else(|| {
                        BankError::Invalid(format!("payload column `{name}` is not text"))
                    })?;
                Ok(a.iter()
                    .map(|v| v.unwrap_or_default().to_string())
                    .collect())
            };
            let i64_col = |name: &str| -> Result<Vec<i64>, BankError> {
                let a = b
                    .column_by_name(name)
                    .and_then(|a| a.as_primitive_opt::<Int64Type>().cloned())
                    .ok_or_else(|| {
                        BankError::Invalid(format!("payload column `{name}` is not int64"))
                    })?;
                Ok(a.values().to_vec())
            };
            p.episode_id.extend(str_col(c::EPISODE_ID)?);
            p.step.extend(i64_col(c::STEP)?);
            p.next_step.extend(i64_col(c::NEXT_STEP)?);
            p.task.extend(i64_col(c::TASK)?);
            p.train
                .extend(str_col(c::SPLIT)?.iter().map(|s| s == TRAIN));
            let served = b
                .column_by_name(c::SERVED)
                .and_then(|a| a.as_boolean_opt().cloned())
                .ok_or_else(|| {
                    BankError::Invalid("payload column `served` is not boolean".into())
                })?;
            p.served.extend(served.iter().map(|v| v.unwrap_or(false)));
            p.feat_t.extend(fsl_values(&b, c::FEAT_T, d)?);
            p.feat_next.extend(fsl_values(&b, c::FEAT_NEXT, d)?);
            p.key.extend(fsl_values(&b, c::KEY, 2 * d)?);
            p.action.extend(fsl_values(&b, c::ACTION, A)?);
            p.action_norm.extend(fsl_values(&b, c::ACTION_NORM, A)?);
        }
        Ok(p)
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
