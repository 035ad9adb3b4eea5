//! The stages that keep the encoder busy: a reader task streams the planned
//! frames out of the store, a preprocessing thread turns them into input tensors,
//! an inference thread runs the model. Each link holds at most two batches; the
//! writer drains the last one.

use crate::encoder::{Encoder, InputBatch, Preprocess};
use crate::error::FeatureError;
use crate::frame::Frame;
use crate::job::plan::{Todo, Work};
use deltalake::arrow::array::Array;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::datafusion::physical_plan::SendableRecordBatchStream;
use deltalake::datafusion::prelude::SessionContext;
use futures::StreamExt;
use raid_schemas::columns::steps as s;
use raid_store::columns::{binaries, i64s, strings};
use raid_store::session::{sql_in_list, RAW_STEPS};
use std::collections::{HashMap, HashSet};
use std::sync::Arc;

/// A batch of frames read from the store, with their (episode, step) keys.
struct Chunk {
    keys: Vec<(String, i64)>,
    /// Each frame's pixels, height, width and whether it is stored bottom-up.
    frames: Vec<(Vec<u8>, usize, usize, bool)>,
}

/// A chunk's frames as the encoder's input tensor.
struct Prepared {
    keys: Vec<(String, i64)>,
    batch: InputBatch,
}

/// A batch's features: `keys.len() * dim` values, row-major in key order.
pub(crate) struct Encoded {
    /// The (episode, step) of each row.
    pub(crate) keys: Vec<(String, i64)>,
    /// The features, one `dim`-wide row per key.
    pub(crate) feats: Vec<f32>,
}

/// The running reader, preprocessing and inference stages; the writer drains
/// `encoded`. Each link holds at most two batches.
pub(crate) struct Pipeline {
    reader: tokio::task::JoinHandle<()>,
    preprocess: std::thread::JoinHandle<()>,
    inference: std::thread::JoinHandle<()>,
    /// The inference stage's output, in reading order; ends after the last batch
    /// or the first error.
    pub(crate) encoded: tokio::sync::mpsc::Receiver<Result<Encoded, FeatureError>>,
}

impl Pipeline {
    /// Starts reader -> preprocessing -> inference over `work`'s frames of `column`,
    /// `batch` frames at a time, at most `want` in all.
    pub(crate) async fn start(
        work: Work,
        column: &str,
        encoder: Box<dyn Encoder>,
        batch: usize,
        want: usize,
    ) -> Result<Pipeline, FeatureError> {
        let stream = frames_stream(&work.ctx, column, &work.todo).await?;
        let bottom_up: HashMap<String, bool> = work
            .todo
            .into_iter()
            .map(|(k, t)| (k, t.bottom_up))
            .collect();
        let (chunk_tx, chunk_rx) = tokio::sync::mpsc::channel(2);
        let reader = tokio::spawn(read_frames(
            stream, work.done, bottom_up, batch, want, chunk_tx,
        ));
        let (prep_tx, prep_rx) = std::sync::mpsc::sync_channel(2);
        let preprocess = spawn_preprocess(encoder.preprocessor(), chunk_rx, prep_tx);
        let (enc_tx, encoded) = tokio::sync::mpsc::channel(2);
        let inference = spawn_inference(encoder, prep_rx, enc_tx);
        Ok(Pipeline {
            reader,
            preprocess,
            inference,
            encoded,
        })
    }

    /// Stops every stage and waits for the threads.
    pub(crate) fn stop(self) {
        // Dropping the last receiver stops every upstream stage at its next send.
        drop(self.encoded);
        self.reader.abort();
        let _ = self.preprocess.join();
        let _ = self.inference.join();
    }
}

/// The frames, with their keys and sizes, of every step of the episodes in `todo`.
async fn frames_stream(
    ctx: &SessionContext,
    column: &str,
    todo: &HashMap<String, Todo>,
) -> Result<SendableRecordBatchStream, FeatureError> {
    let ids: Vec<&String> = todo.keys().collect();
    let query = format!(
        "SELECT {ep}, {st}, {column} AS frame, {h}, {w} FROM {RAW_STEPS} WHERE {}",
        sql_in_list(s::EPISODE_ID, &ids),
        ep = s::EPISODE_ID,
        st = s::STEP,
        h = s::IMAGE_HEIGHT,
        w = s::IMAGE_WIDTH,
    );
    Ok(ctx.sql(&query).await?.execute_stream().await?)
}

/// The preprocessing stage: chunks of stored frames in, input batches out. Stops at
/// the first error (after passing it on) or when either neighbour hangs up.
fn spawn_preprocess(
    pre: Arc<dyn Preprocess>,
    mut rx: tokio::sync::mpsc::Receiver<Result<Chunk, FeatureError>>,
    tx: std::sync::mpsc::SyncSender<Result<Prepared, FeatureError>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while let Some(chunk) = rx.blocking_recv() {
            let r = chunk.and_then(|c| {
                let frames: Vec<Frame<'_>> = c
                    .frames
                    .iter()
                    .map(|(px, h, w, b)| Frame {
                        pixels: px,
                        height: *h,
                        width: *w,
                        bottom_up: *b,
                    })
                    .collect();
                let batch = pre.prepare(&frames)?;
                Ok(Prepared {
                    keys: c.keys,
                    batch,
                })
            });
            let stop = r.is_err();
            if tx.send(r).is_err() || stop {
                break;
            }
        }
    })
}

/// The inference stage: input batches in, features out. Stops like preprocessing.
fn spawn_inference(
    mut encoder: Box<dyn Encoder>,
    rx: std::sync::mpsc::Receiver<Result<Prepared, FeatureError>>,
    tx: tokio::sync::mpsc::Sender<Result<Encoded, FeatureError>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for p in rx {
            let r = p.and_then(|p| {
                let feats = encoder.encode(&p.batch)?;
                Ok(Encoded {
                    keys: p.keys,
                    feats,
                })
            });
            let stop = r.is_err();
            if tx.blocking_send(r).is_err() || stop {
                break;
            }
        }
    })
}

/// Streams frames of steps not in `done`, `batch` at a time, at most `want`.
async fn read_frames(
    mut stream: SendableRecordBatchStream,
    done: HashSet<(String, i64)>,
    bottom_up: HashMap<String, bool>,
    batch: usize,
    want: usize,
    tx: tokio::sync::mpsc::Sender<Result<Chunk, FeatureError>>,
) {
    let mut chunk = Chunk {
        keys: Vec::new(),
        frames: Vec::new(),
    };
    let mut sent = 0usize;
    while let Some(rb) = stream.next().await {
        let rows = match rb.map_err(FeatureError::from).and_then(|rb| frames_of(&rb)) {
            Ok(r) => r,
            Err(err) => {
                let _ = tx.send(Err(err)).await;
                return;
            }
        };
        for (key, px, h, w) in rows {
            if done.contains(&key) || sent + chunk.keys.len() >= want {
                continue;
            }
            let flip = bottom_up.get(&key.0).copied().unwrap_or(false);
            chunk.keys.push(key);
            chunk.frames.push((px, h, w, flip));
            if chunk.keys.len() == batch {
                sent += batch;
                let full = std::mem::replace(
                    &mut chunk,
                    Chunk {
                        keys: Vec::new(),
                        frames: Vec::new(),
                    },
                );
                if tx.send(Ok(full)).await.is_err() {
                    return;
                }
            }
        }
        if sent >= want {
            break;
        }
    }
    if !chunk.keys.is_empty() {
        let _ = tx.send(Ok(chunk)).await;
    }
}

/// One stored frame: its (episode, step), pixels, height and width.
type FrameRow = ((String, i64), Vec<u8>, usize, usize);

/// The frames of a batch of the frames query, each checked to be its step's size.
fn frames_of(rb: &RecordBatch) -> Result<Vec<FrameRow>, FeatureError> {
    let ids = strings(rb, s::EPISODE_ID)?;
    let steps = i64s(rb, s::STEP)?;
    let frames = binaries(rb, "frame")?;
    let h = i64s(rb, s::IMAGE_HEIGHT)?;
    let w = i64s(rb, s::IMAGE_WIDTH)?;
    let mut out = Vec::with_capacity(rb.num_rows());
    for i in 0..rb.num_rows() {
        let key = (ids.value(i).to_string(), steps.value(i));
        if frames.is_null(i) {
            return Err(FeatureError::Frame {
                episode_id: key.0,
                step: key.1,
                field: "frame".into(),
                reason: "this camera recorded no frame".into(),
            });
        }
        let (hh, ww) = (h.value(i).max(0) as usize, w.value(i).max(0) as usize);
        let px = frames.value(i);
        if px.len() != hh * ww * 3 {
            return Err(FeatureError::Frame {
                episode_id: key.0,
                step: key.1,
                field: "frame".into(),
                reason: format!("{} bytes, but the step says {hh}x{ww}x3", px.len()),
            });
        }
        out.push((key, px.to_vec(), hh, ww));
    }
    Ok(out)
}
