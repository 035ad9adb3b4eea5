//! End-to-end: sharded batch jobs, as a Kubernetes Indexed Job runs them. N
//! `features --shard I/N` (or `--shards N` with `JOB_COMPLETION_INDEX`) processes
//! at once on one S3 store leave exactly the tables one process leaves, each shard
//! encoding only its own episodes; `ingest --shard` splits sources the same way;
//! a shard that died is rerun alone.

use crate::common::*;
use crate::concurrent_writers::{
    at_once, contents, reference, two_datasets, Run, FEATURES_PAUSE, INGEST_PAUSE,
};

/// The `features` arguments of shard `i` of `n` (named by flag, or by the
/// completion index when `indexed`), committing often so commits interleave.
fn features_shard(i: usize, n: usize, indexed: bool) -> Run {
    let mut args: Vec<String> = [
        "features",
        "--encoder",
        "builtin",
        "--batch",
        "8",
        "--commit-every",
        "16",
    ]
    .map(String::from)
    .to_vec();
    if indexed {
        args.extend(["--shards".to_string(), n.to_string()]);
        Run {
            args,
            env: vec![("JOB_COMPLETION_INDEX", i.to_string())],
        }
    } else {
        args.extend(["--shard".to_string(), format!("{i}/{n}")]);
        Run {
            args,
            env: Vec::new(),
        }
    }
}

/// The number of steps a `features` summary says it encoded, and found present.
fn encoded_and_already(summary: &str) -> (u64, u64) {
    let number_before = |word: &str| -> u64 {
        let at = summary
            .find(word)
            .unwrap_or_else(|| panic!("no `{word}` in {summary}"));
        summary[..at]
            .split_whitespace()
            .last()
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no count before `{word}` in {summary}"))
    };
    (
        number_before(" steps encoded"),
        number_before(" already present"),
    )
}

#[test]
fn two_and_three_feature_shards_at_once_on_s3_equal_one_process() {
    let moto = Moto::start();
    moto.create_bucket("shards");
    let env = moto.env();
    let pairs: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = two_datasets(dir.path());
    let one = reference(dir.path(), &[&a, &b], true);
    let steps = sql_json(&one, "SELECT count(*) AS n FROM raw_steps", &[])[0]["n"]
        .as_u64()
        .unwrap();
    for n in [2, 3] {
        let store = format!("s3://shards/n{n}");
        // The sources, sharded too, at once: by sha256, each file to one shard.
        let ingests: Vec<Run> = (0..n)
            .map(|i| Run {
                args: ["ingest", "libero", &a, &b, "--shard", &format!("{i}/{n}")]
                    .map(String::from)
                    .to_vec(),
                env: Vec::new(),
            })
            .collect();
        let said = at_once(&store, &ingests, INGEST_PAUSE, &env);
        let said: String = said
            .iter()
            .map(|o| String::from_utf8_lossy(&o.stdout).to_string())
            .collect();
        assert!(
            !said.contains("already ingested"),
            "shards overlapped:\n{said}"
        );

        let runs: Vec<Run> = (0..n).map(|i| features_shard(i, n, n == 3)).collect();
        let outs = at_once(&store, &runs, FEATURES_PAUSE, &env);
        let counts: Vec<(u64, u64)> = outs
            .iter()
            .map(|o| encoded_and_already(&String::from_utf8_lossy(&o.stdout)))
            .collect();
        // Disjoint: no shard found (or dropped) a step another encoded, and
        // together they encoded every step.
        assert!(
            counts.iter().all(|&(_, already)| already == 0),
            "{counts:?}"
        );
        assert_eq!(counts.iter().map(|c| c.0).sum::<u64>(), steps, "{counts:?}");
        assert!(counts.iter().filter(|c| c.0 > 0).count() >= 2, "{counts:?}");
        assert_eq!(contents(&store, &env), contents(&one, &[]), "{n} shards");
        // Every shard done, the whole job has nothing left.
        let whole = run_env(&store, &["features", "--encoder", "builtin"], &pairs);
        assert!(whole.status.success(), "{}", stderr(&whole));
        let (encoded, already) = encoded_and_already(&String::from_utf8_lossy(&whole.stdout));
        assert_eq!((encoded, already), (0, steps));
    }
}

#[test]
fn a_shard_that_died_is_rerun_alone_and_the_store_equals_one_process() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = two_datasets(dir.path());
    let store = dir.path().join("store").display().to_string();
    ok(&store, &["ingest", "libero", &a, &b]);
    let args = |i| features_shard(i, 2, false).args;
    let (first, second) = (args(0), args(1));
    let first: Vec<&str> = first.iter().map(String::as_str).collect();
    let second: Vec<&str> = second.iter().map(String::as_str).collect();
    ok(&store, &first);
    let died = run_env(
        &store,
        &second,
        &[("RAIDSTORE_FAULT_ABORT_AFTER_COMMITS", "1")],
    );
    assert!(!died.status.success(), "the fault point must abort");
    let rerun = ok(&store, &second);
    let (encoded, already) = encoded_and_already(&rerun);
    assert!(encoded > 0 && already > 0, "{rerun}");
    let one = reference(dir.path(), &[&a, &b], true);
    assert_eq!(contents(&store, &[]), contents(&one, &[]));
}

#[test]
fn shards_need_an_index_and_refuse_one_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let out = run(&store, &["features", "--shards", "4"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("JOB_COMPLETION_INDEX"),
        "{}",
        stderr(&out)
    );
    let out = run_env(
        &store,
        &["features", "--shards", "4"],
        &[("JOB_COMPLETION_INDEX", "4")],
    );
    assert!(
        stderr(&out).contains("shard 4/4 does not exist"),
        "{}",
        stderr(&out)
    );
    let out = run(&store, &["ingest", "libero", "x.hdf5", "--shard", "1of2"]);
    assert!(stderr(&out).contains("expected I/N"), "{}", stderr(&out));
}
