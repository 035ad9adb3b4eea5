//! Frames of a few transitions, read from the store's `steps` table and turned
//! upright, for the transitions figure.

use crate::error::TrainError;
use crate::plots::Frame;
use deltalake::arrow::array::Array;
use raid_schemas::columns::{camera_column, episodes as e, steps as s};
use raid_schemas::layout::{EPISODES, STEPS};
use raid_store::columns::{binaries, i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::sql_literal;
use raid_store::{SessionOptions, Store};
use std::collections::HashMap;

/// Upright frames of `camera` for each (episode, step) asked for; those the store
/// does not hold are absent from the map.
pub async fn frames(
    store: &Store,
    camera: &str,
    wanted: &[(String, i64)],
) -> Result<HashMap<(String, i64), Frame>, TrainError> {
    let mut out = HashMap::new();
    if wanted.is_empty() {
        return Ok(out);
    }
    let col = camera_column(camera).ok_or_else(|| TrainError::UnknownCamera(camera.to_string()))?;
    let ctx = store
        .session(SessionOptions {
            batch_size: Some(64),
            ..Default::default()
        })
        .await?;
    let list = |it: Vec<String>| it.join(", ");
    let episodes = list(
        wanted
            .iter()
            .map(|(ep, _)| format!("'{}'", sql_literal(ep)))
            .collect(),
    );
    let steps = list(wanted.iter().map(|(_, st)| st.to_string()).collect());
    let q = format!(
        "SELECT s.{id}, s.{step}, s.{col} AS frame, CAST(s.{h} AS BIGINT) AS h, CAST(s.{w} AS BIGINT) AS w, \
                e.{conv} AS convention \
         FROM {STEPS} s JOIN {EPISODES} e ON s.{id} = e.{eid} \
         WHERE s.{id} IN ({episodes}) AND s.{step} IN ({steps})",
        id = s::EPISODE_ID,
        step = s::STEP,
        h = s::IMAGE_HEIGHT,
        w = s::IMAGE_WIDTH,
        conv = e::IMAGE_CONVENTION,
        eid = e::EPISODE_ID,
    );
    let want: std::collections::HashSet<&(String, i64)> = wanted.iter().collect();
    for b in query_read_only(&ctx, &q).await? {
        let (ids, st, fr, hs, ws, conv) = (
            strings(&b, s::EPISODE_ID)?,
            i64s(&b, s::STEP)?,
            binaries(&b, "frame")?,
            i64s(&b, "h")?,
            i64s(&b, "w")?,
            strings(&b, "convention")?,
        );
        for r in 0..b.num_rows() {
            let key = (ids.value(r).to_string(), st.value(r));
            if !want.contains(&key) || fr.is_null(r) {
                continue;
            }
            let (h, w) = (hs.value(r) as usize, ws.value(r) as usize);
            let bytes = fr.value(r);
            if bytes.len() != h * w * 3 {
                continue;
            }
            let rgb = if conv.value(r) == "opengl" {
                bytes.chunks_exact(w * 3).rev().flatten().copied().collect()
            } else {
                bytes.to_vec()
            };
            out.insert(
                key,
                Frame {
                    width: w,
                    height: h,
                    rgb,
                },
            );
        }
    }
    Ok(out)
}
