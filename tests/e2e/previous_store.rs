//! End-to-end: a store written by commit 69f6664 (checked in under
//! tests/data/store_69f6664, never modified: every command runs on a copy) lists,
//! shows, queries and trains with the same bank and run ids as when it was written.

use crate::common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};

const BANK_ID: &str = "ff295f9a87932aba919c10fede68c4d3865481ba295a3620dbf7d6687cf9c5b9";
const RUN_ID: &str = "20261216T063415Z-raid-4cb56988";

fn old_store() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/store_69f6664")
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).unwrap();
        }
    }
}

/// A copy of the old store under `dir`.
fn copy_of_old_store(dir: &Path) -> String {
    let root = dir.join("store");
    copy_tree(&old_store(), &root);
    root.display().to_string()
}

#[test]
fn bank_list_show_and_resolve_print_the_stored_id() {
    let dir = tempfile::tempdir().unwrap();
    let store = copy_of_old_store(dir.path());

    let list = ok(&store, &["bank", "list"]);
    let row = list
        .lines()
        .find(|l| l.starts_with("fx "))
        .unwrap_or_else(|| panic!("no fx in:\n{list}"));
    assert!(row.contains(&BANK_ID[..12]), "{list}");
    assert!(row.contains("honest") && row.contains("latest"), "{list}");

    let show = ok(&store, &["bank", "show", "fx"]);
    assert!(
        show.contains(&format!("bank fx snapshot {BANK_ID} (tag latest)")),
        "{show}"
    );
    assert!(show.contains("alignment next"), "{show}");
    assert!(show.contains("encoder: enc-dcec31a315b2cc6c"), "{show}");

    // `--json` prints the manifest as stored (the file is the same JSON, one
    // newline aside).
    let json = ok(&store, &["bank", "show", "fx", "--json"]);
    let stored =
        std::fs::read_to_string(old_store().join(format!("banks/fx/{BANK_ID}/manifest.json")))
            .unwrap();
    assert_eq!(json.trim_end(), stored);

    assert_eq!(ok(&store, &["bank", "resolve", "fx"]).trim(), BANK_ID);
    let verify = ok(&store, &["bank", "verify", "fx"]);
    assert!(verify.contains("ok (manifest hashes to its id"), "{verify}");
}

#[test]
fn sql_returns_the_stored_bank_and_run_ids() {
    let dir = tempfile::tempdir().unwrap();
    let store = copy_of_old_store(dir.path());

    let banks = sql_json(
        &store,
        "SELECT name, bank_id, protocol, encoder_id, alignment, tags FROM banks",
        &[],
    );
    assert_eq!(banks.len(), 1, "{banks:?}");
    assert_eq!(banks[0]["name"], "fx");
    assert_eq!(banks[0]["bank_id"], BANK_ID);
    assert_eq!(banks[0]["protocol"], "honest");
    assert_eq!(banks[0]["encoder_id"], "enc-dcec31a315b2cc6c");
    assert_eq!(banks[0]["alignment"], "next");
    assert!(banks[0]["tags"].to_string().contains("latest"), "{banks:?}");

    let runs = sql_json(
        &store,
        "SELECT run_id, bank_id, protocol, model FROM runs",
        &[],
    );
    assert_eq!(runs.len(), 1, "{runs:?}");
    assert_eq!(runs[0]["run_id"], RUN_ID);
    assert_eq!(runs[0]["bank_id"], BANK_ID);
    assert_eq!(runs[0]["protocol"], "honest");
    assert_eq!(runs[0]["model"], "raid");

    assert!(ok(&store, &["runs", "list"]).contains(RUN_ID));
    let shown: Value = serde_json::from_str(&ok(&store, &["runs", "show", RUN_ID])).unwrap();
    let stored: Value = serde_json::from_slice(
        &std::fs::read(old_store().join(format!("runs/{RUN_ID}/manifest.json"))).unwrap(),
    )
    .unwrap();
    assert_eq!(shown, stored);
}

#[test]
fn knn_trains_on_the_old_bank_and_pins_its_id() {
    let dir = tempfile::tempdir().unwrap();
    let store = copy_of_old_store(dir.path());

    let run: Value = serde_json::from_str(&ok(
        &store,
        &["train", "--bank", "fx", "--model", "knn", "--json"],
    ))
    .unwrap();
    assert_eq!(run["model"], "knn");
    assert_eq!(run["bank"]["id"], BANK_ID);
    assert_eq!(run["bank"]["protocol"], "honest");
    assert_eq!(run["bank"]["alignment"], "next");
    assert_eq!(run["bank"]["encoder_id"], "enc-dcec31a315b2cc6c");
    assert!(run["metrics"]["best_val_mse"].as_f64().unwrap().is_finite());
    let id = run["id"].as_str().unwrap();
    assert_ne!(id, RUN_ID);
    assert!(Path::new(&store)
        .join(format!("runs/{id}/manifest.json"))
        .exists());

    // Both runs are listed, each with its own id; the old one is untouched.
    let ids: Vec<String> = sql_json(&store, "SELECT run_id FROM runs ORDER BY run_id", &[])
        .iter()
        .map(|r| r["run_id"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(ids.len(), 2, "{ids:?}");
    assert!(ids.iter().any(|i| i == RUN_ID) && ids.iter().any(|i| i == id));
    assert_eq!(
        std::fs::read(Path::new(&store).join(format!("runs/{RUN_ID}/manifest.json"))).unwrap(),
        std::fs::read(old_store().join(format!("runs/{RUN_ID}/manifest.json"))).unwrap()
    );
}
