//! Fixtures of the job's unit tests.

use crate::source::{EpisodeData, EpisodeMeta, StepData};
use deltalake::arrow::array::AsArray;
use raid_store::output::query_read_only;
use raid_store::{SessionOptions, Store};
use serde_json::json;

/// One episode `key` of 3 steps with 2x2 frames.
pub(super) fn episode(key: &str) -> EpisodeData {
    EpisodeData {
        meta: EpisodeMeta {
            demo_key: key.into(),
            dataset: "t".into(),
            task_index: Some(0),
            task_name: "task".into(),
            language: "do it".into(),
            fps: 20.0,
            image_convention: "upright".into(),
            attrs: json!({}),
        },
        steps: StepData {
            len: 3,
            actions: vec![0.5; 21],
            rewards: vec![0.0; 3],
            dones: vec![false, false, true],
            height: 2,
            width: 2,
            agentview: vec![7; 36],
            ..Default::default()
        },
    }
}

pub(super) async fn count(store: &Store, table: &str) -> i64 {
    let ctx = store.session(SessionOptions::default()).await.unwrap();
    let b = query_read_only(&ctx, &format!("SELECT count(*) FROM {table}"))
        .await
        .unwrap();
    b[0].column(0)
        .as_primitive::<deltalake::arrow::datatypes::Int64Type>()
        .value(0)
}
