//! End-to-end tests of `raidstore train`, `runs` and `sweep` on a synthetic
//! dataset with the built-in encoder: learning beats the baselines, the paper
//! protocol's leak is reproduced (and the honest one has none), CPU runs are
//! bit-identical, runs are listed and queryable, sweeps resume.

use crate::common::*;
use raid_bank::load_ref;
use serde_json::Value;
use std::path::Path;
use std::sync::OnceLock;

const DATASET: &str = "synthetic_libero";

/// One store for every test here: 4 tasks x 20 demos of 24-32 steps at 48 px,
/// built-in features, an honest and a paper bank over the same demos.
fn store() -> &'static str {
    static STORE: OnceLock<(tempfile::TempDir, String)> = OnceLock::new();
    &STORE
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let data = dir.path().join("src");
            let d = data.display().to_string();
            ok(
                "unused",
                &[
                    "synth",
                    "--out",
                    &d,
                    "--tasks",
                    "4",
                    "--demos",
                    "20",
                    "--seed",
                    "5",
                    "--min-steps",
                    "24",
                    "--max-steps",
                    "32",
                    "--image-size",
                    "48",
                ],
            );
            let store = dir.path().join("store").display().to_string();
            ok(&store, &["ingest", "libero", &data.display().to_string()]);
            ok(&store, &["features"]);
            for (name, protocol) in [("honest", "honest"), ("paper", "paper")] {
                ok(
                    &store,
                    &[
                        "bank",
                        "build",
                        name,
                        "--dataset",
                        DATASET,
                        "--demos-per-task",
                        "20",
                        "--protocol",
                        protocol,
                    ],
                );
            }
            (dir, store)
        })
        .1
}

/// Trains and returns the run manifest.
fn train(bank: &str, model: &str, extra: &[&str]) -> Value {
    train_for(bank, model, "30", extra)
}

/// Trains for `epochs` and returns the run manifest.
fn train_for(bank: &str, model: &str, epochs: &str, extra: &[&str]) -> Value {
    let mut args = vec![
        "train", "--bank", bank, "--model", model, "--epochs", epochs, "--batch", "64", "--json",
    ];
    args.extend_from_slice(extra);
    serde_json::from_str(&ok(store(), &args)).unwrap()
}

fn val_mse(run: &Value) -> f64 {
    run["metrics"]["best_val_mse"].as_f64().unwrap()
}

/// MSE of always predicting zero (the training mean) on the bank's validation rows.
fn zero_predictor_mse(reference: &str) -> f64 {
    let s = raid_store::Store::open(store()).unwrap();
    let bank = tokio::runtime::Runtime::new()
        .unwrap()
        .block_on(load_ref(&s, reference))
        .unwrap();
    let p = &bank.payload;
    let (mut sum, mut n) = (0f64, 0usize);
    for r in (0..p.len()).filter(|r| !p.train[*r]) {
        for v in &p.action_norm[r * 7..(r + 1) * 7] {
            sum += (*v as f64).powi(2);
            n += 1;
        }
    }
    sum / n as f64
}

fn run_file(run: &Value, name: &str) -> std::path::PathBuf {
    Path::new(store())
        .join("runs")
        .join(run["id"].as_str().unwrap())
        .join(name)
}

#[test]
fn raid_and_direct_beat_knn_and_the_zero_predictor() {
    let zero = zero_predictor_mse("honest");
    let knn = train("honest", "knn", &[]);
    let raid = train("honest", "raid", &[]);
    let direct = train("honest", "direct", &[]);
    let (k, r, d) = (val_mse(&knn), val_mse(&raid), val_mse(&direct));
    eprintln!("val MSE: zero {zero:.4}, knn {k:.4}, raid {r:.4}, direct {d:.4}");
    assert!(
        zero > 0.5,
        "z-scored validation actions have variance near 1 ({zero})"
    );
    for (name, v) in [("raid", r), ("direct", d)] {
        assert!(v < 0.9 * k, "{name} {v:.4} does not beat kNN {k:.4} by 10%");
        assert!(
            v < 0.7 * zero,
            "{name} {v:.4} does not beat zero {zero:.4} by 30%"
        );
    }
    // The run folder holds what the manifest lists, with those hashes.
    for (name, sha) in raid["files"].as_object().unwrap() {
        let bytes = std::fs::read(run_file(&raid, name)).unwrap();
        assert_eq!(
            raid_schemas::ids::sha256_hex(&bytes),
            sha.as_str().unwrap(),
            "{name}"
        );
    }
    for png in ["loss.png", "val_mse_per_dim.png", "transitions.png"] {
        let img = image::open(run_file(&raid, png)).unwrap();
        assert!(img.width() > 500, "{png}");
    }
    assert_eq!(
        image::open(run_file(&raid, "transitions.png"))
            .unwrap()
            .height(),
        40 + 16 * 150,
        "16 validation transitions drawn"
    );
    assert!(
        !run_file(&knn, "loss.png").exists(),
        "kNN trains nothing, so has no loss curve"
    );
    assert_eq!(raid["bank"]["id"].as_str().unwrap().len(), 64);
    assert_eq!(
        raid["metrics"]["val_mse_per_dim"].as_array().unwrap().len(),
        7
    );
}

#[test]
fn paper_protocol_leaks_and_honest_retrieves_no_validation_transition() {
    let honest = train("honest", "raid", &["--seed", "7"]);
    let paper = train("paper", "raid", &["--seed", "7"]);
    let (h, p) = (val_mse(&honest), val_mse(&paper));
    let (kh, kp) = (
        val_mse(&train("honest", "knn", &[])),
        val_mse(&train("paper", "knn", &[])),
    );
    eprintln!("val MSE honest / paper: RAID {h:.4} / {p:.4}, kNN {kh:.4} / {kp:.4}");
    // Each validation query finds itself: the retrieval-only baseline halves its
    // error, RAID (whose prior is dropped out and jittered in training) gains less.
    assert!(
        kp < 0.65 * kh,
        "paper kNN {kp:.4} is not far below honest {kh:.4}"
    );
    assert!(p < 0.9 * h, "paper RAID {p:.4} is not below honest {h:.4}");
    let audit =
        |run: &Value, split: &str, field: &str| run["retrieval"][split][field].as_u64().unwrap();
    assert_eq!(audit(&honest, "val", "from_val"), 0);
    assert_eq!(audit(&honest, "train", "from_val"), 0);
    assert_eq!(audit(&honest, "train", "from_own_episode"), 0);
    assert_eq!(
        audit(&honest, "val", "neighbours"),
        3 * audit(&honest, "val", "queries")
    );
    // The reference's leak: every validation query retrieves itself.
    assert_eq!(
        audit(&paper, "val", "self_hits"),
        audit(&paper, "val", "queries")
    );
    assert_eq!(paper["bank"]["protocol"], "paper");
}

#[test]
fn cpu_runs_are_bit_identical() {
    let a = train_for("honest", "raid", "8", &["--seed", "3"]);
    let b = train_for("honest", "raid", "8", &["--seed", "3"]);
    assert_ne!(a["id"], b["id"], "two runs, two folders");
    assert_eq!(a["metrics"], b["metrics"]);
    for f in [
        "model.safetensors",
        "curves.json",
        "loss.png",
        "transitions.png",
    ] {
        assert_eq!(
            a["files"][f], b["files"][f],
            "{f} differs between identical runs"
        );
    }
    let c = train_for("honest", "raid", "8", &["--seed", "4"]);
    assert_ne!(
        a["files"]["model.safetensors"],
        c["files"]["model.safetensors"]
    );
}

#[test]
fn runs_are_listed_shown_and_queryable() {
    let run = train_for("honest", "direct", "2", &["--seed", "11"]);
    let id = run["id"].as_str().unwrap();
    assert!(ok(store(), &["runs", "list"]).contains(id));
    let shown: Value =
        serde_json::from_str(&ok(store(), &["runs", "show", &id[..id.len() - 2]])).unwrap();
    assert_eq!(shown, run);
    let rows = sql_json(
        store(),
        &format!("SELECT model, bank_id, epochs, best_val_mse FROM runs WHERE run_id = '{id}'"),
        &[],
    );
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["model"], "direct");
    assert_eq!(rows[0]["epochs"], 2);
    assert_eq!(rows[0]["bank_id"], run["bank"]["id"]);
    // gc keeps what a run pins.
    let gc = ok(store(), &["bank", "gc", "--dry-run"]);
    assert!(!gc.contains(run["bank"]["id"].as_str().unwrap()), "{gc}");
}

#[test]
fn a_bad_bank_reference_or_config_is_refused_and_writes_nothing() {
    let empty = tempfile::tempdir().unwrap();
    let e = empty.path().join("store").display().to_string();
    let out = run(&e, &["train", "--bank", "nosuchbank", "--epochs", "1"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("nosuchbank"), "{}", stderr(&out));
    assert!(
        !Path::new(&e).join("runs").exists(),
        "a refused run writes nothing"
    );
    let out = run(store(), &["train", "--bank", "honest", "--epochs", "0"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--epochs"), "{}", stderr(&out));
    let out = run(store(), &["train", "--bank", "honest", "--lr=-1"]);
    assert!(stderr(&out).contains("--lr"), "{}", stderr(&out));
    let out = run(
        store(),
        &[
            "train", "--bank", "honest", "--device", "cuda", "--epochs", "1",
        ],
    );
    if !out.status.success() {
        assert!(stderr(&out).contains("CUDA"), "{}", stderr(&out));
    }
    let out = run(store(), &["runs", "show", "no-such-run"]);
    assert!(stderr(&out).contains("no run `no-such-run`"));
}

#[test]
fn a_sweep_tabulates_every_cell_and_resumes() {
    let args = [
        "sweep",
        "--dataset",
        DATASET,
        "--demos",
        "8,20",
        "--seeds",
        "1,2",
        "--models",
        "raid,knn",
        "--protocol",
        "both",
        "--epochs",
        "3",
        "--batch",
        "64",
    ];
    let first = ok(store(), &args);
    assert!(
        first.contains("16 cells trained, 0 already finished"),
        "{first}"
    );
    assert!(first.contains("PAPER"), "{first}");
    let again = ok(store(), &args);
    assert!(
        again.contains("0 cells trained, 16 already finished"),
        "{again}"
    );
    let id = again
        .lines()
        .find_map(|l| l.strip_prefix("sweep "))
        .and_then(|l| l.split(':').next())
        .unwrap()
        .to_string();
    let dir = Path::new(store()).join("sweeps").join(&id);
    let summary: Value =
        serde_json::from_slice(&std::fs::read(dir.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(
        summary["cells"].as_array().unwrap().len(),
        16,
        "2 protocols x 2 N x 2 models x 2 seeds"
    );
    let table = summary["table"].as_array().unwrap();
    assert_eq!(table.len(), 8, "2 protocols x 2 N x 2 models");
    for row in table {
        assert_eq!(row["runs"], 2);
        assert_eq!(row["bank_id"].as_str().unwrap().len(), 64);
    }
    assert!(image::open(dir.join("sweep.png")).is_ok());
    assert!(std::fs::read_to_string(dir.join("sweep.md"))
        .unwrap()
        .contains("| raid |"));
}
