//! The bank stage driven as a library, without the binary: `build_bank` over a
//! store that the ingest, features and stats libraries prepared.

use raid_bank::{build_bank, load_ref};
use raid_ingest::synth::DATASET;
use raid_schemas::bank::Selection;
use raid_schemas::ids::EncoderId;
use raid_schemas::{Alignment, Protocol};
use raid_store::datafusion::arrow::array::AsArray;
use raid_store::datafusion::arrow::datatypes::Int64Type;
use raid_store::output::query_read_only;
use raid_store::session::sql_in_list;
use raid_store::{SessionOptions, Store};
use std::collections::HashSet;

const CAMERA: &str = "agentview";

/// A store holding 2 tasks x 3 synthetic demos of 8-10 steps (32 px), their
/// built-in features and statistics; returns it with the encoder's id.
async fn prepared_store(dir: &std::path::Path) -> (Store, EncoderId) {
    let prepared = raid_testkit::featurised_store(dir, raid_testkit::small_synth(5), CAMERA).await;
    assert_eq!(prepared.stats_added, 6);
    (prepared.store, prepared.encoder_id)
}

fn selection(encoder_id: EncoderId, protocol: Protocol) -> Selection {
    Selection {
        dataset: DATASET.into(),
        encoder_id,
        camera: CAMERA.into(),
        tasks: None,
        demos_per_task: None,
        demos: None,
        val_fraction: 0.2,
        seed: 0,
        alignment: Alignment::Next,
        protocol,
    }
}

/// Transitions of `episodes` as the store's `transitions` view counts them.
async fn transitions_of<S: AsRef<str>>(store: &Store, episodes: &[S]) -> usize {
    let ctx = store.session(SessionOptions::default()).await.unwrap();
    let q = format!(
        "SELECT count(*) FROM transitions WHERE {}",
        sql_in_list("episode_id", episodes)
    );
    let b = query_read_only(&ctx, &q).await.unwrap();
    b[0].column(0).as_primitive::<Int64Type>().value(0) as usize
}

#[tokio::test]
async fn build_bank_splits_counts_and_serves_as_its_manifest_says() {
    let dir = tempfile::tempdir().unwrap();
    let (store, encoder_id) = prepared_store(dir.path()).await;

    let first = build_bank(
        &store,
        "fx",
        selection(encoder_id.clone(), Protocol::Honest),
    )
    .await
    .unwrap();
    assert!(first.created && first.tag_moved, "{}", first.summary());
    let m = &first.manifest;
    assert_eq!(m.name, "fx");
    assert_eq!(m.protocol, Protocol::Honest);
    assert_eq!(m.id, m.content_id());
    assert_eq!(m.encoder_id, encoder_id);

    // 3 demos per task, val fraction 0.2: one validation demo per task.
    let train: Vec<String> = m.splits.train.iter().map(|e| e.to_string()).collect();
    let val: Vec<String> = m.splits.val.iter().map(|e| e.to_string()).collect();
    assert_eq!((train.len(), val.len()), (4, 2));
    assert_eq!(
        (m.counts.train_episodes, m.counts.val_episodes),
        (train.len(), val.len())
    );
    let train_set: HashSet<&String> = train.iter().collect();
    let val_set: HashSet<&String> = val.iter().collect();
    assert!(train_set.is_disjoint(&val_set));
    assert_eq!(train_set.len() + val_set.len(), 6);
    assert_eq!(
        m.counts.train_transitions,
        transitions_of(&store, &train).await
    );
    assert_eq!(m.counts.val_transitions, transitions_of(&store, &val).await);
    assert_eq!(m.action_stats.from, "train");
    assert_eq!(m.action_stats.episodes, train.len());

    // Honest: the index serves exactly the train transitions, none of a val episode.
    assert_eq!(m.counts.served, m.counts.train_transitions);
    let bank = load_ref(&store, "fx").await.unwrap();
    assert_eq!(bank.manifest, *m);
    let p = &bank.payload;
    assert_eq!(
        p.len(),
        m.counts.train_transitions + m.counts.val_transitions
    );
    let (_, served, _) = p.index().unwrap();
    assert_eq!(served.len(), m.counts.served);
    assert!(served
        .iter()
        .all(|&r| p.train[r] && !val_set.contains(&p.episode_id[r])));

    // The same inputs again: the same id, nothing written, `latest` already there.
    let again = build_bank(
        &store,
        "fx",
        selection(encoder_id.clone(), Protocol::Honest),
    )
    .await
    .unwrap();
    assert_eq!(again.manifest.id, m.id);
    assert!(!again.created && !again.tag_moved, "{}", again.summary());

    // The paper protocol is another snapshot, and says that it serves val rows.
    let paper = build_bank(&store, "fx", selection(encoder_id, Protocol::Paper))
        .await
        .unwrap();
    let pm = &paper.manifest;
    assert_ne!(pm.id, m.id);
    assert_eq!(pm.protocol, Protocol::Paper);
    assert_eq!(pm.action_stats.from, "all");
    assert_eq!(
        pm.counts.served,
        pm.counts.train_transitions + pm.counts.val_transitions
    );
}
