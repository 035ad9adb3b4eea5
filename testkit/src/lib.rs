//! Fixtures shared by the library tests of the stages from the bank up (bank,
//! features and sim stage tests hosted here, train, service): temporary stores
//! built by the stage libraries themselves, as far as a test needs (synthetic
//! demos → ingest → built-in features → statistics → bank).
#![warn(missing_docs)]

use raid_bank::build_bank;
use raid_features::{featurise, BuiltinEncoder, FeatureOptions};
use raid_ingest::synth::{write_dataset, SynthOptions, DATASET};
use raid_ingest::{ingest_paths, IngestOptions, LiberoReader};
use raid_schemas::bank::Selection;
use raid_schemas::ids::EncoderId;
use raid_schemas::{Alignment, BankManifest, Protocol};
use raid_store::Store;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// 2 tasks x 3 synthetic demos of 8-10 steps (32 px) from `seed`, to be written
/// wherever a fixture puts them.
pub fn small_synth(seed: u64) -> SynthOptions {
    SynthOptions {
        out: PathBuf::new(),
        tasks: 2,
        demos: 3,
        min_steps: 8,
        max_steps: 10,
        image_size: 32,
        seed,
        ..Default::default()
    }
}

/// The store under `root/store` with the synthetic demos `synth` (written under
/// `root/synth` on the first call; `synth.out` is ignored) ingested by the ingest
/// library; every file must ingest. Later calls find them in the store already.
pub async fn ingested_store(root: &Path, synth: SynthOptions) -> Store {
    let data = root.join("synth");
    if !data.exists() {
        write_dataset(&SynthOptions {
            out: data.clone(),
            ..synth
        })
        .expect("synthetic demos");
    }
    let store = Store::open(root.join("store").to_str().expect("utf-8 path")).expect("store");
    let report = ingest_paths(
        &store,
        Arc::new(LiberoReader),
        &[data],
        &IngestOptions::default(),
    )
    .await
    .expect("ingest");
    assert_eq!(report.failed(), 0, "{}", report.summary());
    store
}

/// A store of [`ingested_store`] whose every step has its built-in feature of
/// `camera`, and every episode its statistics.
pub struct Featurised {
    /// The store under `root/store`.
    pub store: Store,
    /// The built-in encoder's id.
    pub encoder_id: EncoderId,
    /// Episodes that got their statistics in this call (all of them on the first).
    pub stats_added: usize,
}

/// [`ingested_store`], then the built-in features of `camera` (by the features
/// library, to the last step) and the statistics of the episodes without them.
pub async fn featurised_store(root: &Path, synth: SynthOptions, camera: &str) -> Featurised {
    let store = ingested_store(root, synth).await;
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
    assert_eq!(features.remaining, 0, "every step featurised");
    let stats_added = raid_stats::fill_missing(&store).await.expect("statistics");
    Featurised {
        store,
        encoder_id: EncoderId::from_stored(&features.encoder.id.to_string()),
        stats_added,
    }
}

/// The store under `root/store` with bank `bank` (honest, next-step alignment) over
/// [`small_synth`] demos and their built-in features of `camera`; returns the store
/// and the bank's manifest. Calls with other cameras or bank names add to the same
/// store.
pub async fn store_with_bank(root: &Path, camera: &str, bank: &str) -> (Store, BankManifest) {
    let prepared = featurised_store(root, small_synth(6), camera).await;
    let sel = Selection {
        dataset: DATASET.into(),
        encoder_id: prepared.encoder_id,
        camera: camera.into(),
        tasks: None,
        demos_per_task: None,
        demos: None,
        val_fraction: 0.2,
        seed: 0,
        alignment: Alignment::Next,
        protocol: Protocol::Honest,
    };
    let built = build_bank(&prepared.store, bank, sel).await.expect("bank");
    (prepared.store, built.manifest)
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
