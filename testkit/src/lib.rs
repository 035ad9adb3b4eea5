//! Fixtures shared by the library tests of the stages above the bank (train,
//! sim): a temporary store with a small bank, built by the stage libraries
//! themselves (synthetic demos → ingest → built-in features → statistics → bank).
#![warn(missing_docs)]

use raid_bank::build_bank;
use raid_features::{featurise, BuiltinEncoder, FeatureOptions};
use raid_ingest::synth::{write_dataset, SynthOptions, DATASET};
use raid_ingest::{ingest_paths, IngestOptions, LiberoReader};
use raid_schemas::bank::Selection;
use raid_schemas::ids::EncoderId;
use raid_schemas::{Alignment, BankManifest, Protocol};
use raid_store::Store;
use std::path::Path;
use std::sync::Arc;

/// The store under `root/store` with bank `bank` (honest, next-step alignment) over
/// 2 tasks x 3 synthetic demos of 8-10 steps (32 px) and their built-in features
/// of `camera`; returns the store and the bank's manifest. Calls with other
/// cameras or bank names add to the same store.
pub async fn store_with_bank(root: &Path, camera: &str, bank: &str) -> (Store, BankManifest) {
    let data = root.join("synth");
    if !data.exists() {
        write_dataset(&SynthOptions {
            out: data.clone(),
            tasks: 2,
            demos: 3,
            min_steps: 8,
            max_steps: 10,
            image_size: 32,
            seed: 6,
        })
        .expect("synthetic demos");
    }
    let store = Store::open(root.join("store").to_str().expect("utf-8 path")).expect("store");
    ingest_paths(
        &store,
        Arc::new(LiberoReader),
        &[data],
        &IngestOptions::default(),
    )
    .await
    .expect("ingest");
    let opts = FeatureOptions {
        batch: 32,
        commit_every: 4096,
        limit: None,
        progress: false,
        ..Default::default()
    };
    let features = featurise(&store, Box::new(BuiltinEncoder::new(camera)), None, &opts)
        .await
        .expect("features");
    raid_stats::fill_missing(&store).await.expect("statistics");
    let sel = Selection {
        dataset: DATASET.into(),
        encoder_id: EncoderId::from_stored(&features.encoder.id.to_string()),
        camera: camera.into(),
        tasks: None,
        demos_per_task: None,
        demos: None,
        val_fraction: 0.2,
        seed: 0,
        alignment: Alignment::Next,
        protocol: Protocol::Honest,
    };
    let built = build_bank(&store, bank, sel).await.expect("bank");
    (store, built.manifest)
}

/// The simulator venv's Python (`make setup` installs it), checked to exist.
pub fn sim_python() -> std::path::PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-sim/bin/python");
    assert!(
        p.exists(),
        "{} missing: run `make setup` (it installs the simulator)",
        p.display()
    );
    p
}
