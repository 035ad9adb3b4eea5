//! The GR-1 export script on randomly initialised checkpoints that carry the real
//! key names and shapes: ONNX Runtime agrees with PyTorch, the exported encoder runs
//! through `raidstore features`, and renamed or missing keys fail loudly.

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("features/export")
        .join(name)
}

fn checkpoints(dir: &Path, extra: &[&str]) {
    let out = Command::new(python())
        .arg(script("make_random_checkpoints.py"))
        .arg(dir)
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
}

fn export(ck: &Path, out: &Path) -> Output {
    Command::new(python())
        .arg(script("export_gr1.py"))
        .arg("--gr1")
        .arg(ck.join("snapshot_ABCD.pt"))
        .arg("--mae")
        .arg(ck.join("mae_pretrain_vit_base.pth"))
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn exported_gr1_encoder_matches_torch_and_runs_through_raidstore() {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ck");
    checkpoints(&ck, &[]);
    let out_dir = dir.path().join("gr1");
    let out = export(&ck, &out_dir);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8(out.stdout).unwrap();
    let check: serde_json::Value = stdout
        .lines()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no check line in {stdout}"));
    let diff = check["max_abs_diff"].as_f64().unwrap();
    assert!(diff <= 1e-4, "onnxruntime vs torch: {diff}");
    assert!(stdout.contains("dropped 3 MAE decoder tensors"), "{stdout}");

    let spec = out_dir.join("gr1_encoder.json").display().to_string();
    let store = store_with_fixture(dir.path());
    let out = ok(
        &store,
        &[
            "features",
            "--encoder",
            &spec,
            "--limit",
            "4",
            "--batch",
            "2",
        ],
    );
    assert!(
        out.contains("encoder gr1") && out.contains("384 dims") && out.contains("4 steps encoded"),
        "{out}"
    );
    let rows = sql_json(
        &store,
        "SELECT count(*) AS n, min(array_length(feat)) AS d FROM features",
        &[],
    );
    assert_eq!(
        (rows[0]["n"].as_i64(), rows[0]["d"].as_i64()),
        (Some(4), Some(384))
    );
    // Registered under its name: `--encoder gr1` finds it again.
    let r = sql_json(
        &store,
        "SELECT count(feat_t) AS n FROM transitions",
        &["--encoder", "gr1"],
    );
    assert!(r[0]["n"].as_i64().unwrap() >= 2, "{r:?}");
}

#[test]
fn renamed_or_missing_checkpoint_keys_fail_loudly() {
    let dir = tempfile::tempdir().unwrap();
    let renamed = dir.path().join("renamed");
    checkpoints(
        &renamed,
        &["--rename", "blocks.3.attn.qkv.weight=blocks.3.attn.qkv_w"],
    );
    let out = export(&renamed, &dir.path().join("o1"));
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("mae_pretrain_vit_base.pth"), "{err}");
    assert!(
        err.contains("missing keys: blocks.3.attn.qkv.weight"),
        "{err}"
    );
    assert!(
        err.contains("unexpected keys: blocks.3.attn.qkv_w"),
        "{err}"
    );
    assert!(!dir.path().join("o1/gr1_encoder.onnx").exists());

    let no_embed = dir.path().join("no_embed");
    checkpoints(&no_embed, &["--drop-gr1", "embed_img.bias"]);
    let out = export(&no_embed, &dir.path().join("o2"));
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("snapshot_ABCD.pt: missing key embed_img.bias"),
        "{err}"
    );
}
