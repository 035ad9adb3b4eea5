//! End-to-end: `raidstore export lerobot` writes datasets that lerobot 0.4.4's own
//! `LeRobotDataset(repo_id, root=DIR, video_backend="pyav")` loads offline, and that
//! `ingest lerobot` brings back: the same actions and states exactly, the same
//! frames exactly as PNG and within 35 dB PSNR as video, on real LIBERO frames.

use crate::common::*;
use serde_json::Value;
use std::path::Path;

/// What `tests/data/lerobot_compare.py A B` says of two datasets.
fn compare(a: &Path, b: &Path) -> Value {
    let (a, b) = (a.display().to_string(), b.display().to_string());
    let out = lerobot_script("lerobot_compare.py", &[&a, &b]);
    serde_json::from_str(out.lines().last().unwrap()).unwrap()
}

/// Every step of the store's episodes in demo order: action, the 8-d state as the
/// export writes it (ee_pos, ee_ori, gripper_states), and the sha256 of both frames.
fn steps(store: &str, dataset: &str) -> Vec<Value> {
    sql_json(
        store,
        &format!(
            "SELECT s.action, array_concat(s.ee_pos, s.ee_ori, s.gripper_states) AS state, \
                    encode(sha256(s.agentview_rgb), 'hex') AS agentview, \
                    encode(sha256(s.eye_in_hand_rgb), 'hex') AS wrist, e.image_convention \
             FROM steps s JOIN episodes e USING (episode_id) WHERE e.dataset = '{dataset}' \
             ORDER BY e.demo_key, s.step"
        ),
        &[],
    )
}

/// `v`'s numbers as f32 (the export's dtype).
fn f32s(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

#[test]
fn real_libero_frames_export_lerobot_loads_and_import_brings_back() {
    let tmp = tempfile::tempdir().unwrap();
    let store = tmp.path().join("store").display().to_string();
    ok(
        &store,
        &["ingest", "libero", &fixture().display().to_string()],
    );
    let png = tmp.path().join("png");
    let av1 = tmp.path().join("av1");
    let crf30 = tmp.path().join("av1_crf30");
    let exports = [
        (&png, "none", "20"),
        (&av1, "av1", "20"),
        (&crf30, "av1", "30"),
    ];
    for (out, video, crf) in exports {
        let o = out.display().to_string();
        let said = ok(
            &store,
            &[
                "export",
                "lerobot",
                "--dataset",
                "libero_spatial",
                "--out",
                &o,
                "--video",
                video,
                "--crf",
                crf,
            ],
        );
        assert!(
            said.contains("exported 2 episode(s), 50 frame(s)"),
            "{said}"
        );
    }
    // lerobot loads all three. At the default rate factor (20) every frame of the
    // video keeps 35 dB; at lerobot's own (30), not every frame does.
    let same = compare(&png, &av1);
    assert_eq!(
        (same["frames"].as_i64(), same["episodes"].as_i64()),
        (Some(50), Some(2))
    );
    assert_eq!(
        (
            same["action_max_diff"].as_f64(),
            same["state_max_diff"].as_f64()
        ),
        (Some(0.0), Some(0.0))
    );
    assert_eq!(same["tasks_equal"], true);
    let db = |v: &Value, kind: &str| -> Vec<f64> {
        v[kind]
            .as_object()
            .unwrap()
            .values()
            .map(|d| d.as_f64().unwrap())
            .collect()
    };
    assert!(db(&same, "min_psnr").iter().all(|d| *d >= 35.0), "{same}");
    let coarse = compare(&png, &crf30);
    assert!(
        db(&coarse, "min_psnr").iter().all(|d| *d >= 31.0),
        "{coarse}"
    );
    assert_eq!(same["raidstore"]["image_convention"], "opengl");
    // Back in: the same numbers exactly, the PNG frames exactly, in the same order.
    let original = steps(&store, "libero_spatial");
    for (out, name) in [(&png, "back_png"), (&av1, "back_av1")] {
        ok(
            &store,
            &[
                "ingest",
                "lerobot",
                &out.display().to_string(),
                "--dataset",
                name,
            ],
        );
        let back = steps(&store, name);
        assert_eq!(back.len(), original.len());
        for (b, o) in back.iter().zip(&original) {
            assert_eq!(f32s(&b["action"]), f32s(&o["action"]));
            assert_eq!(f32s(&b["state"]), f32s(&o["state"]));
            assert_eq!(
                b["image_convention"], "opengl",
                "the export's convention is read back"
            );
            if name == "back_png" {
                assert_eq!(
                    (&b["agentview"], &b["wrist"]),
                    (&o["agentview"], &o["wrist"])
                );
            }
        }
    }
}

#[test]
fn an_exported_bank_split_names_its_bank_and_loads_with_its_features() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("synth");
    small_synth(&data, 2, 4, 5);
    let store = tmp.path().join("store").display().to_string();
    ok(&store, &["ingest", "libero", &data.display().to_string()]);
    ok(&store, &["features"]);
    ok(
        &store,
        &[
            "bank",
            "build",
            "b",
            "--dataset",
            "synthetic_libero",
            "--val-fraction",
            "0.25",
        ],
    );
    let bank: Value = serde_json::from_str(&ok(&store, &["bank", "show", "b", "--json"])).unwrap();
    let (train, val) = (tmp.path().join("train"), tmp.path().join("val"));
    for (out, split) in [(&train, "train"), (&val, "val")] {
        let o = out.display().to_string();
        ok(
            &store,
            &[
                "export",
                "lerobot",
                "--bank",
                "b",
                "--split",
                split,
                "--out",
                &o,
                "--video",
                "h264",
                "--with-features",
            ],
        );
    }
    let t = compare(&train, &train);
    let v = compare(&val, &val);
    let id = bank["id"].as_str().unwrap();
    for (record, split) in [(&t["raidstore"], "train"), (&v["raidstore"], "val")] {
        let text = record.to_string();
        assert!(
            text.contains(id) && text.contains(split),
            "info.json's raidstore record: {text}"
        );
    }
    let train_ids: Vec<&Value> = t["raidstore"]["episode_ids"]
        .as_array()
        .unwrap()
        .iter()
        .collect();
    let val_ids = v["raidstore"]["episode_ids"].as_array().unwrap();
    assert!(!val_ids.is_empty() && !train_ids.is_empty());
    assert!(
        val_ids.iter().all(|e| !train_ids.contains(&e)),
        "a validation episode is in the train export"
    );
    assert_eq!(
        (t["episodes"].as_u64().unwrap() + v["episodes"].as_u64().unwrap()),
        8
    );
    let info: Value =
        serde_json::from_str(&std::fs::read_to_string(train.join("meta/info.json")).unwrap())
            .unwrap();
    let feats: Vec<(&String, &Value)> = info["features"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.starts_with("feat_"))
        .collect();
    assert!(!feats.is_empty(), "no feature column in {info}");
    for (k, f) in feats {
        assert_eq!(f["dtype"], "float32", "{k}");
    }
}
