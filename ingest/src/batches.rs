//! Turning episodes into Arrow record batches of the `episodes` and `steps` schemas.

use crate::source::{EpisodeSummary, Matrix, StepChunk};
use deltalake::arrow::array::{
    new_null_array, ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array,
    Float64Array, Int32Array, Int64Array, ListArray, StringArray,
};
use deltalake::arrow::buffer::{Buffer, OffsetBuffer};
use deltalake::arrow::datatypes::{DataType, Field};
use deltalake::arrow::error::ArrowError;
use deltalake::arrow::record_batch::RecordBatch;
use raid_schemas::schema::{episodes_schema, sources_schema, steps_schema, ACTION_DIM};
use raid_schemas::EpisodeId;
use std::sync::Arc;

/// Where a source came from, recorded on every episode row.
#[derive(Debug, Clone)]
pub struct SourceInfo {
    /// Absolute path or URL of the file.
    pub uri: String,
    /// sha256 of its bytes.
    pub sha256: String,
    /// Reader format name.
    pub format: &'static str,
}

/// The `sources` row of a source of `bytes` bytes holding `n_episodes` episodes.
pub fn sources_batch(
    src: &SourceInfo,
    bytes: u64,
    n_episodes: usize,
    attrs: &serde_json::Value,
) -> Result<RecordBatch, ArrowError> {
    let one = |v: &str| -> ArrayRef { Arc::new(StringArray::from(vec![v.to_string()])) };
    let cols: Vec<ArrayRef> = vec![
        one(&src.sha256),
        one(&src.uri),
        one(src.format),
        Arc::new(Int64Array::from(vec![bytes as i64])),
        Arc::new(Int64Array::from(vec![n_episodes as i64])),
        one(&attrs.to_string()),
    ];
    RecordBatch::try_new(sources_schema(), cols)
}

/// One `episodes` row per episode of a source.
pub fn episodes_batch(
    src: &SourceInfo,
    episodes: &[EpisodeSummary],
) -> Result<RecordBatch, ArrowError> {
    let m: Vec<_> = episodes.iter().map(|e| &e.meta).collect();
    let strs = |f: &dyn Fn(usize) -> String| -> ArrayRef {
        Arc::new(StringArray::from((0..m.len()).map(f).collect::<Vec<_>>()))
    };
    let cols: Vec<ArrayRef> = vec![
        strs(&|i| EpisodeId::derive(&src.sha256, &m[i].demo_key).to_string()),
        strs(&|i| m[i].dataset.clone()),
        Arc::new(Int32Array::from(
            m.iter().map(|e| e.task_index).collect::<Vec<_>>(),
        )),
        strs(&|i| m[i].task_name.clone()),
        strs(&|i| m[i].language.clone()),
        strs(&|_| src.uri.clone()),
        strs(&|_| src.sha256.clone()),
        strs(&|_| src.format.to_string()),
        strs(&|i| m[i].demo_key.clone()),
        Arc::new(Int64Array::from(
            episodes.iter().map(|e| e.len as i64).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            m.iter().map(|e| e.fps).collect::<Vec<_>>(),
        )),
        strs(&|i| m[i].image_convention.clone()),
        strs(&|i| m[i].attrs.to_string()),
    ];
    RecordBatch::try_new(episodes_schema(), cols)
}

/// The `steps` rows of one chunk of an episode, as one batch. Consumes the frames
/// (no copy).
pub fn steps_batch(src: &SourceInfo, chunk: StepChunk<'_>) -> Result<RecordBatch, ArrowError> {
    let id = EpisodeId::derive(&src.sha256, chunk.demo_key).to_string();
    let (first, total) = (chunk.first, chunk.total);
    let s = chunk.steps;
    let n = s.len;
    let frame = s.frame_bytes();
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    let action = FixedSizeListArray::try_new(
        item,
        ACTION_DIM,
        Arc::new(Float32Array::from(s.actions)),
        None,
    )?;
    let frames = |bytes: Vec<u8>| -> ArrayRef {
        Arc::new(BinaryArray::new(
            OffsetBuffer::from_lengths(vec![frame; n]),
            Buffer::from_vec(bytes),
            None,
        ))
    };
    let eye: ArrayRef = match s.eye_in_hand {
        Some(b) => frames(b),
        None => new_null_array(&DataType::Binary, n),
    };
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![id; n])),
        Arc::new(Int64Array::from_iter_values(
            (first..first + n).map(|i| i as i64),
        )),
        Arc::new(action),
        list(s.joint_states, n),
        list(s.gripper_states, n),
        list(s.ee_pos, n),
        list(s.ee_ori, n),
        list(s.ee_states, n),
        list(s.robot_states, n),
        list(s.states, n),
        Arc::new(Float32Array::from(s.rewards)),
        Arc::new(BooleanArray::from(s.dones)),
        Arc::new(BooleanArray::from(
            (first..first + n).map(|i| i == 0).collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(
            (first..first + n)
                .map(|i| i + 1 == total)
                .collect::<Vec<_>>(),
        )),
        frames(s.agentview),
        eye,
        Arc::new(Int32Array::from(vec![s.height as i32; n])),
        Arc::new(Int32Array::from(vec![s.width as i32; n])),
    ];
    RecordBatch::try_new(steps_schema(), cols)
}

fn list(m: Option<Matrix>, n: usize) -> ArrayRef {
    let item = Arc::new(Field::new("item", DataType::Float64, true));
    match m {
        None => new_null_array(&DataType::List(item), n),
        Some(m) => Arc::new(ListArray::new(
            item,
            OffsetBuffer::from_lengths(vec![m.width; n]),
            Arc::new(Float64Array::from(m.values)),
            None,
        )),
    }
}
