//! The features stage driven as a library, without the binary: `featurise` with the
//! built-in encoder over a store that the ingest library filled; and (`effnet_lite0`)
//! the installed pretrained encoder's preprocessing against torchvision's.

mod effnet_lite0;

use raid_features::{featurise, BuiltinEncoder, FeatureOptions};
use raid_ingest::synth::SynthOptions;
use raid_store::datafusion::arrow::array::AsArray;
use raid_store::datafusion::arrow::datatypes::Int64Type;
use raid_store::output::query_read_only;
use raid_store::{SessionOptions, Store};

async fn count(store: &Store, query: &str) -> i64 {
    let ctx = store.session(SessionOptions::default()).await.unwrap();
    let b = query_read_only(&ctx, query).await.unwrap();
    b[0].column(0).as_primitive::<Int64Type>().value(0)
}

/// A store under `dir` holding `tasks` x `demos` synthetic demos of `steps` steps
/// (16 px), ingested by the ingest library; returns it and its step count.
async fn ingested(
    dir: &std::path::Path,
    tasks: usize,
    demos: usize,
    steps: (usize, usize),
    seed: u64,
) -> (Store, u64) {
    let synth = SynthOptions {
        out: Default::default(),
        tasks,
        demos,
        min_steps: steps.0,
        max_steps: steps.1,
        image_size: 16,
        seed,
        ..Default::default()
    };
    let store = raid_testkit::ingested_store(dir, synth).await;
    let steps = count(&store, "SELECT count(*) FROM steps").await as u64;
    (store, steps)
}

#[tokio::test]
async fn featurise_encodes_every_step_once_and_resumes_where_a_limit_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let (store, steps) = ingested(dir.path(), 1, 3, (10, 12), 4).await;

    let opts = FeatureOptions {
        batch: 8,
        commit_every: 8,
        limit: Some(10),
        progress: false,
        ..Default::default()
    };
    let encoder = Box::new(BuiltinEncoder::new("agentview"));
    let part = featurise(&store, encoder, None, &opts).await.unwrap();
    assert_eq!(part.encoded, 10);
    assert_eq!(part.remaining, steps - 10);
    assert!(part.commits >= 2, "{part:?}");

    let rest = FeatureOptions {
        limit: None,
        ..opts
    };
    let encoder = Box::new(BuiltinEncoder::new("agentview"));
    let done = featurise(&store, encoder, None, &rest).await.unwrap();
    assert_eq!(
        (done.already, done.encoded, done.remaining),
        (10, steps - 10, 0)
    );
    let rows = count(&store, "SELECT count(*) FROM features").await as u64;
    let keys = count(
        &store,
        "SELECT count(DISTINCT episode_id || '/' || CAST(step AS VARCHAR)) FROM features",
    )
    .await as u64;
    assert_eq!((rows, keys), (steps, steps));
}

#[tokio::test]
async fn three_shards_in_turn_encode_exactly_the_steps_of_one_run_each_once() {
    let dir = tempfile::tempdir().unwrap();
    let (store, steps) = ingested(dir.path(), 2, 4, (6, 9), 9).await;
    let mut encoded = Vec::new();
    for i in 0..3 {
        let opts = FeatureOptions {
            shard: raid_schemas::Shard::new(i, 3).unwrap(),
            ..Default::default()
        };
        let report = featurise(
            &store,
            Box::new(BuiltinEncoder::new("agentview")),
            None,
            &opts,
        )
        .await
        .unwrap();
        assert_eq!(report.remaining, 0, "{report:?}");
        encoded.push(report.encoded);
        // Each shard's episodes are featurised whole: no episode is split.
        let split = count(
            &store,
            "SELECT count(*) FROM (SELECT f.episode_id FROM features f \
             JOIN episodes e USING (episode_id) GROUP BY f.episode_id, e.n_steps \
             HAVING count(*) <> e.n_steps)",
        )
        .await;
        assert_eq!(split, 0, "shard {i} left an episode half-featurised");
    }
    assert_eq!(encoded.iter().sum::<u64>(), steps, "{encoded:?}");
    assert!(
        encoded.iter().filter(|&&n| n > 0).count() >= 2,
        "{encoded:?}"
    );
    let whole = featurise(
        &store,
        Box::new(BuiltinEncoder::new("agentview")),
        None,
        &FeatureOptions::default(),
    )
    .await
    .unwrap();
    assert_eq!((whole.encoded, whole.already), (0, steps));
}
