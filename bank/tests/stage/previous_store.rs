//! A store written by commit 69f6664 (before manifests held typed ids) still reads
//! as it was written: each manifest and tag record parses into its typed form,
//! keeps the id it was published under, and serialises back — the way its writer
//! writes it — to exactly the bytes on disk. The checked-in folder is only read;
//! what opens it as a store works on a copy.

use raid_bank::{load_ref, resolve};
use raid_schemas::bank::TagRecord;
use raid_schemas::ids::sha256_hex;
use raid_schemas::{Alignment, BankId, BankManifest, Protocol, RunId, RunManifest};
use raid_store::Store;
use std::path::{Path, PathBuf};

/// The store as commit 69f6664 wrote it (one bank `fx`, tag `latest`, one run).
fn old_store() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/store_69f6664")
}

const BANK_ID: &str = "ff295f9a87932aba919c10fede68c4d3865481ba295a3620dbf7d6687cf9c5b9";
const RUN_ID: &str = "20261216T063415Z-raid-4cb56988";

fn read(rel: &str) -> Vec<u8> {
    let p = old_store().join(rel);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// `value` as its writer writes it (`serde_json::to_vec_pretty`, in
/// bank/src/publish.rs and train/src/run.rs) equals `stored`, byte for byte.
fn assert_rewrites_to<T: serde::Serialize>(value: &T, stored: &[u8], what: &str) {
    let again = serde_json::to_vec_pretty(value).unwrap();
    assert!(
        again == stored,
        "{what} does not serialise back to the stored bytes:\n--- stored\n{}\n--- now\n{}",
        String::from_utf8_lossy(stored),
        String::from_utf8_lossy(&again)
    );
}

fn bank_manifest() -> (BankManifest, Vec<u8>) {
    let bytes = read(&format!("banks/fx/{BANK_ID}/manifest.json"));
    (serde_json::from_slice(&bytes).unwrap(), bytes)
}

#[test]
fn the_bank_manifest_keeps_its_id_and_its_bytes() {
    let (m, bytes) = bank_manifest();
    assert_eq!(m.id.as_str(), BANK_ID);
    assert_eq!(m.content_id(), m.id, "the content still hashes to the id");
    assert_eq!(m.content_id(), BankId::from_stored(BANK_ID));
    // The snapshot folder is named by the same id.
    let folders: Vec<String> = std::fs::read_dir(old_store().join("banks/fx"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n != "tags")
        .collect();
    assert_eq!(folders, vec![m.content_id().to_string()]);
    // The typed fields read what the strings said.
    assert_eq!(m.name, "fx");
    assert_eq!(m.protocol, Protocol::Honest);
    assert_eq!(m.selection.protocol, Protocol::Honest);
    assert_eq!(m.alignment, Alignment::Next);
    assert_eq!(m.selection.alignment, Alignment::Next);
    assert_eq!(m.encoder_id.as_str(), "enc-dcec31a315b2cc6c");
    assert_eq!(m.selection.encoder_id, m.encoder_id);
    assert!(old_store()
        .join(format!("encoders/{}.json", m.encoder_id))
        .exists());
    assert_eq!(
        (m.splits.train.len(), m.splits.val.len()),
        (m.counts.train_episodes, m.counts.val_episodes)
    );
    assert_eq!(
        m.splits.train[0].as_str(),
        "0ff414f584cfee905d062d2535306638"
    );
    assert_rewrites_to(&m, &bytes, "the bank manifest");
}

#[test]
fn the_tag_record_keeps_its_bytes() {
    let bytes = read("banks/fx/tags/latest/000000000001.json");
    let rec: TagRecord = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(rec.seq, 1);
    assert_eq!(rec.bank_id.as_str(), BANK_ID);
    assert_eq!(rec.bank_id, bank_manifest().0.id);
    assert_rewrites_to(&rec, &bytes, "the tag record");
}

#[test]
fn the_run_manifest_keeps_its_ids_and_its_bytes() {
    let bytes = read(&format!("runs/{RUN_ID}/manifest.json"));
    let run: RunManifest = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(run.id, RunId::from_stored(RUN_ID));
    let (m, _) = bank_manifest();
    assert_eq!(run.bank.id, m.id);
    assert_eq!(run.bank.protocol, m.protocol);
    assert_eq!(run.bank.encoder_id, m.encoder_id);
    assert_eq!(run.bank.alignment, m.alignment);
    assert_eq!(run.bank.tables, m.lineage.tables);
    // Every file it lists is in the folder, unchanged.
    for (name, sha) in &run.files {
        assert_eq!(
            &sha256_hex(&read(&format!("runs/{RUN_ID}/{name}"))),
            sha,
            "{name}"
        );
    }
    assert_rewrites_to(&run, &bytes, "the run manifest");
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

#[tokio::test]
async fn the_old_store_resolves_loads_and_lists_the_same_ids() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("store");
    copy_tree(&old_store(), &root);
    let store = Store::open(root.to_str().unwrap()).unwrap();

    for reference in ["fx", "fx@latest", "fx@ff295f9a", &format!("fx@{BANK_ID}")] {
        assert_eq!(
            resolve(&store, reference).await.unwrap().id,
            BANK_ID,
            "{reference}"
        );
    }
    // Loading verifies the payload's sha256 and the manifest's content id.
    let bank = load_ref(&store, "fx").await.unwrap();
    assert_eq!(bank.manifest, bank_manifest().0);
    assert_eq!(bank.payload.len(), bank.manifest.payload.rows);

    let catalog = store.bank_catalog().await.unwrap();
    assert_eq!(catalog.len(), 1);
    assert_eq!(catalog[0].manifest.id.as_str(), BANK_ID);
    assert_eq!(catalog[0].tags, vec!["latest".to_string()]);
    let head = store.tag_head("fx", "latest").await.unwrap().unwrap();
    assert_eq!(head.bank_id.as_str(), BANK_ID);

    let runs = store.run_manifests().await.unwrap();
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0].id.as_str(), RUN_ID);
    assert_eq!(runs[0].bank.id.as_str(), BANK_ID);
}
