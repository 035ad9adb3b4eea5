//! The ingest stage driven as a library, without the binary: `ingest_paths` into a
//! temporary store, then the store's own session to check what landed.

use raid_ingest::synth::{write_dataset, SynthOptions};
use raid_ingest::{ingest_paths, FileOutcome, IngestOptions, LiberoReader};
use raid_store::datafusion::arrow::array::AsArray;
use raid_store::datafusion::arrow::datatypes::Int64Type;
use raid_store::output::query_read_only;
use raid_store::{SessionOptions, Store};
use std::sync::Arc;

/// `SELECT count(*) FROM table` in a fresh session.
async fn count(store: &Store, table: &str) -> i64 {
    let ctx = store.session(SessionOptions::default()).await.unwrap();
    let b = query_read_only(&ctx, &format!("SELECT count(*) FROM {table}"))
        .await
        .unwrap();
    b[0].column(0).as_primitive::<Int64Type>().value(0)
}

fn small_dataset(dir: &std::path::Path) -> std::path::PathBuf {
    let out = dir.join("synth");
    write_dataset(&SynthOptions {
        out: out.clone(),
        tasks: 2,
        demos: 2,
        min_steps: 10,
        max_steps: 12,
        image_size: 16,
        seed: 3,
    })
    .unwrap();
    out
}

#[tokio::test]
async fn ingest_paths_commits_each_source_once_and_reports_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = small_dataset(dir.path());
    let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
    let opts = IngestOptions::default();
    let first = ingest_paths(
        &store,
        Arc::new(LiberoReader),
        std::slice::from_ref(&data),
        &opts,
    )
    .await
    .unwrap();
    assert_eq!(first.files.len(), 2);
    assert_eq!(first.failed(), 0);
    let steps: usize = first
        .files
        .iter()
        .map(|(_, o)| match o {
            FileOutcome::Ingested {
                steps, episodes, ..
            } => {
                assert_eq!(*episodes, 2);
                *steps
            }
            other => panic!("{other:?}"),
        })
        .sum();
    assert_eq!(count(&store, "episodes").await, 4);
    assert_eq!(count(&store, "steps").await, steps as i64);
    assert_eq!(count(&store, "transitions").await, steps as i64 - 4);

    let again = ingest_paths(&store, Arc::new(LiberoReader), &[data], &opts)
        .await
        .unwrap();
    assert!(again
        .files
        .iter()
        .all(|(_, o)| matches!(o, FileOutcome::AlreadyIngested { .. })));
    assert_eq!(count(&store, "raw_steps").await, steps as i64);
}

#[tokio::test]
async fn a_bad_source_fails_alone_and_writes_nothing_of_itself() {
    let dir = tempfile::tempdir().unwrap();
    let data = small_dataset(dir.path());
    let bad = data.join("zz_broken_demo.hdf5");
    std::fs::write(&bad, b"not hdf5").unwrap();
    let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
    let report = ingest_paths(
        &store,
        Arc::new(LiberoReader),
        &[data],
        &IngestOptions::default(),
    )
    .await
    .unwrap();
    assert_eq!(report.failed(), 1);
    let (path, outcome) = report.files.last().unwrap();
    assert_eq!(path, &bad);
    let FileOutcome::Failed(err) = outcome else {
        panic!("{outcome:?}")
    };
    assert!(err.to_string().contains("zz_broken_demo.hdf5"), "{err}");
    assert_eq!(count(&store, "episodes").await, 4);
}

#[cfg(unix)]
#[tokio::test]
async fn a_dangling_symlink_fails_alone_and_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let data = small_dataset(dir.path());
    let link = data.join("zz_gone_demo.hdf5");
    std::os::unix::fs::symlink(dir.path().join("moved_away.hdf5"), &link).unwrap();
    let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
    let report = ingest_paths(
        &store,
        Arc::new(LiberoReader),
        &[data],
        &IngestOptions::default(),
    )
    .await
    .unwrap();
    assert_eq!(report.files.len(), 3);
    assert_eq!(report.failed(), 1);
    let (path, outcome) = report.files.last().unwrap();
    assert_eq!(path, &link);
    let FileOutcome::Failed(err) = outcome else {
        panic!("{outcome:?}")
    };
    let err = err.to_string();
    assert!(
        err.contains("zz_gone_demo.hdf5") && err.contains("moved_away.hdf5"),
        "{err}"
    );
    assert_eq!(count(&store, "episodes").await, 4, "the others landed");
}

#[tokio::test]
async fn shards_ingest_disjoint_sources_by_sha256_and_together_all_of_them() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synth");
    write_dataset(&SynthOptions {
        out: data.clone(),
        tasks: 6,
        demos: 1,
        min_steps: 4,
        max_steps: 6,
        image_size: 8,
        seed: 5,
    })
    .unwrap();
    let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
    let mut ingested = Vec::new();
    for i in 0..3 {
        let opts = IngestOptions {
            shard: raid_schemas::Shard::new(i, 3).unwrap(),
            ..Default::default()
        };
        let report = ingest_paths(
            &store,
            Arc::new(LiberoReader),
            std::slice::from_ref(&data),
            &opts,
        )
        .await
        .unwrap();
        assert_eq!(report.files.len() + report.other_shards, 6);
        for (_, outcome) in &report.files {
            assert!(
                matches!(outcome, FileOutcome::Ingested { .. }),
                "{outcome:?}"
            );
        }
        ingested.push(report.files.len());
    }
    assert_eq!(ingested.iter().sum::<usize>(), 6, "{ingested:?}");
    assert_eq!(count(&store, "sources").await, 6);
    assert_eq!(count(&store, "episodes").await, 6);
    // A shard run again finds its sources in the store and writes nothing.
    let again = ingest_paths(
        &store,
        Arc::new(LiberoReader),
        &[data],
        &IngestOptions {
            shard: raid_schemas::Shard::new(1, 3).unwrap(),
            ..Default::default()
        },
    )
    .await
    .unwrap();
    assert_eq!(again.files.len(), ingested[1]);
    assert!(again
        .files
        .iter()
        .all(|(_, o)| matches!(o, FileOutcome::AlreadyIngested { .. })));
}
