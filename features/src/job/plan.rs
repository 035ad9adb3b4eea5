//! What a featurisation run has to do, read from the store before anything is
//! encoded: the claim its commits carry, the steps that already have a feature for
//! the encoder, and the episodes with steps left.

use crate::encoder::EncoderInfo;
use crate::error::FeatureError;
use crate::frame::is_bottom_up;
use deltalake::datafusion::prelude::SessionContext;
use raid_schemas::columns::{episodes as e, features as f};
use raid_schemas::layout::{EPISODES, FEATURES};
use raid_schemas::Shard;
use raid_store::columns::{i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::sql_literal;
use raid_store::{Claim, SessionOptions, Store};
use std::collections::{HashMap, HashSet};

/// What a run has to do, read from the store before anything is encoded.
pub(crate) struct Plan {
    /// The claim every commit of this run carries.
    pub(crate) claim: Claim,
    /// Where the frames come from and which steps to skip.
    pub(crate) work: Work,
    /// Steps without a feature.
    pub(crate) missing: u64,
    /// Version of `features` when planned (`None`: no table yet).
    pub(crate) version: Option<u64>,
}

/// The frames still to encode: a session over the store, the steps already done,
/// and the episodes with steps left.
pub(crate) struct Work {
    /// The session the frames are read in.
    pub(crate) ctx: SessionContext,
    /// (episode, step) pairs that already have a feature for the encoder.
    pub(crate) done: HashSet<(String, i64)>,
    /// The episodes with steps left, by episode id.
    pub(crate) todo: HashMap<String, Todo>,
}

/// An episode with steps left to encode.
pub(crate) struct Todo {
    /// Its steps without a feature.
    pub(crate) missing: u64,
    /// Whether its frames are stored bottom-up (its `image_convention`).
    pub(crate) bottom_up: bool,
}

/// Reads the claim, then what is already featurised and what is left, reading
/// `batch` rows at a time. Only `shard`'s episodes are planned.
pub(crate) async fn plan(
    store: &Store,
    info: &EncoderInfo,
    batch: usize,
    shard: Shard,
) -> Result<Plan, FeatureError> {
    // The claim is read before the plan, so a commit the plan did not see makes
    // this run's next append stale (and it re-reads what is done).
    let app_id = features_claim(info);
    let claim = Claim::new(&app_id, store.claim_version(FEATURES, &app_id).await?);
    let ctx = store
        .session(SessionOptions {
            batch_size: Some(batch),
            ..Default::default()
        })
        .await?;
    let mut done = featurised_steps(&ctx, info).await?;
    done.retain(|(episode, _)| shard.owns(episode));
    let mut todo = episodes_to_do(&ctx, &done).await?;
    todo.retain(|episode, _| shard.owns(episode));
    let missing = todo.values().map(|t| t.missing).sum();
    let version = store
        .current_table(FEATURES)
        .await?
        .and_then(|t| t.version());
    Ok(Plan {
        claim,
        work: Work { ctx, done, todo },
        missing,
        version,
    })
}

/// (episode, step) pairs that already have a feature for `info`.
pub(crate) async fn featurised_steps(
    ctx: &SessionContext,
    info: &EncoderInfo,
) -> Result<HashSet<(String, i64)>, FeatureError> {
    let q = format!(
        "SELECT {ep}, {st} FROM {FEATURES} WHERE {enc} = '{}' AND {cam} = '{}'",
        sql_literal(&info.id),
        sql_literal(&info.camera),
        ep = f::EPISODE_ID,
        st = f::STEP,
        enc = f::ENCODER_ID,
        cam = f::CAMERA,
    );
    let mut out = HashSet::new();
    for b in query_read_only(ctx, &q).await? {
        let (ids, steps) = (strings(&b, f::EPISODE_ID)?, i64s(&b, f::STEP)?);
        for i in 0..b.num_rows() {
            out.insert((ids.value(i).to_string(), steps.value(i)));
        }
    }
    Ok(out)
}

/// Committed episodes with at least one step lacking a feature.
async fn episodes_to_do(
    ctx: &SessionContext,
    done: &HashSet<(String, i64)>,
) -> Result<HashMap<String, Todo>, FeatureError> {
    let mut per_episode: HashMap<&str, u64> = HashMap::new();
    for (ep, _) in done {
        *per_episode.entry(ep.as_str()).or_default() += 1;
    }
    let q = format!(
        "SELECT {}, {}, {} FROM {EPISODES}",
        e::EPISODE_ID,
        e::N_STEPS,
        e::IMAGE_CONVENTION
    );
    let mut out = HashMap::new();
    for b in query_read_only(ctx, &q).await? {
        let ids = strings(&b, e::EPISODE_ID)?;
        let n = i64s(&b, e::N_STEPS)?;
        let conv = strings(&b, e::IMAGE_CONVENTION)?;
        for i in 0..b.num_rows() {
            let have = per_episode.get(ids.value(i)).copied().unwrap_or(0);
            let total = n.value(i).max(0) as u64;
            if have < total {
                out.insert(
                    ids.value(i).to_string(),
                    Todo {
                        missing: total - have,
                        bottom_up: is_bottom_up(conv.value(i)),
                    },
                );
            }
        }
    }
    Ok(out)
}

/// The claim every commit of one encoder and camera's features carries.
fn features_claim(info: &EncoderInfo) -> String {
    format!("raidstore.features.{}.{}", info.id, info.camera)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builtin::BuiltinEncoder;
    use crate::encoder::Encoder;
    use crate::job::{featurise, FeatureOptions};
    use raid_ingest::synth::{write_dataset, SynthOptions};
    use raid_ingest::{ingest_paths, IngestOptions, LiberoReader};
    use std::sync::Arc;

    /// A store under `dir` holding 4 synthetic demos of 5 to 7 steps, ingested.
    async fn ingested(dir: &std::path::Path) -> Store {
        let data = dir.join("synth");
        write_dataset(&SynthOptions {
            out: data.clone(),
            tasks: 1,
            demos: 4,
            min_steps: 5,
            max_steps: 7,
            image_size: 16,
            seed: 3,
            ..Default::default()
        })
        .unwrap();
        let store = Store::open(dir.join("store").to_str().unwrap()).unwrap();
        let opts = IngestOptions::default();
        ingest_paths(&store, Arc::new(LiberoReader), &[data], &opts)
            .await
            .unwrap();
        store
    }

    #[test]
    fn the_claim_names_the_encoder_and_its_camera() {
        let agent = BuiltinEncoder::new("agentview").info().clone();
        let hand = BuiltinEncoder::new("eye_in_hand").info().clone();
        assert_eq!(
            features_claim(&agent),
            format!("raidstore.features.{}.agentview", agent.id)
        );
        assert_ne!(features_claim(&agent), features_claim(&hand));
    }

    #[tokio::test]
    async fn a_plan_counts_what_is_left_and_shards_split_it_by_episode() {
        let dir = tempfile::tempdir().unwrap();
        let store = ingested(dir.path()).await;
        let info = BuiltinEncoder::new("agentview").info().clone();
        let whole = plan(&store, &info, 4, Shard::WHOLE).await.unwrap();
        assert!(whole.work.done.is_empty());
        assert_eq!(whole.version, None, "no features table yet");
        assert_eq!(whole.work.todo.len(), 4);
        let steps: u64 = whole.work.todo.values().map(|t| t.missing).sum();
        assert_eq!(whole.missing, steps);
        assert!((20..=28).contains(&steps), "{steps}");
        let mut split = 0;
        for i in 0..2 {
            let shard = Shard::new(i, 2).unwrap();
            let part = plan(&store, &info, 4, shard).await.unwrap();
            assert!(part.work.todo.keys().all(|ep| shard.owns(ep)));
            split += part.missing;
        }
        assert_eq!(split, whole.missing);
    }

    #[tokio::test]
    async fn a_plan_skips_the_steps_already_committed() {
        let dir = tempfile::tempdir().unwrap();
        let store = ingested(dir.path()).await;
        let encoder = BuiltinEncoder::new("agentview");
        let info = encoder.info().clone();
        let opts = FeatureOptions {
            batch: 4,
            commit_every: 4,
            limit: Some(8),
            ..Default::default()
        };
        let report = featurise(&store, Box::new(encoder), None, &opts)
            .await
            .unwrap();
        assert_eq!(report.encoded, 8);
        let after = plan(&store, &info, 4, Shard::WHOLE).await.unwrap();
        assert_eq!(after.work.done.len(), 8);
        assert_eq!(after.missing, report.remaining);
        assert_eq!(after.version, report.version);
    }
}
