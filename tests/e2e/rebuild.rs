//! End-to-end tests of `raidstore rebuild`: a nightly pass over a folder of
//! demos ingests only new files, featurises only their steps, publishes a new bank
//! only when its inputs changed, moves `nightly` and a dated tag, and a run pinned
//! to a dated tag keeps its bank after later rebuilds. A second pass over the same
//! files changes nothing.

use crate::common::*;
use serde_json::Value;
use std::path::Path;

fn rebuild(store: &str, config: &Path, as_of: &str) -> Value {
    let out = ok(
        store,
        &[
            "rebuild",
            "--config",
            &config.display().to_string(),
            "--as-of",
            as_of,
            "--json",
        ],
    );
    serde_json::from_str(&out).unwrap()
}

fn bank_of(run: &Value) -> String {
    run["bank"]["id"].as_str().unwrap().to_string()
}

fn train_pinned(store: &str, reference: &str) -> Value {
    let out = ok(
        store,
        &["train", "--bank", reference, "--epochs", "1", "--json"],
    );
    serde_json::from_str(&out).unwrap()
}

#[test]
fn nightly_rebuilds_are_incremental_idempotent_and_pinnable() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let staged = dir.path().join("staged");
    small_synth(&staged, 3, 4, 11);
    let incoming = dir.path().join("incoming");
    std::fs::create_dir_all(&incoming).unwrap();
    let file = |t: usize| format!("synthetic_task_{t}_demo.hdf5");
    for t in [0, 1] {
        std::fs::copy(staged.join(file(t)), incoming.join(file(t))).unwrap();
    }
    let config = dir.path().join("pipeline.toml");
    std::fs::write(&config, PIPELINE).unwrap();

    // Night 1: two tasks.
    let r1 = rebuild(&store, &config, "2026-12-14T03:00:00Z");
    assert_eq!(r1["files_seen"], 2);
    assert_eq!(r1["files_ingested"].as_array().unwrap().len(), 2);
    assert_eq!(r1["episodes_added"], 8);
    let steps1 = r1["steps_added"].as_u64().unwrap();
    assert_eq!(r1["features_added"].as_u64().unwrap(), steps1);
    let b1 = &r1["banks"][0];
    assert!(b1["old_id"].is_null());
    assert_eq!(b1["published"], true);
    assert_eq!(
        b1["tags_moved"],
        serde_json::json!(["nightly", "nightly-2026-12-14"])
    );
    let v1 = b1["new_id"].as_str().unwrap().to_string();
    let pinned = train_pinned(&store, "spatial@nightly-2026-12-14");
    assert_eq!(bank_of(&pinned), v1);

    // Night 2: one new file. Only it is read, only its steps are encoded; the
    // files of night 1, unchanged on disk, are not even opened.
    std::fs::copy(staged.join(file(2)), incoming.join(file(2))).unwrap();
    let r2 = rebuild(&store, &config, "2026-12-15T03:00:00Z");
    assert_eq!(r2["files_unchanged"], 2, "the old files were read: {r2}");
    assert_eq!(r2["files_seen"], 3);
    let ingested = r2["files_ingested"].as_array().unwrap();
    assert_eq!(ingested.len(), 1);
    assert!(ingested[0].as_str().unwrap().ends_with(&file(2)));
    assert_eq!(r2["episodes_added"], 4);
    let steps2 = r2["steps_added"].as_u64().unwrap();
    assert_eq!(r2["features_added"].as_u64().unwrap(), steps2);
    let b2 = &r2["banks"][0];
    let v2 = b2["new_id"].as_str().unwrap().to_string();
    assert_eq!(b2["old_id"], v1.as_str());
    assert_ne!(v2, v1, "new inputs, new snapshot");
    assert_eq!(
        b2["tags_moved"],
        serde_json::json!(["nightly", "nightly-2026-12-15"])
    );
    let resolved = ok(&store, &["bank", "resolve", "spatial@nightly"]);
    assert_eq!(resolved.trim(), v2);
    // The old snapshot still loads, and a run pinned to night 1 still gets it.
    ok(&store, &["bank", "verify", &format!("spatial@{v1}")]);
    assert_eq!(
        bank_of(&train_pinned(&store, "spatial@nightly-2026-12-14")),
        v1
    );

    // The same night again: nothing to do, nothing written.
    let tables_before = tables(&store);
    let banks_before = ok(&store, &["bank", "list"]);
    let r3 = rebuild(&store, &config, "2026-12-15T04:00:00Z");
    assert_eq!(r3["files_ingested"].as_array().unwrap().len(), 0);
    assert_eq!(r3["files_unchanged"], 3);
    assert_eq!(r3["features_added"], 0);
    let b3 = &r3["banks"][0];
    assert_eq!(b3["skipped_unchanged"], true, "{b3}");
    assert_eq!(b3["new_id"], v2.as_str());
    assert_eq!(b3["tags_moved"], serde_json::json!([]));
    assert_eq!(tables(&store), tables_before, "no new Delta commits");
    assert_eq!(ok(&store, &["bank", "list"]), banks_before);

    // Every rebuild is a row of `rebuilds`.
    let rows = sql_json(
        &store,
        "SELECT files_ingested, episodes_added, banks_published FROM rebuilds ORDER BY started_at",
        &[],
    );
    let summary: Vec<(i64, i64, i64)> = rows
        .iter()
        .map(|r| {
            (
                r["files_ingested"].as_i64().unwrap(),
                r["episodes_added"].as_i64().unwrap(),
                r["banks_published"].as_i64().unwrap(),
            )
        })
        .collect();
    assert_eq!(summary, [(2, 8, 1), (1, 4, 1), (0, 0, 0)]);
}

/// Writes record `seq` of the rebuild lease's history in `store`: held by `owner`
/// from `at` until `expires_at`.
fn lease_record(store: &str, seq: u64, owner: &str, at: &str, expires_at: &str) {
    let lease = Path::new(store).join("leases/rebuild");
    std::fs::create_dir_all(&lease).unwrap();
    let record = serde_json::json!({
        "seq": seq, "owner": owner, "at": at, "expires_at": expires_at, "released": false,
    });
    std::fs::write(lease.join(format!("{seq:012}.json")), record.to_string()).unwrap();
}

/// The wall clock `minutes` from now, as lease records write it.
fn minutes_from_now(minutes: i64) -> String {
    (chrono::Utc::now() + chrono::Duration::minutes(minutes))
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

#[test]
fn a_second_rebuild_while_one_holds_the_lease_exits_naming_the_holder() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let config = dir.path().join("pipeline.toml");
    std::fs::write(&config, "[lease]\nttl_seconds = 600\n").unwrap();
    // A holder that crashed two minutes ago, with eight minutes left on its lease.
    let (holder, until) = ("nightly-host:4242:deadbeef", minutes_from_now(8));
    lease_record(&store, 1, holder, &minutes_from_now(-2), &until);
    let c = config.display().to_string();
    // Whatever night it is for: `--as-of` does not move the lease's clock.
    for as_of in [
        None,
        Some("2020-01-01T03:00:00Z"),
        Some("2100-01-01T03:00:00Z"),
    ] {
        let mut args = vec!["rebuild", "--config", &c];
        args.extend(as_of.iter().flat_map(|t| ["--as-of", *t]));
        let out = run(&store, &args);
        assert!(!out.status.success(), "as of {as_of:?}");
        let err = stderr(&out);
        assert!(
            err.contains(&format!("held by {holder} until {until}")),
            "{err}"
        );
    }
    assert!(
        !Path::new(&store).join("rebuilds").exists(),
        "nothing written"
    );
    // After its expiry, the lease is taken over and the rebuild runs.
    lease_record(
        &store,
        2,
        holder,
        &minutes_from_now(-12),
        &minutes_from_now(-1),
    );
    let out = ok(&store, &["rebuild", "--config", &c]);
    assert!(out.contains("nothing changed"), "{out}");
}

#[test]
fn a_bad_pipeline_file_is_refused_naming_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let config = dir.path().join("pipeline.toml");
    std::fs::write(
        &config,
        "[[bank]]\nname = \"b\"\ndataset = \"d\"\nval_fraction = 2.0\n",
    )
    .unwrap();
    let out = run(
        &store,
        &["rebuild", "--config", &config.display().to_string()],
    );
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("pipeline.toml") && err.contains("bank[0].val_fraction"),
        "{err}"
    );
    assert!(!Path::new(&store).join("leases").exists(), "no lease taken");
}

#[test]
fn two_rebuilds_at_once_on_s3_end_as_one() {
    let moto = Moto::start();
    moto.create_bucket("rebuilds");
    let dir = tempfile::tempdir().unwrap();
    small_synth(&dir.path().join("incoming"), 2, 3, 5);
    let config = dir.path().join("pipeline.toml");
    std::fs::write(&config, PIPELINE).unwrap();
    let c = config.display().to_string();
    let args = ["rebuild", "--config", c.as_str(), "--json"];
    let (one, two) = ("s3://rebuilds/two-at-once", "s3://rebuilds/one-alone");
    // Two processes racing for the same store: the lease lets exactly one run; the
    // other exits naming it (a cron that fired twice).
    let both: Vec<std::process::Output> = std::thread::scope(|s| {
        let runs: Vec<_> = (0..2).map(|_| s.spawn(|| moto.run(one, &args))).collect();
        runs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let ok_runs = both.iter().filter(|o| o.status.success()).count();
    let refused: Vec<String> = both
        .iter()
        .filter(|o| !o.status.success())
        .map(stderr)
        .collect();
    // Either they overlapped (one refused, naming the holder) or the second
    // started after the first had finished (then it found nothing to do).
    assert!(ok_runs >= 1, "{refused:?}");
    for err in &refused {
        assert!(err.contains("is held by"), "{err}");
    }
    moto.ok(two, &args);
    let state = |store: &str| {
        (
            moto.ok(store, &["tables"]),
            moto.ok(store, &["bank", "resolve", "spatial@nightly"]),
        )
    };
    assert_eq!(state(one), state(two), "two at once end as one alone");
}

#[test]
fn sources_in_a_bucket_are_fetched_only_when_new() {
    let moto = Moto::start();
    moto.create_bucket("demos");
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let staged = dir.path().join("staged");
    small_synth(&staged, 3, 2, 7);
    let file = |t: usize| format!("synthetic_task_{t}_demo.hdf5");
    let upload = |t: usize| {
        moto.upload(
            "demos",
            &format!("incoming/{}", file(t)),
            &staged.join(file(t)),
        )
    };
    upload(0);
    upload(1);
    let notes = dir.path().join("README.txt");
    std::fs::write(&notes, "not a demo").unwrap();
    moto.upload("demos", "incoming/README.txt", &notes);
    let config = dir.path().join("pipeline.toml");
    let pipeline = PIPELINE.replace("incoming/*.hdf5", "s3://demos/incoming");
    std::fs::write(&config, pipeline).unwrap();
    let c = config.display().to_string();
    // The report of a rebuild; one with a failed file exits non-zero after it.
    let rebuild = |as_of: &str, failed: usize| -> Value {
        let out = moto.run(
            &store,
            &["rebuild", "--config", &c, "--as-of", as_of, "--json"],
        );
        assert_eq!(out.status.success(), failed == 0, "{}", stderr(&out));
        if failed > 0 {
            assert!(
                stderr(&out).contains(&format!("{failed} of ")),
                "{}",
                stderr(&out)
            );
        }
        serde_json::from_slice(&out.stdout).unwrap()
    };

    // Night 1: the two demo objects under the prefix; the text file is no demo.
    let r1 = rebuild("2026-12-14T03:00:00Z", 0);
    assert_eq!(r1["files_seen"], 2, "{r1}");
    assert_eq!(
        r1["files_ingested"],
        serde_json::json!([
            "s3://demos/incoming/synthetic_task_0_demo.hdf5",
            "s3://demos/incoming/synthetic_task_1_demo.hdf5"
        ])
    );
    assert_eq!(r1["episodes_added"], 4);
    assert_eq!(r1["banks"][0]["published"], true);
    let uris = sql_json(
        &store,
        "SELECT DISTINCT source_uri FROM episodes ORDER BY 1",
        &[],
    );
    assert_eq!(
        uris[0]["source_uri"], "s3://demos/incoming/synthetic_task_0_demo.hdf5",
        "lineage names the object, not its local copy"
    );

    // Night 2: one new demo and one broken object. The known objects are not
    // fetched; the broken one is reported by its URL and leaves nothing behind.
    upload(2);
    let broken = dir.path().join("broken.hdf5");
    std::fs::write(&broken, b"not an HDF5 file").unwrap();
    moto.upload("demos", "incoming/broken.hdf5", &broken);
    let r2 = rebuild("2026-12-15T03:00:00Z", 1);
    assert_eq!(r2["files_unchanged"], 2, "{r2}");
    assert_eq!(
        r2["files_ingested"],
        serde_json::json!(["s3://demos/incoming/synthetic_task_2_demo.hdf5"])
    );
    let failed = &r2["files_failed"][0];
    assert_eq!(failed[0], "s3://demos/incoming/broken.hdf5", "{r2}");
    assert!(
        failed[1]
            .as_str()
            .unwrap()
            .contains("s3://demos/incoming/broken.hdf5"),
        "the error names the object: {failed}"
    );
    assert_eq!(r2["episodes_added"], 2);
    let v2 = r2["banks"][0]["new_id"].as_str().unwrap().to_string();

    // An object written anew with the same bytes is fetched again (it may have
    // changed) and adds nothing; the broken one is tried again and still fails.
    upload(0);
    let before = tables(&store);
    let r3 = rebuild("2026-12-15T04:00:00Z", 1);
    assert_eq!(r3["files_unchanged"], 2, "{r3}");
    assert_eq!(r3["files_ingested"], serde_json::json!([]));
    assert_eq!(r3["files_failed"].as_array().unwrap().len(), 1);
    assert_eq!(r3["banks"][0]["new_id"], v2.as_str());
    assert_eq!(r3["banks"][0]["tags_moved"], serde_json::json!([]));
    assert_eq!(tables(&store), before, "no new Delta commits");

    // A prefix or key glob that matches no object is an error naming it, as a
    // missing folder is; nothing is read.
    for missing in ["s3://demos/incomng", "s3://demos/incoming/*.h5"] {
        let config = dir.path().join("missing.toml");
        std::fs::write(&config, PIPELINE.replace("incoming/*.hdf5", missing)).unwrap();
        let c = config.display().to_string();
        let out = moto.run(&store, &["rebuild", "--config", &c]);
        assert!(!out.status.success(), "{missing}");
        assert!(stderr(&out).contains(missing), "{}", stderr(&out));
    }
    assert_eq!(tables(&store), before, "no new Delta commits");
}

/// Writes the MCAP log of the LIBERO fixture's `demo_0` (25 steps) with the Python
/// writers; the whole log and its first two thirds, as a crashed recorder leaves it.
fn growing_log(dir: &Path) -> (Vec<u8>, Vec<u8>) {
    let full = dir.join("full.mcap");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/libero_to_mcap.py");
    let status = std::process::Command::new(python())
        .arg(&script)
        .arg(fixture())
        .arg("demo_0")
        .arg(&full)
        .status()
        .unwrap();
    assert!(status.success(), "libero_to_mcap.py failed");
    let bytes = std::fs::read(&full).unwrap();
    let cut = bytes[..bytes.len() * 2 / 3].to_vec();
    (bytes, cut)
}

#[test]
fn a_growing_recording_is_superseded_by_the_finished_log() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let (full, cut) = growing_log(dir.path());
    let logs = dir.path().join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    std::fs::write(
        dir.path().join("mapping.toml"),
        "image_topic = \"/agentview/image\"\naction_topic = \"/action\"\n",
    )
    .unwrap();
    let config = dir.path().join("pipeline.toml");
    std::fs::write(
        &config,
        "[[source]]\nformat = \"mcap\"\npaths = [\"logs\"]\nmapping = \"mapping.toml\"\nsalvage = true\n",
    )
    .unwrap();
    let steps = || sql_json(&store, "SELECT source_sha256, n_steps FROM episodes", &[]);
    // Night 1: the recorder is still writing; the complete part is salvaged.
    std::fs::write(logs.join("robot.mcap"), &cut).unwrap();
    let r1 = rebuild(&store, &config, "2026-12-14T03:00:00Z");
    assert_eq!(r1["episodes_added"], 1, "{r1}");
    let salvaged = steps();
    let some = salvaged[0]["n_steps"].as_i64().unwrap();
    assert!(some > 0 && some < 25, "{salvaged:?}");
    // Night 2: the log is finished. It supersedes the salvaged one, never beside it.
    std::fs::write(logs.join("robot.mcap"), &full).unwrap();
    let r2 = rebuild(&store, &config, "2026-12-15T03:00:00Z");
    let old = salvaged[0]["source_sha256"].as_str().unwrap();
    assert_eq!(r2["sources_superseded"], serde_json::json!([old]), "{r2}");
    let now = steps();
    assert_eq!(now.len(), 1, "{now:?}");
    assert_eq!(now[0]["n_steps"], 25);
    assert_ne!(now[0]["source_sha256"].as_str(), Some(old));
    let n = sql_json(&store, "SELECT count(*) AS n FROM steps", &[]);
    assert_eq!(n[0]["n"], 25);
}
