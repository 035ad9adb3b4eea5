//! The ingest stage driven as a library, without the binary: `ingest_paths` into a
//! temporary store, then the store's own session to check what landed.

use raid_ingest::robomimic::{write_file, DemoRecord, FileAttrs};
use raid_ingest::synth::{write_dataset, SynthOptions};
use raid_ingest::{ingest_paths, FileOutcome, IngestOptions, LiberoReader};
use raid_store::columns::strings;
use raid_store::datafusion::arrow::array::AsArray;
use raid_store::datafusion::arrow::datatypes::Int64Type;
use raid_store::output::query_read_only;
use raid_store::user_file::OutputGuard;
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
        ..Default::default()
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
        ..Default::default()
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

/// Init state 7 of task 0 of libero_spatial, as the LIBERO package holds it.
fn benchmark_init_state() -> Vec<f64> {
    let text = include_str!("../../tests/data/libero_spatial_task0_init_state7.json");
    let sample: serde_json::Value = serde_json::from_str(text).unwrap();
    serde_json::from_value(sample["init_state"].clone()).unwrap()
}

/// A LIBERO-layout demo of 3 steps that starts from `init_state`.
fn demo_from(init_state: Vec<f64>, ints: Vec<(String, i64)>) -> DemoRecord {
    let (len, size) = (3, 4);
    let rows = |w: usize| vec![0.1; len * w];
    let mut states = init_state.clone();
    states.extend(vec![0.0; init_state.len() * (len - 1)]);
    DemoRecord {
        len,
        model_file: "<mujoco/>".into(),
        init_state,
        ints,
        actions: rows(7),
        states,
        robot_states: rows(9),
        rewards: vec![0, 0, 1],
        dones: vec![0, 0, 1],
        image_size: size,
        agentview: vec![7; len * size * size * 3],
        eye_in_hand: vec![9; len * size * size * 3],
        joint_states: rows(7),
        gripper_states: rows(2),
        ee_pos: rows(3),
        ee_ori: rows(3),
        ..Default::default()
    }
}

#[tokio::test]
async fn a_demo_that_starts_from_a_benchmark_init_state_is_recorded_with_its_index() {
    let dir = tempfile::tempdir().unwrap();
    let task = raid_schemas::tasks::LIBERO_SPATIAL[0];
    let attrs = FileAttrs {
        env_name: "Libero_Tabletop_Manipulation".into(),
        problem_info: r#"{"language_instruction": "pick it up"}"#.into(),
        bddl_file_name: format!("libero/libero/./bddl_files/libero_spatial/{task}.bddl"),
        bddl_file_content: "(define)".into(),
        env_args: r#"{"env_kwargs": {"control_freq": 20}}"#.into(),
        ..Default::default()
    };
    let exact = benchmark_init_state();
    // As a recorder that kept f32 and its own clock would have stored it.
    let mut recorded: Vec<f64> = exact.iter().map(|&v| v as f32 as f64).collect();
    recorded[0] = 0.25;
    let mut elsewhere = exact.clone();
    elsewhere[12] += 0.01;
    let demos = [
        demo_from(exact, Vec::new()),
        demo_from(recorded, Vec::new()),
        demo_from(elsewhere.clone(), Vec::new()),
        demo_from(elsewhere, vec![("init_state_index".into(), 41)]),
    ];
    let path = dir.path().join(format!("{task}_demo.hdf5"));
    write_file(&OutputGuard::default(), &path, &attrs, &demos).unwrap();
    let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
    let report = ingest_paths(
        &store,
        Arc::new(LiberoReader),
        std::slice::from_ref(&path),
        &IngestOptions::default(),
    )
    .await
    .unwrap();
    assert_eq!(report.failed(), 0);
    let ctx = store.session(SessionOptions::default()).await.unwrap();
    let q = "SELECT demo_key, attrs FROM episodes ORDER BY demo_key";
    let mut starts = Vec::new();
    for b in query_read_only(&ctx, q).await.unwrap() {
        let attrs = strings(&b, "attrs").unwrap();
        for r in 0..b.num_rows() {
            let v: serde_json::Value = serde_json::from_str(attrs.value(r)).unwrap();
            starts.push(v["benchmark_init_states"].clone());
        }
    }
    let at = |index: usize, by: &str| serde_json::json!([{ "suite": "libero_spatial", "task": 0, "index": index, "by": by }]);
    assert_eq!(starts[0], at(7, "init_state"), "the benchmark's own state");
    assert_eq!(starts[1], at(7, "init_state"), "the same state, as f32");
    assert!(starts[2].is_null(), "another state: {}", starts[2]);
    assert_eq!(
        starts[3],
        at(41, "init_state_index"),
        "a simulator recording"
    );
}
