//! End-to-end tests of `raidstore train`, `runs` and `sweep` on a synthetic
//! dataset with the built-in encoder: learning beats the baselines, the paper
//! protocol's leak is reproduced (and the honest one has none), CPU runs are
//! bit-identical, runs are listed and queryable, sweeps resume and sweep k;
//! `raid-sa` trains, keeps its k and records retrieval diagnostics.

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

/// The folder of the sweep `sweep`'s output names, and its `sweep.json`.
fn sweep_outputs(out: &str) -> (std::path::PathBuf, Value) {
    let id = out
        .lines()
        .find_map(|l| l.strip_prefix("sweep "))
        .and_then(|l| l.split(':').next())
        .unwrap();
    let dir = Path::new(store()).join("sweeps").join(id);
    let summary = serde_json::from_slice(&std::fs::read(dir.join("sweep.json")).unwrap()).unwrap();
    (dir, summary)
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
    for png in [
        "loss.png",
        "val_mse_per_dim.png",
        "transitions.png",
        "retrieval.png",
    ] {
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
    let (dir, summary) = sweep_outputs(&again);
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

#[test]
fn raid_sa_trains_at_the_k_asked_and_records_retrieval_diagnostics() {
    let sa = train("honest", "raid-sa", &["--k", "5"]);
    let knn = train("honest", "knn", &["--k", "5"]);
    let zero = zero_predictor_mse("honest");
    let (v, k) = (val_mse(&sa), val_mse(&knn));
    eprintln!("val MSE: raid-sa {v:.4}, knn {k:.4}, zero {zero:.4}");
    assert!(
        v < 0.9 * k && v < 0.7 * zero,
        "raid-sa {v:.4} vs knn {k:.4}, zero {zero:.4}"
    );
    assert_eq!(sa["model"], "raid-sa");
    assert_eq!(sa["config"]["model"], "raid-sa");
    assert_eq!(sa["config"]["k"], 5);
    let r = &sa["retrieval"];
    assert_eq!(r["k"], 5);
    assert_eq!(
        r["val"]["neighbours"],
        5 * sa["metrics"]["val_transitions"].as_u64().unwrap()
    );
    let d = &r["diagnostics"];
    let edges = d["bin_edges"].as_array().unwrap();
    for (split, n) in [
        ("train_top1", "train_transitions"),
        ("val_top1", "val_transitions"),
    ] {
        let hist = d[split]["histogram"].as_array().unwrap();
        assert_eq!(hist.len() + 1, edges.len());
        let total: u64 = hist.iter().map(|c| c.as_u64().unwrap()).sum();
        assert_eq!(total, sa["metrics"][n].as_u64().unwrap(), "{split}");
        let q: Vec<f64> = d[split]["quantiles"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert!(
            q.windows(2).all(|w| w[0] <= w[1]) && q[6] <= 1.0 + 1e-6,
            "{q:?}"
        );
    }
    let deciles = d["val_by_decile"].as_array().unwrap();
    assert_eq!(deciles.len(), 10);
    // Weighted by queries, the deciles' MSE is the run's validation MSE.
    let (mut sum, mut n) = (0.0, 0.0);
    for g in deciles {
        let q = g["queries"].as_f64().unwrap();
        sum += g["val_mse"].as_f64().unwrap() * q;
        n += q;
        assert!(g["min_similarity"].as_f64() <= g["max_similarity"].as_f64());
    }
    assert!((sum / n - v).abs() < 1e-4, "{} vs {v}", sum / n);
    // The kNN run's model error is its prior's, decile by decile.
    for g in knn["retrieval"]["diagnostics"]["val_by_decile"]
        .as_array()
        .unwrap()
    {
        let (m, p) = (
            g["val_mse"].as_f64().unwrap(),
            g["knn_mse"].as_f64().unwrap(),
        );
        assert!((m - p).abs() < 1e-5, "{g}");
    }
    let img = image::open(run_file(&sa, "retrieval.png")).unwrap();
    assert_eq!((img.width(), img.height()), (1800, 560));
    // The checkpoint carries k and the similarity standardisation.
    let ck = std::fs::read(run_file(&sa, "model.safetensors")).unwrap();
    let ck = raid_train::Checkpoint::from_bytes(&ck, "model.safetensors").unwrap();
    assert_eq!(ck.meta.config.k, 5);
    assert!(ck.tensors.contains_key("norm.sim_std"));
    let listed = ok(store(), &["runs", "list"]);
    let line = listed
        .lines()
        .find(|l| l.starts_with(sa["id"].as_str().unwrap()))
        .unwrap();
    assert!(line.contains("raid-sa   5 honest@"), "{line}");
}

#[test]
fn a_k_sweep_runs_every_model_at_every_k_and_draws_the_k_axis() {
    let args = [
        "sweep",
        "--dataset",
        DATASET,
        "--demos",
        "8,20",
        "--seeds",
        "3",
        "--models",
        "raid,raid-sa,direct,knn",
        "--k",
        "1,3",
        "--protocol",
        "both",
        "--epochs",
        "2",
        "--batch",
        "64",
    ];
    let out = ok(store(), &args);
    // Per protocol and N: raid, raid-sa and knn at 2 k, direct once.
    assert!(
        out.contains("28 cells trained, 0 already finished"),
        "{out}"
    );
    let (dir, summary) = sweep_outputs(&out);
    let cells = summary["cells"].as_array().unwrap();
    for (model, ks) in [
        ("raid", vec![1, 3]),
        ("raid-sa", vec![1, 3]),
        ("knn", vec![1, 3]),
        ("direct", vec![1]),
    ] {
        let mut got: Vec<u64> = cells
            .iter()
            .filter(|c| c["model"] == model)
            .map(|c| c["k"].as_u64().unwrap())
            .collect();
        got.sort_unstable();
        got.dedup();
        assert_eq!(got, ks, "{model}");
    }
    for c in cells {
        let run = ok(store(), &["runs", "show", c["run_id"].as_str().unwrap()]);
        let run: Value = serde_json::from_str(&run).unwrap();
        assert_eq!(run["retrieval"]["k"], c["k"], "{c}");
        assert_eq!(run["config"]["model"], c["model"], "{c}");
    }
    let md = std::fs::read_to_string(dir.join("sweep.md")).unwrap();
    assert!(
        md.contains("| raid-sa | 1 |") && md.contains("| raid-sa | 3 |"),
        "{md}"
    );
    assert!(md.contains("| direct | – |"), "{md}");
    assert!(md.contains("Best k (lowest mean): raid: N=8 k="), "{md}");
    let img = image::open(dir.join("sweep.png")).unwrap();
    assert_eq!(img.width(), 1800, "a demos panel and a k panel");
}
