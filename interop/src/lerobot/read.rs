//! Reading one episode from the store: its steps in order (action, the state
//! columns, frames) and, when asked, its feature vectors. Each episode is one query,
//! so an export holds a few episodes in memory, never the dataset.

use super::layout::{FeatSpec, ACTION_DIM, CAMERA_KEYS, STATE_COLUMNS, STATE_NAMES};
use super::select::EpisodeMeta;
use crate::error::InteropError;
use deltalake::arrow::array::{Array, AsArray, RecordBatch};
use deltalake::arrow::compute::cast;
use deltalake::arrow::datatypes::{DataType, Field, Float32Type};
use deltalake::datafusion::prelude::SessionContext;
use raid_schemas::columns::{features as f, steps as s};
use raid_schemas::layout::{FEATURES, STEPS};
use raid_store::columns::{binaries, f32_matrix, i64s, strings};
use raid_store::session::{sql_in_list, sql_literal};
use raid_store::StoreError;
use std::sync::Arc;

/// The frames of one camera of one episode, packed RGB, frame after frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    /// The `steps` column they come from.
    pub column: &'static str,
    /// Height in pixels.
    pub height: usize,
    /// Width in pixels.
    pub width: usize,
    /// `n * height * width * 3` bytes, as the store holds them.
    pub pixels: Vec<u8>,
}

impl Frames {
    /// Frame `i`'s bytes.
    pub fn frame(&self, i: usize) -> &[u8] {
        let len = self.height * self.width * 3;
        &self.pixels[i * len..(i + 1) * len]
    }
}

/// One episode's data, read from the store.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeData {
    /// Its `episodes` row.
    pub meta: EpisodeMeta,
    /// Steps (frames of the LeRobot episode).
    pub n: usize,
    /// `n * 7` action values.
    pub action: Vec<f32>,
    /// `n * 8` state values: ee_pos ++ ee_ori ++ gripper_states.
    pub state: Vec<f32>,
    /// The cameras every step has a frame of, in [`CAMERA_KEYS`] order.
    pub cameras: Vec<Frames>,
    /// `n * dim` values for each feature spec asked for, in its order.
    pub features: Vec<Vec<f32>>,
}

/// Reads episode `meta`'s steps, and the features `feats` names (their `dim` is
/// taken from the first vector when 0).
pub async fn read_episode(
    ctx: &SessionContext,
    meta: EpisodeMeta,
    feats: &[FeatSpec],
) -> Result<EpisodeData, InteropError> {
    let mut cols = vec![s::STEP, s::ACTION, s::IMAGE_HEIGHT, s::IMAGE_WIDTH];
    cols.extend(STATE_COLUMNS.iter().map(|(c, _)| *c));
    cols.extend(CAMERA_KEYS.iter().map(|(c, _)| *c));
    let q = format!(
        "SELECT {} FROM {STEPS} WHERE {} = '{}' ORDER BY {}",
        cols.join(", "),
        s::EPISODE_ID,
        sql_literal(&meta.episode_id),
        s::STEP
    );
    let batches = ctx.sql(&q).await?.collect().await?;
    let n: usize = batches.iter().map(RecordBatch::num_rows).sum();
    if n as i64 != meta.n_steps {
        return Err(InteropError::Steps {
            episode: meta.episode_id.clone(),
            reason: format!(
                "the episodes row says {} steps, the steps table holds {n}",
                meta.n_steps
            ),
        });
    }
    let mut data = EpisodeData {
        n,
        action: Vec::with_capacity(n * ACTION_DIM),
        state: Vec::with_capacity(n * STATE_NAMES.len()),
        cameras: Vec::new(),
        features: Vec::new(),
        meta,
    };
    // A camera with no frame at any step is left out (a store without wrist frames);
    // one with frames at some steps only is refused in `push_frames`.
    let mut cams: Vec<Frames> = CAMERA_KEYS
        .iter()
        .filter(|(c, _)| {
            let nulls: usize = batches
                .iter()
                .map(|b| b.column_by_name(c).map_or(b.num_rows(), |a| a.null_count()))
                .sum();
            nulls < n || n == 0
        })
        .map(|(c, _)| Frames {
            column: c,
            height: 0,
            width: 0,
            pixels: Vec::new(),
        })
        .collect();
    let mut next_step = 0i64;
    for b in &batches {
        check_steps(&data.meta.episode_id, b, &mut next_step)?;
        let first = next_step - b.num_rows() as i64;
        data.push_numbers(b, first)?;
        push_frames(&data.meta.episode_id, b, first, &mut cams)?;
    }
    data.cameras = cams;
    if !feats.is_empty() {
        data.features = read_features(ctx, &data.meta.episode_id, n, feats).await?;
    }
    Ok(data)
}

/// Checks that batch `b` holds the steps `next_step..`, advancing it.
fn check_steps(episode: &str, b: &RecordBatch, next_step: &mut i64) -> Result<(), InteropError> {
    for step in i64s(b, s::STEP)?.iter() {
        let step = step.unwrap_or(-1);
        if step != *next_step {
            return Err(InteropError::Steps {
                episode: episode.to_string(),
                reason: format!("expected step {next_step}, found step {step} (steps must be 0, 1, 2, ... each once)"),
            });
        }
        *next_step += 1;
    }
    Ok(())
}

impl EpisodeData {
    /// Appends the action and state rows of batch `b`, whose first step is `first`.
    fn push_numbers(&mut self, b: &RecordBatch, first: i64) -> Result<(), InteropError> {
        let episode = &self.meta.episode_id;
        let rows = b.num_rows();
        let (action, present) = matrix(b, episode, first, s::ACTION, ACTION_DIM)?;
        if let Some(i) = present.iter().position(|p| !p) {
            return Err(missing(episode, first + i as i64, s::ACTION, "action"));
        }
        let parts: Vec<(Vec<f32>, usize)> = STATE_COLUMNS
            .iter()
            .map(|(col, w)| {
                let (m, present) = matrix(b, episode, first, col, *w)?;
                match present.iter().position(|p| !p) {
                    Some(i) => Err(missing(
                        episode,
                        first + i as i64,
                        col,
                        "observation.state = ee_pos ++ ee_ori ++ gripper_states",
                    )),
                    None => Ok((m, *w)),
                }
            })
            .collect::<Result<_, _>>()?;
        self.action.extend_from_slice(&action);
        for i in 0..rows {
            for (m, w) in &parts {
                self.state.extend_from_slice(&m[i * w..(i + 1) * w]);
            }
        }
        Ok(())
    }
}

/// Column `col` of `b` as `width` f32 a row, with the step of a row of another
/// width named.
fn matrix(
    b: &RecordBatch,
    episode: &str,
    first: i64,
    col: &str,
    width: usize,
) -> Result<(Vec<f32>, Vec<bool>), InteropError> {
    f32_matrix(b, col, width).map_err(|e| match e {
        StoreError::ColumnWidth {
            row,
            found,
            expected,
            ..
        } => InteropError::ColumnWidth {
            episode: episode.to_string(),
            step: first + row as i64,
            column: col.to_string(),
            found,
            expected,
        },
        other => other.into(),
    })
}

/// The error for step `step` of `episode` lacking `column`.
fn missing(episode: &str, step: i64, column: &str, needed: &'static str) -> InteropError {
    InteropError::MissingColumn {
        episode: episode.to_string(),
        step,
        column: column.to_string(),
        needed,
    }
}

/// Appends batch `b`'s frames (its first step is `first`) to each camera; a step
/// without a frame, or with one of another size than the episode's first, is an error.
fn push_frames(
    episode: &str,
    b: &RecordBatch,
    first: i64,
    cams: &mut [Frames],
) -> Result<(), InteropError> {
    let (h, w) = (i64s(b, s::IMAGE_HEIGHT)?, i64s(b, s::IMAGE_WIDTH)?);
    for cam in cams.iter_mut() {
        let col = binaries(b, cam.column)?;
        for i in 0..b.num_rows() {
            let step = first + i as i64;
            if col.is_null(i) {
                return Err(missing(
                    episode,
                    step,
                    cam.column,
                    "its camera has frames at other steps",
                ));
            }
            let (fh, fw) = (h.value(i).max(0) as usize, w.value(i).max(0) as usize);
            if cam.pixels.is_empty() {
                (cam.height, cam.width) = (fh, fw);
            }
            let frame = col.value(i);
            if (fh, fw) != (cam.height, cam.width) || frame.len() != fh * fw * 3 {
                return Err(InteropError::Steps {
                    episode: episode.to_string(),
                    reason: format!(
                        "step {step}: `{}` holds {} bytes for a {fh}x{fw} frame (the episode's frames are {}x{}x3)",
                        cam.column,
                        frame.len(),
                        cam.height,
                        cam.width
                    ),
                });
            }
            cam.pixels.extend_from_slice(frame);
        }
    }
    Ok(())
}

/// The feature vectors of `feats` for the `n` steps of `episode`, one `n * dim`
/// matrix per spec; a step without its vector is an error naming encoder and camera.
async fn read_features(
    ctx: &SessionContext,
    episode: &str,
    n: usize,
    feats: &[FeatSpec],
) -> Result<Vec<Vec<f32>>, InteropError> {
    let ids: Vec<&str> = feats.iter().map(|f| f.encoder_id.as_str()).collect();
    let q = format!(
        "SELECT {st}, {enc}, {cam}, {feat} FROM {FEATURES} WHERE {ep} = '{}' AND {}",
        sql_literal(episode),
        sql_in_list(f::ENCODER_ID, &ids),
        st = f::STEP,
        enc = f::ENCODER_ID,
        cam = f::CAMERA,
        feat = f::FEAT,
        ep = f::EPISODE_ID,
    );
    let mut out: Vec<Vec<f32>> = vec![Vec::new(); feats.len()];
    let mut seen: Vec<Vec<bool>> = vec![vec![false; n]; feats.len()];
    let list_ty = DataType::List(Arc::new(Field::new("item", DataType::Float32, true)));
    for b in ctx.sql(&q).await?.collect().await? {
        let (steps, enc, cam) = (
            i64s(&b, f::STEP)?,
            strings(&b, f::ENCODER_ID)?,
            strings(&b, f::CAMERA)?,
        );
        let col = b
            .column_by_name(f::FEAT)
            .ok_or_else(|| StoreError::NoColumn {
                column: f::FEAT.to_string(),
            })?;
        let col = cast(col, &list_ty).map_err(|error| StoreError::ColumnType {
            column: f::FEAT.to_string(),
            error: Box::new(error),
        })?;
        let lists = col.as_list::<i32>();
        for i in 0..b.num_rows() {
            let Some(k) = feats
                .iter()
                .position(|f| f.encoder_id == enc.value(i) && f.camera == cam.value(i))
            else {
                continue;
            };
            let step = steps.value(i);
            let v = lists.value(i);
            let v = v.as_primitive::<Float32Type>().values();
            let dim = if feats[k].dim == 0 {
                v.len()
            } else {
                feats[k].dim
            };
            if v.len() != dim {
                return Err(InteropError::ColumnWidth {
                    episode: episode.to_string(),
                    step,
                    column: feats[k].key.clone(),
                    found: v.len(),
                    expected: dim,
                });
            }
            if step < 0 || step as usize >= n || seen[k][step as usize] {
                return Err(InteropError::Steps {
                    episode: episode.to_string(),
                    reason: format!(
                        "features: step {step} of {} is out of range or repeated",
                        feats[k].key
                    ),
                });
            }
            if out[k].is_empty() {
                out[k] = vec![0.0; n * dim];
            }
            out[k][step as usize * dim..(step as usize + 1) * dim].copy_from_slice(v);
            seen[k][step as usize] = true;
        }
    }
    for (k, spec) in feats.iter().enumerate() {
        if let Some(step) = seen[k].iter().position(|s| !s) {
            return Err(missing(
                episode,
                step as i64,
                &format!(
                    "feature of encoder {} from {}",
                    spec.encoder_id, spec.camera
                ),
                "--with-features needs every step featurised: run `raidstore features`",
            ));
        }
    }
    Ok(out)
}
