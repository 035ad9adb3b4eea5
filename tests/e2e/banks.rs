//! End-to-end tests of `raidstore bank`: honest and paper protocols, content ids,
//! tamper detection, crash-safe publishing, tags, gc and bad input.

use crate::common::*;
use raid_bank::{load_ref, Bank, Exclude};
use std::collections::{BTreeMap, HashSet};
use std::path::Path;

const DATASET: &str = "synthetic_libero";

/// A store with a synthetic dataset (`tasks` x `demos`) and built-in features.
fn synth_store(dir: &Path, name: &str, tasks: usize, demos: usize, seed: u64) -> String {
    let store = dir.join(name).display().to_string();
    add_demos(dir, &store, &format!("{name}-src"), tasks, demos, seed);
    store
}

/// Ingests and featurises another synthetic dataset (same dataset name).
fn add_demos(dir: &Path, store: &str, src: &str, tasks: usize, demos: usize, seed: u64) {
    let data = dir.join(src);
    small_synth(&data, tasks, demos, seed);
    let data = data.display().to_string();
    ok(store, &["ingest", "libero", &data]);
    ok(store, &["features"]);
}

fn bank(store: &str, reference: &str) -> Bank {
    let s = raid_store::Store::open(store).unwrap();
    tokio::runtime::Runtime::new()
        .unwrap()
        .block_on(load_ref(&s, reference))
        .unwrap()
}

fn build(store: &str, name: &str, extra: &[&str]) -> String {
    let mut args = vec!["bank", "build", name, "--dataset", DATASET];
    args.extend_from_slice(extra);
    ok(store, &args)
}

/// A build that aborts at the fault point `at` (see `raid_store::fault`).
fn crashing_build(store: &str, name: &str, at: &str, extra: &[&str]) {
    let mut args = vec!["bank", "build", name, "--dataset", DATASET];
    args.extend_from_slice(extra);
    let out = run_env(store, &args, &[("RAIDSTORE_FAULT", at)]);
    assert!(!out.status.success(), "the build did not crash at {at}");
}

fn id_of(store: &str, reference: &str) -> String {
    ok(store, &["bank", "resolve", reference])
        .trim()
        .to_string()
}

/// Every file under the store's banks/ folder with its size.
fn banks_tree(store: &str) -> BTreeMap<String, u64> {
    fn walk(p: &Path, root: &Path, out: &mut BTreeMap<String, u64>) {
        for e in std::fs::read_dir(p).into_iter().flatten().flatten() {
            let path = e.path();
            if path.is_dir() {
                walk(&path, root, out);
            } else {
                let rel = path.strip_prefix(root).unwrap().display().to_string();
                out.insert(rel, e.metadata().unwrap().len());
            }
        }
    }
    let root = Path::new(store).join("banks");
    let mut out = BTreeMap::new();
    walk(&root, &root, &mut out);
    out
}

/// The snapshot's manifest as JSON.
fn manifest_json(store: &str, name: &str, id: &str) -> serde_json::Value {
    let path = Path::new(store).join(format!("banks/{name}/{id}/manifest.json"));
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// The files of the snapshot's payload segments, in order.
fn segment_paths(store: &str, name: &str, id: &str) -> Vec<std::path::PathBuf> {
    let m = manifest_json(store, name, id);
    m["payload"]["segments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let sha = s["sha256"].as_str().unwrap();
            Path::new(store).join(format!("banks/{name}/segments/{sha}.arrow"))
        })
        .collect()
}

/// The file of a one-segment snapshot's payload.
fn payload_path(store: &str, name: &str, id: &str) -> std::path::PathBuf {
    let paths = segment_paths(store, name, id);
    assert_eq!(paths.len(), 1, "{paths:?}");
    paths[0].clone()
}

#[test]
fn honest_bank_serves_only_train_rows_and_never_the_querys_own_episode() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 3, 5, 1);
    let out = build(
        &store,
        "spatial",
        &["--demos-per-task", "5", "--val-fraction", "0.2"],
    );
    assert!(
        out.contains("12 train / 3 val episodes") && out.contains("protocol: honest"),
        "{out}"
    );
    let b = bank(&store, "spatial");
    let m = &b.manifest;
    let val: HashSet<&str> = m.splits.val.iter().map(|e| e.as_str()).collect();
    let train: HashSet<&str> = m.splits.train.iter().map(|e| e.as_str()).collect();
    assert!(val.is_disjoint(&train) && val.len() == 3);
    assert_eq!(m.action_stats.from, "train");
    assert_eq!(m.action_stats.episodes, 12);

    let p = &b.payload;
    let (index, rows, codes) = p.index().unwrap();
    // No validation transition is in the served index.
    assert!(rows
        .iter()
        .all(|r| p.train[*r] && !val.contains(p.episode_id[*r].as_str())));
    assert_eq!(rows.len(), m.counts.train_transitions);
    assert!(
        m.counts.val_transitions > 0
            && p.len() == m.counts.train_transitions + m.counts.val_transitions
    );

    // A training query never retrieves its own episode (every train row, batched).
    let mut queries = Vec::new();
    let mut ex = Vec::new();
    for &r in &rows {
        queries.extend_from_slice(p.key(r));
        ex.push(Exclude {
            episode: codes.code(&p.episode_id[r]),
            task: None,
        });
    }
    let got = index.search(&queries, &ex, 3);
    for (qi, &r) in rows.iter().enumerate() {
        for j in 0..3 {
            assert!(got.valid[qi * 3 + j]);
            let hit = rows[got.rows[qi * 3 + j] as usize];
            assert_ne!(
                p.episode_id[hit], p.episode_id[r],
                "row {r} retrieved its own episode"
            );
        }
    }
    // Without the exclusion it would: its own key scores 1.
    let free = index.search(p.key(rows[0]), &[], 1);
    assert!((free.scores[0] - 1.0).abs() < 1e-5);

    // Validation queries see train rows only; the CLI says what it excluded.
    let v = (0..p.len()).find(|r| !p.train[*r]).unwrap();
    let q = ok(
        &store,
        &[
            "bank",
            "query",
            "spatial",
            "--episode",
            &p.episode_id[v],
            "--step",
            &p.step[v].to_string(),
            "--json",
        ],
    );
    let hits: Vec<serde_json::Value> = serde_json::from_str(&q).unwrap();
    assert_eq!(hits.len(), 3);
    assert!(hits
        .iter()
        .all(|h| h["split"] == "train" && h["episode_id"] != p.episode_id[v].as_str()));

    // Statistics equal `raidstore stats` over exactly the train episodes.
    let filter = format!(
        "episode_id IN ({})",
        m.splits
            .train
            .iter()
            .map(|e| format!("'{e}'"))
            .collect::<Vec<_>>()
            .join(",")
    );
    let stats: serde_json::Value =
        serde_json::from_str(&ok(&store, &["stats", "--episodes", &filter, "--json"])).unwrap();
    for d in 0..7 {
        let want = stats["fields"]["action"][d]["mean"].as_f64().unwrap();
        assert!((m.action_stats.dims[d].mean - want).abs() < 1e-12);
        let norm = p.action_norm[rows[0] * 7 + d] as f64;
        let raw = p.action[rows[0] * 7 + d] as f64;
        assert!((norm - (raw - want) / m.action_stats.dims[d].std_used).abs() < 1e-5);
    }
    // Keys are the L2-normalised concat(f_t, f_next).
    let d = m.payload.feat_dim;
    let cat: Vec<f64> = p.feat_t[..d]
        .iter()
        .chain(&p.feat_next[..d])
        .map(|v| *v as f64)
        .collect();
    let n = cat.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(cat
        .iter()
        .zip(p.key(0))
        .all(|(a, k)| (a / n - *k as f64).abs() < 1e-6));
}

#[test]
fn paper_protocol_reproduces_the_references_leaks_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 4, 2);
    let out = build(&store, "ref", &["--demos", "6", "--protocol", "paper"]);
    assert!(out.contains("PAPER (RAID reference protocol"), "{out}");
    let show = ok(&store, &["bank", "show", "ref"]);
    assert!(show.contains("protocol: PAPER"), "{show}");
    let b = bank(&store, "ref");
    let m = &b.manifest;
    assert_eq!(m.protocol, raid_schemas::Protocol::Paper);
    assert_eq!(m.action_stats.from, "all");
    assert_eq!(m.action_stats.episodes, 6);
    // First K = 3 demos per task in demo order, the last one validation.
    let rows = sql_json(
        &store,
        "SELECT episode_id, task_index, demo_key FROM episodes ORDER BY task_index, demo_key",
        &[],
    );
    let id = |t: i64, d: &str| -> raid_schemas::EpisodeId {
        raid_schemas::EpisodeId::from_stored(
            rows.iter()
                .find(|r| r["task_index"] == t && r["demo_key"] == d)
                .unwrap()["episode_id"]
                .as_str()
                .unwrap(),
        )
    };
    assert_eq!(
        m.splits.train,
        vec![
            id(0, "demo_0"),
            id(0, "demo_1"),
            id(1, "demo_0"),
            id(1, "demo_1")
        ]
    );
    assert_eq!(m.splits.val, vec![id(0, "demo_2"), id(1, "demo_2")]);
    // Validation transitions are served, and a query without exclusion finds itself.
    let p = &b.payload;
    let (index, rows, _) = p.index().unwrap();
    assert_eq!(rows.len(), p.len());
    let v = (0..p.len()).find(|r| !p.train[*r]).unwrap();
    let hit = index.search(p.key(v), &[], 1);
    assert_eq!(rows[hit.rows[0] as usize], v);
    assert!((hit.scores[0] - 1.0).abs() < 1e-5);
    let sql = ok(
        &store,
        &[
            "sql",
            "SELECT protocol FROM banks WHERE name = 'ref'",
            "--format",
            "csv",
        ],
    );
    assert!(sql.contains("paper"), "{sql}");
}

#[test]
fn same_inputs_give_the_same_id_and_bytes_and_a_new_demo_a_new_id() {
    let dir = tempfile::tempdir().unwrap();
    let a = synth_store(dir.path(), "a", 2, 3, 4);
    let b = synth_store(dir.path(), "b", 2, 3, 4);
    build(&a, "nightly", &[]);
    build(&b, "nightly", &[]);
    let id = id_of(&a, "nightly");
    assert_eq!(id, id_of(&b, "nightly"));
    assert_eq!(
        std::fs::read(payload_path(&a, "nightly", &id)).unwrap(),
        std::fs::read(payload_path(&b, "nightly", &id)).unwrap()
    );

    // Rebuilding writes nothing.
    let before = banks_tree(&a);
    let again = build(&a, "nightly", &[]);
    assert!(
        again.contains("already published, nothing written")
            && again.contains("latest already there"),
        "{again}"
    );
    assert_eq!(banks_tree(&a), before);

    // New demos: a new id; the old one still loads and verifies.
    add_demos(dir.path(), &a, "more", 2, 1, 9);
    let out = build(&a, "nightly", &[]);
    assert!(out.contains("new snapshot"), "{out}");
    let new = id_of(&a, "nightly");
    assert_ne!(new, id);
    // It shares the old snapshot's segment and writes one of the new episodes only.
    let segments = segment_paths(&a, "nightly", &new);
    assert_eq!(segments.len(), 2, "{out}");
    assert_eq!(segments[0], payload_path(&a, "nightly", &id));
    let seg = &manifest_json(&a, "nightly", &new)["payload"]["segments"][1];
    assert_eq!(seg["episodes"].as_object().unwrap().len(), 2, "{seg}");
    // What it loads is what a build from nothing loads (one segment of everything):
    // the same rows, splits, keys and normalised actions, byte for byte when exported.
    build(&a, "fresh", &[]);
    let fresh = id_of(&a, "fresh");
    assert_eq!(segment_paths(&a, "fresh", &fresh).len(), 1);
    let (grown, whole) = (bank(&a, "nightly"), bank(&a, "fresh"));
    assert_eq!(grown.payload, whole.payload);
    assert_eq!(grown.manifest.splits, whole.manifest.splits);
    assert_eq!(grown.manifest.counts, whole.manifest.counts);
    let export = |r: &str| {
        let f = dir.path().join(format!("{r}.arrow"));
        ok(&a, &["bank", "export", r, "--out", f.to_str().unwrap()]);
        std::fs::read(f).unwrap()
    };
    assert_eq!(export("nightly"), export("fresh"));
    let v = ok(&a, &["bank", "verify", &format!("nightly@{}", &id[..10])]);
    assert!(v.contains(": ok"), "{v}");
    let diff = ok(&a, &["bank", "diff", &format!("nightly@{id}"), "nightly"]);
    assert!(
        diff.contains("episodes added: 2") && diff.contains("episodes removed: 0"),
        "{diff}"
    );
    let list = ok(&a, &["bank", "list", "nightly"]);
    assert_eq!(list.lines().count(), 3, "{list}");
    let n = sql_json(
        &a,
        "SELECT count(*) AS n FROM banks WHERE name = 'nightly'",
        &[],
    );
    assert_eq!(n[0]["n"], 2);
    // The manifest records the table versions it read.
    let m = bank(&a, "nightly").manifest;
    assert!(m.lineage.tables.get("features").unwrap().is_some());
}

#[test]
fn tampered_or_truncated_snapshots_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 3, 5);
    build(&store, "b", &[]);
    let id = id_of(&store, "b");
    let path = payload_path(&store, "b", &id);
    let good = std::fs::read(&path).unwrap();

    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 1;
    std::fs::write(&path, &flipped).unwrap();
    for args in [
        vec!["bank", "verify", "b"],
        vec!["bank", "query", "b", "--episode", "x", "--step", "0"],
    ] {
        let out = run(&store, &args);
        assert!(!out.status.success());
        assert!(
            stderr(&out).contains("the payload was changed after publishing"),
            "{}",
            stderr(&out)
        );
    }
    std::fs::write(&path, &good[..good.len() - 100]).unwrap();
    let out = run(&store, &["bank", "verify", "b"]);
    assert!(stderr(&out).contains("(truncated?)"), "{}", stderr(&out));
    std::fs::write(&path, &good).unwrap();
    ok(&store, &["bank", "verify", "b"]);

    // Editing the manifest (here: the seed it claims) is caught too.
    let mpath = Path::new(&store).join(format!("banks/b/{id}/manifest.json"));
    let text = std::fs::read_to_string(&mpath).unwrap();
    std::fs::write(&mpath, text.replacen("\"seed\": 0", "\"seed\": 1", 1)).unwrap();
    let out = run(&store, &["bank", "verify", "b"]);
    assert!(
        stderr(&out).contains("does not hash to its id"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_crash_while_publishing_leaves_the_old_state_or_the_new() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 3, 6);
    build(&store, "b", &[]);
    let v1 = id_of(&store, "b");
    add_demos(dir.path(), &store, "more", 2, 1, 7);

    // Crash after the payload: nothing visible changed.
    crashing_build(&store, "b", "bank.after_payload", &[]);
    assert_eq!(id_of(&store, "b"), v1);
    assert_eq!(ok(&store, &["bank", "list"]).lines().count(), 2);
    let gc = ok(&store, &["bank", "gc", "--dry-run", "--orphan-age", "0"]);
    assert!(
        gc.contains("would remove 0 snapshot(s), 0 leftover(s) and 1 segment(s)"),
        "{gc}"
    );
    // The rebuild completes it.
    build(&store, "b", &[]);
    let v2 = id_of(&store, "b");
    assert_ne!(v2, v1);

    // Crash after the manifest, before the tag: `b` still means v2; the snapshot
    // exists by id only, and a rebuild moves the tag without writing it again.
    add_demos(dir.path(), &store, "more2", 2, 1, 8);
    crashing_build(&store, "b", "bank.after_manifest", &[]);
    assert_eq!(id_of(&store, "b"), v2);
    let before = banks_tree(&store);
    let out = build(&store, "b", &[]);
    assert!(
        out.contains("already published") && out.contains("latest moved to it"),
        "{out}"
    );
    let v3 = id_of(&store, "b");
    let after = banks_tree(&store);
    let added: Vec<&String> = after.keys().filter(|k| !before.contains_key(*k)).collect();
    assert_eq!(added, vec!["b/tags/latest/000000000003.json"]);

    // gc keeps everything a tag ever pointed at or a run names, removes the rest:
    // three untagged snapshots of `other` (crashed before their tag), one named by a
    // run. The first two select the same episodes, so they list the same segment,
    // which stays; the third's segment (task 0 only) goes with it.
    let mut untagged = Vec::new();
    for extra in [["--seed", "1"], ["--seed", "2"], ["--tasks", "0"]] {
        crashing_build(&store, "other", "bank.after_manifest", &extra);
        let list = ok(&store, &["bank", "list", "other"]);
        let ids: Vec<String> = list
            .lines()
            .skip(1)
            .map(|l| l.split_whitespace().nth(1).unwrap().to_string())
            .collect();
        untagged.push(ids.into_iter().find(|i| !untagged.contains(i)).unwrap());
    }
    let named = id_of(&store, &format!("other@{}", untagged[0]));
    std::fs::create_dir_all(Path::new(&store).join("runs/r1")).unwrap();
    std::fs::write(
        Path::new(&store).join("runs/r1/manifest.json"),
        format!("{{\"bank\": {{\"id\": \"{named}\"}}}}"),
    )
    .unwrap();
    let full: Vec<String> = untagged
        .iter()
        .map(|i| id_of(&store, &format!("other@{i}")))
        .collect();
    assert_eq!(
        segment_paths(&store, "other", &full[0]),
        segment_paths(&store, "other", &full[1])
    );
    let gone = payload_path(&store, "other", &full[2]);
    let gc = ok(&store, &["bank", "gc", "--orphan-age", "0"]);
    assert!(
        gc.contains(&format!("removed other@{}", untagged[1]))
            && gc.contains(&format!("removed other@{}", untagged[2]))
            && gc.contains("removed 2 snapshot(s), 0 leftover(s) and 1 segment(s)"),
        "{gc}"
    );
    assert!(!gone.exists());
    ok(&store, &["bank", "verify", &format!("other@{named}")]);
    for id in [&v1, &v2, &v3] {
        ok(&store, &["bank", "verify", &format!("b@{id}")]);
    }
}

#[test]
fn concurrent_tag_moves_are_all_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 3, 11);
    build(&store, "b", &["--seed", "1"]);
    let a = id_of(&store, "b");
    build(&store, "b", &["--seed", "2"]);
    let b = id_of(&store, "b");
    assert_ne!(a, b);
    let bin = env!("CARGO_BIN_EXE_raidstore");
    // Run them truly concurrently.
    let procs: Vec<_> = (0..8)
        .map(|i| {
            let target = format!("b@{}", if i % 2 == 0 { &a } else { &b });
            std::process::Command::new(bin)
                .args(["--store", &store, "bank", "tag", &target, "race"])
                .stdout(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let moved = procs
        .into_iter()
        .map(|p| p.wait_with_output().unwrap())
        .inspect(|o| assert!(o.status.success()))
        .filter(|o| String::from_utf8_lossy(&o.stdout).contains("now points at"))
        .count();
    let records: Vec<String> = std::fs::read_dir(Path::new(&store).join("banks/b/tags/race"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        records.len(),
        moved,
        "every move that said so has its record"
    );
    let mut seqs: Vec<u64> = records
        .iter()
        .map(|r| r.trim_end_matches(".json").parse().unwrap())
        .collect();
    seqs.sort();
    assert_eq!(seqs, (1..=moved as u64).collect::<Vec<_>>());
}

#[test]
fn bad_selections_and_references_are_refused_and_publish_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 3, 12);
    build(&store, "b", &[]);
    let before = banks_tree(&store);
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/onnx/tiny_convnet.toml")
        .display()
        .to_string();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["bank", "build", "x", "--dataset", "nope"],
            "no episodes with a task index in dataset `nope` (datasets: synthetic_libero)",
        ),
        (
            vec![
                "bank",
                "build",
                "x",
                "--dataset",
                DATASET,
                "--encoder",
                &tiny,
            ],
            "has no features in this store",
        ),
        (
            vec![
                "bank",
                "build",
                "x",
                "--dataset",
                DATASET,
                "--demos-per-task",
                "1",
            ],
            "too few for a validation split",
        ),
        (
            vec![
                "bank",
                "build",
                "x",
                "--dataset",
                DATASET,
                "--demos-per-task",
                "9",
            ],
            "task 0 has 3 episode(s), 9 requested",
        ),
        (
            vec!["bank", "build", "x", "--dataset", DATASET, "--tasks", "5"],
            "task 5 has no episodes",
        ),
        (
            vec!["bank", "build", "bad/name", "--dataset", DATASET],
            "bank name `bad/name`",
        ),
        (vec!["bank", "resolve", "nope"], "no bank `nope` (banks: b)"),
        (
            vec!["bank", "resolve", "b@zz"],
            "no tag or snapshot id `zz` in bank `b`",
        ),
        (
            vec!["bank", "show", "b@"],
            "expected NAME, NAME@TAG or NAME@ID",
        ),
    ];
    for (args, expect) in cases {
        let out = run(&store, &args);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(stderr(&out).contains(expect), "{args:?}: {}", stderr(&out));
        assert_eq!(banks_tree(&store), before, "{args:?} changed the store");
    }
}

#[test]
fn an_id_or_id_prefix_always_resolves_to_its_snapshot_never_to_a_tag() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 3, 11);
    build(&store, "b", &[]);
    let x = id_of(&store, "b");
    add_demos(dir.path(), &store, "more", 2, 1, 12);
    build(&store, "b", &[]);
    let y = id_of(&store, "b");
    assert_ne!(x, y);
    // Tag names that read as ids are refused, whole or as a prefix.
    for name in [x.as_str(), &x[..4], "cc6b", "DEADBEEF"] {
        let out = run(&store, &["bank", "tag", &format!("b@{y}"), name]);
        assert!(!out.status.success(), "tag `{name}` accepted");
        assert!(
            stderr(&out).contains("looks like a snapshot id"),
            "{}",
            stderr(&out)
        );
    }
    ok(&store, &["bank", "tag", &format!("b@{y}"), "prod"]);
    // A tag written by an earlier version under an id-like name does not shadow the id.
    let legacy = Path::new(&store).join(format!("banks/b/tags/{}/000000000001.json", &x[..8]));
    std::fs::create_dir_all(legacy.parent().unwrap()).unwrap();
    let record =
        serde_json::json!({"seq": 1, "bank_id": y, "at": "2026-01-01T00:00:00Z", "by": "bank tag"});
    std::fs::write(&legacy, record.to_string()).unwrap();
    assert_eq!(id_of(&store, &format!("b@{}", &x[..8])), x);
    assert_eq!(id_of(&store, &format!("b@{x}")), x);
    assert_eq!(id_of(&store, "b@prod"), y);
}

#[test]
fn a_renamed_snapshot_folder_is_named_in_full_and_listed_once() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 3, 13);
    build(&store, "b", &[]);
    let id = id_of(&store, "b");
    let from = Path::new(&store).join(format!("banks/b/{id}"));
    let other = format!("{}{}", &id[..12], "0".repeat(52));
    let to = Path::new(&store).join(format!("banks/b/{other}"));
    let copy = |a: &Path, b: &Path| {
        std::fs::create_dir_all(b).unwrap();
        for e in std::fs::read_dir(a).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), b.join(e.file_name())).unwrap();
        }
    };
    copy(&from, &to);
    let out = run(&store, &["bank", "verify", &format!("b@{other}")]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains(&other) && err.contains(&id),
        "both ids in full:\n{err}"
    );
    let list = ok(&store, &["bank", "list", "b"]);
    assert_eq!(list.matches(&id[..12]).count(), 1, "{list}");
}

/// The manifests under `banks/<name>/`.
fn manifest_count(store: &str, name: &str) -> usize {
    banks_tree(store)
        .keys()
        .filter(|k| k.starts_with(&format!("{name}/")) && k.ends_with("/manifest.json"))
        .count()
}

#[test]
fn gc_beside_a_build_never_removes_the_snapshot_being_published() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 3, 9);
    build(&store, "b", &[]);
    add_demos(dir.path(), &store, "more", 2, 1, 10);
    // The build pauses between writing its manifest and moving its tag; gc runs then.
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_raidstore"))
        .args([
            "--store",
            &store,
            "bank",
            "build",
            "b",
            "--dataset",
            DATASET,
        ])
        .env_remove("RAIDSTORE_STORE")
        .env("RAIDSTORE_FAULT_PAUSE", "bank.after_manifest:5000")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while manifest_count(&store, "b") < 2 {
        assert!(std::time::Instant::now() < deadline, "no second manifest");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let gc = ok(&store, &["bank", "gc"]);
    assert!(gc.contains("removed 0 snapshot(s)"), "{gc}");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    ok(&store, &["bank", "verify", "b"]);
    // Once it is older than --orphan-age and tagged, gc keeps it for its tag.
    let gc = ok(&store, &["bank", "gc", "--orphan-age", "0"]);
    assert!(gc.contains("removed 0 snapshot(s)"), "{gc}");
    ok(&store, &["bank", "verify", "b"]);
    let out = run(&store, &["bank", "gc", "--orphan-age", "99999999999999999"]);
    assert!(stderr(&out).contains("--orphan-age"), "{}", stderr(&out));
}

#[test]
fn a_build_refuses_to_reuse_a_tampered_segment() {
    let dir = tempfile::tempdir().unwrap();
    let store = synth_store(dir.path(), "s", 2, 3, 11);
    build(&store, "b", &[]);
    let id = id_of(&store, "b");
    let path = payload_path(&store, "b", &id);
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    std::fs::write(&path, &bytes).unwrap();
    let before = banks_tree(&store);
    // Another split of the same episodes would reuse the segment whole.
    let out = run(
        &store,
        &["bank", "build", "b", "--dataset", DATASET, "--seed", "1"],
    );
    assert!(
        !out.status.success(),
        "the build published on a tampered segment"
    );
    let err = stderr(&out);
    let file = path.file_name().unwrap().to_string_lossy().to_string();
    assert!(
        err.contains(&file) && err.contains("refusing to build on segment"),
        "{err}"
    );
    assert_eq!(
        banks_tree(&store),
        before,
        "the failed build wrote something"
    );
    assert_eq!(id_of(&store, "b"), id);
    // Removing the bad file lets the next build rewrite it from the tables.
    std::fs::remove_file(&path).unwrap();
    build(&store, "b", &["--seed", "1"]);
    ok(&store, &["bank", "verify", "b"]);
    ok(&store, &["bank", "verify", &format!("b@{id}")]);
}
