//! End-to-end: writers run side by side, as nightly rebuilds and sharded jobs run
//! them. Two `ingest`s (of the same or of disjoint inputs) or two `features` at
//! once leave exactly the tables one process leaves: nothing lost, nothing doubled.
//! Both writers are held at the same point of their plan (a fault-point pause), so
//! each plans before the other commits: the race happens on every run.

use crate::common::*;
use std::path::Path;
use std::process::{Command, Output};

/// Runs `raidstore --store STORE ARGS` in two processes at once, each pausing
/// `pause` (`point:ms`) before its first commit; returns both outputs.
fn twice_at_once(
    store: &str,
    a: &[&str],
    b: &[&str],
    pause: &str,
    env: &[(&str, String)],
) -> [Output; 2] {
    let runs = [a, b].map(|args| Run {
        args: args.iter().map(|s| s.to_string()).collect(),
        env: Vec::new(),
    });
    let [first, second]: [Output; 2] = at_once(store, &runs, pause, env)
        .try_into()
        .expect("two outputs");
    [first, second]
}

/// One process of [`at_once`]: its arguments and its own environment.
pub(crate) struct Run {
    /// The arguments after `--store STORE`.
    pub args: Vec<String>,
    /// Variables only this process gets.
    pub env: Vec<(&'static str, String)>,
}

/// Runs every `run` at once against `store`, each pausing `pause` (`point:ms`)
/// before its first commit, with `env` besides its own; asserts that every one
/// succeeded and returns their outputs in order.
pub(crate) fn at_once(
    store: &str,
    runs: &[Run],
    pause: &str,
    env: &[(&str, String)],
) -> Vec<Output> {
    let children: Vec<_> = runs
        .iter()
        .map(|run| {
            let mut cmd = Command::new(env!("CARGO_BIN_EXE_raidstore"));
            cmd.arg("--store").arg(store).args(&run.args);
            cmd.env_remove("RAIDSTORE_STORE");
            cmd.env("RAIDSTORE_FAULT_PAUSE", pause);
            for (k, v) in env.iter().chain(&run.env) {
                cmd.env(k, v);
            }
            cmd.stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("raidstore starts")
        })
        .collect();
    let outs: Vec<Output> = children
        .into_iter()
        .map(|c| c.wait_with_output().unwrap())
        .collect();
    for o in &outs {
        assert!(
            o.status.success(),
            "a concurrent writer failed:\n{}",
            stderr(o)
        );
    }
    outs
}

/// What two stores must agree on: per table, its rows and distinct keys, and every
/// episode's step count, so a doubled or lost row anywhere shows.
pub(crate) fn contents(store: &str, env: &[(&str, String)]) -> String {
    let queries = [
        "SELECT count(*) AS n, count(DISTINCT episode_id) AS ids FROM episodes",
        "SELECT count(*) AS n, count(DISTINCT episode_id || '/' || CAST(step AS VARCHAR)) AS keys FROM raw_steps",
        "SELECT count(*) AS n FROM transitions",
        "SELECT count(*) AS n, count(DISTINCT episode_id || field || CAST(dim AS VARCHAR)) AS keys FROM episode_stats",
        "SELECT count(*) AS n, count(DISTINCT episode_id || '/' || CAST(step AS VARCHAR) || encoder_id) AS keys FROM features",
        "SELECT episode_id, count(*) AS n FROM raw_steps GROUP BY 1 ORDER BY 1",
    ];
    let pairs: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();
    queries
        .iter()
        .map(|q| {
            let out = run_env(store, &["sql", q, "--format", "csv"], &pairs);
            assert!(out.status.success(), "{q}: {}", stderr(&out));
            String::from_utf8(out.stdout).unwrap()
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Two synthetic datasets with no file in common.
pub(crate) fn two_datasets(dir: &Path) -> (String, String) {
    let (a, b) = (dir.join("a"), dir.join("b"));
    small_synth(&a, 2, 3, 1);
    small_synth(&b, 2, 3, 2);
    (a.display().to_string(), b.display().to_string())
}

/// A store that one process filled with `ingests`, then `features` when asked.
pub(crate) fn reference(dir: &Path, ingests: &[&str], features: bool) -> String {
    let store = dir.join("reference").display().to_string();
    for i in ingests {
        ok(&store, &["ingest", "libero", i]);
    }
    if features {
        ok(
            &store,
            &["features", "--encoder", "builtin", "--commit-every", "64"],
        );
    }
    store
}

pub(crate) const INGEST_PAUSE: &str = "ingest.before_commit:1500";
pub(crate) const FEATURES_PAUSE: &str = "features.before_commit:1500";

#[test]
fn two_ingests_of_the_same_files_at_once_equal_one() {
    let dir = tempfile::tempdir().unwrap();
    let (a, _) = two_datasets(dir.path());
    let store = dir.path().join("store").display().to_string();
    let args = ["ingest", "libero", a.as_str()];
    let outs = twice_at_once(&store, &args, &args, INGEST_PAUSE, &[]);
    let said: String = outs
        .iter()
        .map(|o| String::from_utf8_lossy(&o.stdout).to_string())
        .collect();
    assert!(
        said.contains("already ingested"),
        "one writer must find the other's work:\n{said}"
    );
    assert_eq!(
        contents(&store, &[]),
        contents(&reference(dir.path(), &[&a], false), &[])
    );
}

#[test]
fn two_ingests_of_disjoint_files_at_once_equal_both_in_turn() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = two_datasets(dir.path());
    let store = dir.path().join("store").display().to_string();
    twice_at_once(
        &store,
        &["ingest", "libero", &a],
        &["ingest", "libero", &b],
        INGEST_PAUSE,
        &[],
    );
    let one = reference(dir.path(), &[&a, &b], false);
    assert_eq!(contents(&store, &[]), contents(&one, &[]));
}

#[test]
fn two_feature_runs_at_once_encode_each_step_once() {
    let dir = tempfile::tempdir().unwrap();
    let (a, _) = two_datasets(dir.path());
    let store = dir.path().join("store").display().to_string();
    ok(&store, &["ingest", "libero", &a]);
    let args = ["features", "--encoder", "builtin", "--commit-every", "64"];
    twice_at_once(&store, &args, &args, FEATURES_PAUSE, &[]);
    let one = reference(dir.path(), &[&a], true);
    assert_eq!(contents(&store, &[]), contents(&one, &[]));
    // The store stays usable: a bank builds from it.
    ok(
        &store,
        &["bank", "build", "b", "--dataset", "synthetic_libero"],
    );
}

/// A store into which `ingest libero` of the two files of dataset `a` (one batch)
/// aborted at fault point `point`; the folder, the store and `a`.
fn killed_at(point: &str) -> (tempfile::TempDir, String, String) {
    let dir = tempfile::tempdir().unwrap();
    let (a, _) = two_datasets(dir.path());
    let store = dir.path().join("store").display().to_string();
    let died = run_env(
        &store,
        &["ingest", "libero", &a],
        &[("RAIDSTORE_FAULT", point)],
    );
    assert!(!died.status.success(), "the fault point must abort");
    (dir, store, a)
}

/// Ingests `a` again and checks the store equals one ingested once, cleanly.
fn next_ingest_completes(dir: &Path, store: &str, a: &str) {
    let said = ok(store, &["ingest", "libero", a]);
    assert!(said.contains("ingested 2 of 2 files"), "{said}");
    assert_eq!(
        contents(store, &[]),
        contents(&reference(dir, &[a], false), &[])
    );
}

#[test]
fn a_batch_killed_before_its_commits_leaves_nothing_and_the_next_ingest_lands_it() {
    let (dir, store, a) = killed_at("ingest.before_commit");
    let staged = sql_json(&store, "SELECT count(*) AS n FROM raw_steps", &[]);
    assert_eq!(staged[0]["n"], 0, "staged sources are not in the store");
    next_ingest_completes(dir.path(), &store, &a);
}

/// The two sources of `a` are one batch: the run dies with the steps of both
/// committed and neither's episodes row.
#[test]
fn a_batch_killed_between_its_commits_is_completed_by_the_next_ingest() {
    let (dir, store, a) = killed_at("ingest.between_commits");
    let visible = sql_json(&store, "SELECT count(*) AS n FROM steps", &[]);
    assert_eq!(visible[0]["n"], 0, "a half-written batch is invisible");
    let raw = "SELECT count(DISTINCT episode_id) AS n FROM raw_steps";
    let landed = sql_json(&store, raw, &[]);
    assert_eq!(landed[0]["n"], 6, "both sources' steps landed");
    let sources = sql_json(&store, "SELECT count(*) AS n FROM sources", &[]);
    assert_eq!(sources[0]["n"], 0);
    next_ingest_completes(dir.path(), &store, &a);
}

mod s3 {
    //! The same races against an S3-compatible server (moto_server on loopback).
    use super::*;

    #[test]
    fn concurrent_ingests_and_features_on_s3_equal_one_process() {
        let moto = Moto::start();
        moto.create_bucket("race");
        let env = moto.env();
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = two_datasets(dir.path());
        let store = "s3://race/store";
        let same = ["ingest", "libero", a.as_str()];
        twice_at_once(store, &same, &same, INGEST_PAUSE, &env);
        twice_at_once(store, &["ingest", "libero", &b], &same, INGEST_PAUSE, &env);
        let feats = ["features", "--encoder", "builtin", "--commit-every", "64"];
        twice_at_once(store, &feats, &feats, FEATURES_PAUSE, &env);
        let one = reference(dir.path(), &[&a, &b], true);
        assert_eq!(contents(store, &env), contents(&one, &[]));
    }
}
