//! End-to-end: LeRobot datasets written by lerobot 0.4.4's own writer
//! (`LeRobotDataset.create` + `add_frame` + `save_episode`), in image and video
//! modes, ingest through `raidstore ingest lerobot` with the guarantees of the other
//! formats: once per dataset, all or nothing, errors that name what is wrong.

use crate::common::*;
use std::path::{Path, PathBuf};

/// A dataset of `episodes` x `frames` written by lerobot's own writer at `dir/name`.
pub fn written(dir: &Path, name: &str, mode: &str, episodes: usize, frames: usize) -> PathBuf {
    let root = dir.join(name);
    let (e, f) = (episodes.to_string(), frames.to_string());
    let r = root.display().to_string();
    lerobot_script("lerobot_write.py", &[&r, mode, &e, &f, "64"]);
    root
}

#[test]
fn datasets_lerobot_wrote_ingest_once_with_their_tasks_frames_and_state() {
    let tmp = tempfile::tempdir().unwrap();
    let image = written(tmp.path(), "image_ds", "image", 2, 8);
    let video = written(tmp.path(), "video_ds", "video", 3, 6);
    let store = tmp.path().join("store").display().to_string();
    let (i, v) = (image.display().to_string(), video.display().to_string());
    let out = ok(&store, &["ingest", "lerobot", &i, &v]);
    assert!(
        out.contains("5 episodes") || out.contains("episodes: 5"),
        "{out}"
    );
    let rows = sql_json(
        &store,
        "SELECT dataset, source_format, count(*) AS episodes, sum(n_steps) AS steps, \
                min(fps) AS fps, min(image_convention) AS convention, \
                count(DISTINCT language) AS languages, count(DISTINCT task_index) AS tasks \
         FROM episodes GROUP BY dataset, source_format ORDER BY dataset",
        &[],
    );
    let summary: Vec<(String, i64, i64)> = rows
        .iter()
        .map(|r| {
            assert_eq!(r["source_format"], "lerobot");
            assert_eq!(r["fps"], 20.0);
            assert_eq!(r["convention"], "upright");
            assert_eq!(
                (r["languages"].as_i64(), r["tasks"].as_i64()),
                (Some(2), Some(2))
            );
            let n = |k: &str| r[k].as_i64().unwrap();
            (
                r["dataset"].as_str().unwrap().to_string(),
                n("episodes"),
                n("steps"),
            )
        })
        .collect();
    assert_eq!(
        summary,
        [
            ("image_ds".to_string(), 2, 16),
            ("video_ds".to_string(), 3, 18)
        ]
    );
    let steps = sql_json(
        &store,
        "SELECT count(*) AS n, count(eye_in_hand_rgb) AS wrist, min(image_height) AS h, \
                min(array_length(ee_pos)) AS pos, min(array_length(gripper_states)) AS grip \
         FROM steps",
        &[],
    );
    assert_eq!(steps[0]["n"], 34);
    assert_eq!(steps[0]["wrist"], 34);
    assert_eq!(
        (
            steps[0]["h"].as_i64(),
            steps[0]["pos"].as_i64(),
            steps[0]["grip"].as_i64()
        ),
        (Some(64), Some(3), Some(2))
    );
    let before = tables(&store);
    let again = ok(&store, &["ingest", "lerobot", &v]);
    assert!(again.contains("already ingested"), "{again}");
    assert_eq!(tables(&store), before);
}

#[test]
fn a_mapping_file_picks_the_features_and_a_bad_one_leaves_the_store_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let data = written(tmp.path(), "ds", "image", 2, 5);
    let store = tmp.path().join("store").display().to_string();
    let d = data.display().to_string();
    ok(&store, &["tables"]);
    let before = tables(&store);
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "agentview = \"observation.images.front\"\n").unwrap();
    let out = run(
        &store,
        &["ingest", "lerobot", &d, "--mapping", bad.to_str().unwrap()],
    );
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("meta/info.json") && err.contains("observation.images.front"),
        "{err}"
    );
    assert_eq!(
        tables(&store),
        before,
        "a refused dataset changed the store"
    );
    let out = run(&store, &["ingest", "lerobot", &d, "--image-topic", "/cam"]);
    assert!(
        stderr(&out).contains("--image-topic: the lerobot format takes a feature mapping file"),
        "{}",
        stderr(&out)
    );
    // The wrist camera as the only camera (`""`: no feature), 7 joints from the state.
    let mapping = tmp.path().join("wrist_only.toml");
    std::fs::write(
        &mapping,
        "agentview = \"observation.images.wrist_image\"\neye_in_hand = \"\"\n\
         state_slices = { joint_states = [0, 7] }\nimage_convention = \"opengl\"\n",
    )
    .unwrap();
    let m = mapping.display().to_string();
    ok(
        &store,
        &[
            "ingest",
            "lerobot",
            &d,
            "--mapping",
            &m,
            "--dataset",
            "wrist",
        ],
    );
    let rows = sql_json(
        &store,
        "SELECT min(e.image_convention) AS convention, count(s.joint_states) AS joints, \
                count(s.ee_pos) AS pos, count(s.eye_in_hand_rgb) AS wrist, \
                min(array_length(s.joint_states)) AS width \
         FROM steps s JOIN episodes e USING (episode_id) WHERE e.dataset = 'wrist'",
        &[],
    );
    assert_eq!(rows[0]["convention"], "opengl");
    let n = |k: &str| rows[0][k].as_i64();
    assert_eq!(
        (n("joints"), n("pos"), n("wrist"), n("width")),
        (Some(10), Some(0), Some(0), Some(7))
    );
}

/// Uploads every file of fixture dataset `name` under `prefix/` in `bucket`.
fn upload_dataset(moto: &Moto, bucket: &str, prefix: &str, name: &str) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/lerobot")
        .join(name);
    let mut pending = vec![root.clone()];
    while let Some(dir) = pending.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                pending.push(p);
            } else {
                let rel = p.strip_prefix(&root).unwrap().display().to_string();
                moto.upload(bucket, &format!("{prefix}/{rel}"), &p);
            }
        }
    }
}

#[test]
fn datasets_in_a_bucket_rebuild_once_each_and_are_known_unread_after() {
    let moto = Moto::start();
    moto.create_bucket("hub");
    upload_dataset(&moto, "hub", "lerobot/spatial_video", "v3_video");
    upload_dataset(&moto, "hub", "lerobot/spatial_image", "v3_image");
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let config = dir.path().join("pipeline.toml");
    std::fs::write(
        &config,
        "[[source]]\nformat = \"lerobot\"\npaths = [\"s3://hub/lerobot\"]\n\n\
         [[encoder]]\nencoder = \"builtin\"\n",
    )
    .unwrap();
    let c = config.display().to_string();
    let rebuild = |as_of: &str| -> serde_json::Value {
        let out = moto.run(
            &store,
            &["rebuild", "--config", &c, "--as-of", as_of, "--json"],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let r1 = rebuild("2026-12-20T03:00:00Z");
    assert_eq!(
        r1["files_ingested"],
        serde_json::json!([
            "s3://hub/lerobot/spatial_image/",
            "s3://hub/lerobot/spatial_video/"
        ]),
        "{r1}"
    );
    let rows = sql_json(
        &store,
        "SELECT dataset, source_uri, count(*) AS n FROM episodes GROUP BY 1, 2 ORDER BY 1",
        &[],
    );
    let got: Vec<(String, String, i64)> = rows
        .iter()
        .map(|r| {
            (
                r["dataset"].as_str().unwrap().into(),
                r["source_uri"].as_str().unwrap().into(),
                r["n"].as_i64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        got,
        [
            (
                "spatial_image".into(),
                "s3://hub/lerobot/spatial_image/".into(),
                3
            ),
            (
                "spatial_video".into(),
                "s3://hub/lerobot/spatial_video/".into(),
                3
            ),
        ]
    );
    let r2 = rebuild("2026-12-21T03:00:00Z");
    assert_eq!(r2["files_unchanged"], 2, "{r2}");
    assert_eq!(r2["files_ingested"], serde_json::json!([]), "{r2}");
    upload_dataset(&moto, "hub", "lerobot/spatial_v21", "v21_video");
    let r3 = rebuild("2026-12-22T03:00:00Z");
    assert_eq!(
        r3["files_ingested"],
        serde_json::json!(["s3://hub/lerobot/spatial_v21/"]),
        "{r3}"
    );
    assert_eq!(r3["files_unchanged"], 2, "{r3}");
}

#[test]
fn shards_ingest_disjoint_datasets_and_together_all_of_them() {
    let tmp = tempfile::tempdir().unwrap();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/lerobot");
    let all = fixtures.display().to_string();
    let store = |name: &str| tmp.path().join(name).display().to_string();
    let sources = |s: &str| -> Vec<String> {
        let rows = sql_json(
            s,
            "SELECT DISTINCT source_uri FROM episodes ORDER BY 1",
            &[],
        );
        rows.iter()
            .map(|r| r["source_uri"].as_str().unwrap().to_string())
            .collect()
    };
    let whole = store("whole");
    ok(&whole, &["ingest", "lerobot", &all]);
    let mut together = Vec::new();
    for i in 0..2 {
        let part = store(&format!("shard{i}"));
        ok(
            &part,
            &["ingest", "lerobot", &all, "--shard", &format!("{i}/2")],
        );
        together.extend(sources(&part));
    }
    together.sort();
    assert_eq!(sources(&whole).len(), 3, "the folder holds three datasets");
    assert_eq!(
        together,
        sources(&whole),
        "the shards overlap or miss a dataset"
    );
}
