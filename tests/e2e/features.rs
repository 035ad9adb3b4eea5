//! End-to-end tests of `raidstore features` and `raidstore stats` on the real
//! fixture and the synthetic dataset, with a real ONNX model through ONNX Runtime.

use crate::common::*;
use std::path::{Path, PathBuf};

fn onnx_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/onnx")
}

fn tiny_spec() -> String {
    onnx_dir().join("tiny_convnet.toml").display().to_string()
}

/// Everything a refused featurisation must leave as it was: tables and registry.
fn snapshot(store: &str) -> String {
    format!("{}{}", tables(store), ok(store, &["encoders"]))
}

fn count(store: &str, query: &str) -> i64 {
    sql_json(store, query, &[])[0]["n"].as_i64().unwrap()
}

/// A store with the fixture (2 demos) and a small synthetic dataset (2 x 2 demos).
fn store_with_fixture_and_synth(dir: &Path) -> String {
    let store = store_with_fixture(dir);
    let synth = dir.join("synth").display().to_string();
    ok(
        &store,
        &[
            "synth", "--out", &synth, "--tasks", "2", "--demos", "2", "--seed", "3",
        ],
    );
    ok(&store, &["ingest", "libero", &synth]);
    store
}

#[test]
fn builtin_features_fill_every_step_once_and_feed_transitions() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_with_fixture_and_synth(dir.path());
    let steps = count(&store, "SELECT count(*) AS n FROM steps");
    let out = ok(&store, &["features"]);
    assert!(out.contains(&format!("{steps} steps encoded")), "{out}");
    assert_eq!(count(&store, "SELECT count(*) AS n FROM features"), steps);
    let distinct = count(
        &store,
        "SELECT count(*) AS n FROM (SELECT DISTINCT episode_id, step FROM features)",
    );
    assert_eq!(distinct, steps);

    // A second run finds nothing to do and commits nothing.
    let before = tables(&store);
    let out = ok(&store, &["features"]);
    assert!(
        out.contains("0 steps encoded") && out.contains(&format!("{steps} already present")),
        "{out}"
    );
    assert_eq!(tables(&store), before);

    // transitions pairs f_t with f_{t+1}: feat_next of step t is feat_t of step t+1.
    let rows = sql_json(
        &store,
        "SELECT a.feat_next = b.feat_t AS same, array_length(a.feat_t) AS d, a.feat_t IS NULL AS missing \
         FROM transitions a JOIN transitions b ON a.episode_id = b.episode_id AND b.step = a.step + 1",
        &["--encoder", "builtin"],
    );
    assert!(!rows.is_empty());
    for r in &rows {
        assert_eq!(r["same"], true, "{r}");
        assert_eq!(r["d"], 384);
        assert_eq!(r["missing"], false);
    }
    // With one encoder registered, it is the default.
    let n = count(&store, "SELECT count(feat_t) AS n FROM transitions");
    assert_eq!(
        n,
        steps - count(&store, "SELECT count(*) AS n FROM episodes")
    );
    let enc = ok(&store, &["encoders"]);
    assert!(enc.contains("builtin") && enc.contains("384"), "{enc}");
}

#[test]
fn onnx_features_equal_onnxruntime_python_on_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_with_fixture_and_synth(dir.path());
    let out = ok(
        &store,
        &["features", "--encoder", &tiny_spec(), "--batch", "7"],
    );
    assert!(
        out.contains("encoder tiny") && out.contains("32 dims"),
        "{out}"
    );
    // Builtin features of another width live in the same table.
    ok(&store, &["features"]);
    let rows = dir.path().join("rows.parquet").display().to_string();
    sql_to_parquet(
        &store,
        "SELECT f.episode_id, f.step, f.feat, s.agentview_rgb AS frame, s.image_height, s.image_width, \
                e.image_convention \
         FROM features f JOIN steps s ON s.episode_id = f.episode_id AND s.step = f.step \
         JOIN episodes e ON e.episode_id = f.episode_id \
         WHERE array_length(f.feat) = 32 ORDER BY f.episode_id, f.step",
        &rows,
    );
    let script = onnx_dir().join("check_against_onnxruntime.py");
    let out = std::process::Command::new(python())
        .arg(&script)
        .arg(&rows)
        .arg(onnx_dir().join("tiny_convnet.onnx"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let steps = count(&store, "SELECT count(*) AS n FROM steps");
    assert_eq!(v["rows"].as_i64().unwrap(), steps);
    let diff = v["max_abs_diff"].as_f64().unwrap();
    assert!(
        diff <= 1e-5,
        "ort (Rust) vs onnxruntime (Python): max |diff| {diff}"
    );
    // The transitions view follows the chosen encoder, by name.
    let r = sql_json(
        &store,
        "SELECT array_length(feat_t) AS d FROM transitions LIMIT 1",
        &["--encoder", "tiny"],
    );
    assert_eq!(r[0]["d"], 32);
}

#[test]
fn a_killed_run_resumes_without_duplicates() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_with_fixture_and_synth(dir.path());
    let steps = count(&store, "SELECT count(*) AS n FROM steps");
    let args = ["features", "--batch", "16", "--commit-every", "32"];
    let out = run_env(
        &store,
        &args,
        &[("RAIDSTORE_FAULT_ABORT_AFTER_COMMITS", "2")],
    );
    assert!(
        !out.status.success(),
        "the fault hook should have aborted the run"
    );
    assert_eq!(count(&store, "SELECT count(*) AS n FROM features"), 64);
    let out = ok(&store, &args);
    assert!(
        out.contains(&format!("{} steps encoded", steps - 64)),
        "{out}"
    );
    assert!(out.contains("64 already present"), "{out}");
    assert_eq!(count(&store, "SELECT count(*) AS n FROM features"), steps);
    assert_eq!(
        count(
            &store,
            "SELECT count(*) AS n FROM (SELECT DISTINCT episode_id, step FROM features)"
        ),
        steps
    );
    // --limit stops early too, and a later run continues.
    let other = dir.path().join("other").display().to_string();
    ok(
        &other,
        &["ingest", "libero", &fixture().display().to_string()],
    );
    let out = ok(&other, &["features", "--limit", "10", "--batch", "4"]);
    assert!(
        out.contains("10 steps encoded") && out.contains("40 remaining"),
        "{out}"
    );
    let out = ok(&other, &["features"]);
    assert!(
        out.contains("40 steps encoded") && out.contains("0 remaining"),
        "{out}"
    );
}

/// Writes a spec like tiny_convnet.toml with `edit` applied, pointing at `model`.
fn spec_variant(dir: &Path, name: &str, model: &str, edit: &[(&str, &str)]) -> String {
    let mut text = std::fs::read_to_string(tiny_spec()).unwrap();
    text = text.replace(
        "model = \"tiny_convnet.onnx\"",
        &format!("model = \"{}\"", onnx_dir().join(model).display()),
    );
    for (from, to) in edit {
        assert!(text.contains(from), "{from} not in spec");
        text = text.replace(from, to);
    }
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

fn assert_features_refused(store: &str, spec: &str, expect: &[&str]) {
    let before = snapshot(store);
    let out = run(store, &["features", "--encoder", spec]);
    assert!(!out.status.success(), "{spec} accepted");
    let err = stderr(&out);
    for e in expect {
        assert!(err.contains(e), "error lacks `{e}`:\n{err}");
    }
    assert_eq!(snapshot(store), before, "store changed");
}

#[test]
fn bad_models_and_specs_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_with_fixture(dir.path());
    ok(&store, &["features"]); // something to keep unchanged
    let d = dir.path();

    let missing = spec_variant(d, "missing.toml", "no_such_model.onnx", &[]);
    assert_features_refused(&store, &missing, &["no_such_model.onnx", "file not found"]);

    let input = spec_variant(
        d,
        "input.toml",
        "tiny_convnet.onnx",
        &[("input = \"image\"", "input = \"pixels\"")],
    );
    assert_features_refused(&store, &input, &["has no input `pixels`", "inputs: image"]);

    let output = spec_variant(
        d,
        "output.toml",
        "tiny_convnet.onnx",
        &[("output = \"feature\"", "output = \"logits\"")],
    );
    assert_features_refused(&store, &output, &["has no output `logits`"]);

    let dim = spec_variant(
        d,
        "dim.toml",
        "tiny_convnet.onnx",
        &[("dim = 32", "dim = 16")],
    );
    assert_features_refused(
        &store,
        &dim,
        &["output `feature` has width 32", "expects 16"],
    );

    let size = spec_variant(
        d,
        "size.toml",
        "tiny_convnet.onnx",
        &[("size = [64, 64]", "size = [96, 96]")],
    );
    assert_features_refused(&store, &size, &["input `image` has shape", "96x96"]);

    let nan = spec_variant(d, "nan.toml", "nan_convnet.onnx", &[]);
    assert_features_refused(
        &store,
        &nan,
        &["episode ", "step ", "feat[0]", "not finite"],
    );

    let pooled = spec_variant(
        d,
        "tokens.toml",
        "tiny_tokens.onnx",
        &[
            ("output = \"feature\"", "output = \"tokens\""),
            ("dim = 32", "dim = 16"),
        ],
    );
    assert_features_refused(&store, &pooled, &["rank 3", "pooling `None` needs rank 2"]);

    let cuda = run(
        &store,
        &["features", "--encoder", &tiny_spec(), "--device", "cuda"],
    );
    assert!(!cuda.status.success());
    assert!(stderr(&cuda).contains("CUDA"), "{}", stderr(&cuda));
}

#[test]
fn token_outputs_are_pooled() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_with_fixture(dir.path());
    let spec = spec_variant(
        dir.path(),
        "tokens.toml",
        "tiny_tokens.onnx",
        &[
            (
                "output = \"feature\"",
                "output = \"tokens\"\npooling = \"mean\"",
            ),
            ("dim = 32", "dim = 16"),
            ("name = \"tiny\"", "name = \"tokens\""),
        ],
    );
    let out = ok(&store, &["features", "--encoder", &spec]);
    assert!(
        out.contains("50 steps encoded") && out.contains("16 dims"),
        "{out}"
    );
}

#[test]
fn stats_merge_per_episode_statistics_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_with_fixture(dir.path());
    let report: serde_json::Value =
        serde_json::from_str(&ok(&store, &["stats", "--json"])).unwrap();
    assert_eq!(report["episodes"], 2);
    // The same numbers straight from the HDF5 file with numpy.
    let expect = py(
        "import h5py, json, numpy as np, sys\n\
         f = h5py.File(sys.argv[1])\n\
         a = np.concatenate([f['data'][k]['actions'][:] for k in ('demo_0', 'demo_1')]).astype(np.float32).astype(np.float64)\n\
         s = np.sort(a, axis=0)\n\
         q = [s[max(int(np.ceil(p * len(a))), 1) - 1].tolist() for p in (0.01, 0.1, 0.5, 0.9, 0.99)]\n\
         print(json.dumps({'mean': a.mean(0).tolist(), 'std': a.std(0).tolist(), 'q': q, 'n': len(a)}))",
        &[&fixture().display().to_string()],
    );
    let expect: serde_json::Value = serde_json::from_str(&expect).unwrap();
    let dims = report["fields"]["action"].as_array().unwrap();
    assert_eq!(dims.len(), 7);
    for (d, s) in dims.iter().enumerate() {
        assert_eq!(s["count"], expect["n"]);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + b.abs());
        assert!(
            close(
                s["mean"].as_f64().unwrap(),
                expect["mean"][d].as_f64().unwrap()
            ),
            "mean {d}"
        );
        assert!(
            close(
                s["std"].as_f64().unwrap(),
                expect["std"][d].as_f64().unwrap()
            ),
            "std {d}"
        );
        for (i, q) in s["quantiles"].as_array().unwrap().iter().enumerate() {
            let (got, want) = (q.as_f64().unwrap(), expect["q"][i][d].as_f64().unwrap());
            // Within one histogram bin: 2^(1/32) relative, or the zero bin.
            assert!(
                (got - want).abs() <= want.abs() * 0.0219 + 1e-6,
                "dim {d} q{i}: {got} vs {want}"
            );
        }
    }
    for field in ["joint_states", "gripper_states", "ee_states"] {
        assert!(
            report["fields"][field]
                .as_array()
                .is_some_and(|a| !a.is_empty()),
            "{field}"
        );
    }
    // A filter over episodes selects a subset; the text form prints tables.
    let one: serde_json::Value = serde_json::from_str(&ok(
        &store,
        &["stats", "--json", "--episodes", "demo_key = 'demo_0'"],
    ))
    .unwrap();
    assert_eq!(one["episodes"], 1);
    assert_eq!(one["fields"]["action"][0]["count"], 25);
    let text = ok(&store, &["stats", "--dataset", "libero_spatial"]);
    assert!(
        text.contains("statistics of 2 episode(s), dataset libero_spatial") && text.contains("q99"),
        "{text}"
    );
    // Statistics are written once per episode.
    assert_eq!(
        count(
            &store,
            "SELECT count(DISTINCT episode_id) AS n FROM episode_stats"
        ),
        2
    );
}
