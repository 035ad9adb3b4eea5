//! The training stage driven as a library, without the binary: `train_run` of a
//! tiny RAID head on a bank that the ingest, features, stats and bank libraries
//! built in a temporary store.

use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::{RUNS_DIR, RUN_MANIFEST};
use raid_schemas::{BankManifest, Protocol};
use raid_store::Store;
use raid_train::forward::{
    train_forward_run, ForwardConfig, ForwardModel, FORWARD, FORWARD_CHECKPOINT,
};
use raid_train::run::files;
use raid_train::{train_run, ModelKind, TrainConfig};
use std::path::Path;

/// The shared fixture: bank `fx` over synthetic demos with built-in features.
async fn store_with_bank(root: &Path) -> (Store, BankManifest) {
    raid_testkit::store_with_bank(root, "agentview", "fx").await
}

#[tokio::test]
async fn train_run_pins_the_bank_and_lists_files_that_exist() {
    let dir = tempfile::tempdir().unwrap();
    let (store, bank) = store_with_bank(dir.path()).await;
    let config = TrainConfig {
        model: ModelKind::Raid,
        epochs: 2,
        batch: 16,
        hidden: 32,
        attn_dim: 16,
        ..Default::default()
    };
    let report = train_run(&store, "fx", &config, false).await.unwrap();
    let m = &report.manifest;

    // The run pins the snapshot `fx` resolved to, not the name.
    assert_eq!(m.bank.reference, "fx");
    assert_eq!(m.bank.name, "fx");
    assert_eq!(m.bank.id, bank.id);
    assert_eq!(m.bank.protocol, Protocol::Honest);
    assert_eq!(m.bank.encoder_id, bank.encoder_id);
    assert_eq!(m.model, "raid");
    assert_eq!(m.config, serde_json::to_value(&config).unwrap());

    // Finite metrics of both epochs, over the bank's transitions.
    let x = &m.metrics;
    assert_eq!(x.epochs, 2);
    assert!((1..=2).contains(&x.best_epoch), "{x:?}");
    assert_eq!(x.val_mse_per_dim.len(), 7);
    assert!(
        [x.best_val_mse, x.final_train_mse, x.final_val_mse]
            .iter()
            .chain(&x.val_mse_per_dim)
            .all(|v| v.is_finite() && *v >= 0.0),
        "{x:?}"
    );
    assert_eq!(x.train_transitions, bank.counts.train_transitions);
    assert_eq!(x.val_transitions, bank.counts.val_transitions);
    // Honest retrieval: no validation neighbour, never the query's own episode.
    assert_eq!(m.retrieval.val.from_val + m.retrieval.train.from_val, 0);
    assert_eq!(m.retrieval.train.from_own_episode, 0);
    assert_eq!(m.retrieval.val.queries, x.val_transitions);

    // Every file the manifest lists is in the run folder, with its hash.
    let run_dir = dir
        .path()
        .join("store")
        .join(RUNS_DIR)
        .join(m.id.to_string());
    for name in [
        files::CHECKPOINT,
        files::CURVES,
        files::LOSS_PNG,
        files::PER_DIM_PNG,
        files::TRANSITIONS_PNG,
    ] {
        assert!(
            m.files.contains_key(name),
            "{name} not listed: {:?}",
            m.files
        );
    }
    for (name, sha) in &m.files {
        let bytes = std::fs::read(run_dir.join(name))
            .unwrap_or_else(|e| panic!("{}: {e}", run_dir.join(name).display()));
        assert_eq!(&sha256_hex(&bytes), sha, "{name}");
    }
    assert!(run_dir.join(RUN_MANIFEST).is_file());

    // The store lists the run with the manifest returned.
    let listed = store.run_manifests().await.unwrap();
    assert_eq!(listed.len(), 1);
    assert_eq!(listed[0], *m);
}

#[tokio::test]
async fn a_forward_model_is_a_run_that_loads_back_and_predicts_next_features() {
    let dir = tempfile::tempdir().unwrap();
    let (store, bank) = store_with_bank(dir.path()).await;
    let config = ForwardConfig {
        epochs: 30,
        batch: 16,
        hidden: 32,
        ..Default::default()
    };
    let report = train_forward_run(&store, "fx", &config).await.unwrap();
    let m = &report.manifest;
    assert_eq!(m.model, FORWARD);
    assert_eq!(m.bank.id, bank.id);
    assert_eq!(m.metrics.epochs, 30);
    assert!(m.metrics.best_val_mse.is_finite() && report.copy_val_mse.is_finite());
    // Training lowers the training loss.
    let curves: serde_json::Value = serde_json::from_slice(
        &std::fs::read(
            dir.path()
                .join("store")
                .join(RUNS_DIR)
                .join(m.id.to_string())
                .join("curves.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let train_mse = |i: usize| curves[i]["train_mse"].as_f64().unwrap();
    assert!(train_mse(29) < train_mse(0), "{curves}");
    assert!(m.files.contains_key(FORWARD_CHECKPOINT));
    let model = ForwardModel::load(&store, m.id.as_str()).await.unwrap();
    assert_eq!(model.encoder_id(), bank.encoder_id.as_str());
    let d = model.feat_dim();
    let next = model.predict(&vec![0.1; 2 * d]).unwrap();
    assert_eq!(next.len(), 2 * d);
    assert!(next.iter().all(|v| v.is_finite()));
    // A head run is not a forward model.
    let head = train_run(
        &store,
        "fx",
        &TrainConfig {
            model: ModelKind::Knn,
            ..Default::default()
        },
        false,
    )
    .await
    .unwrap();
    let err = ForwardModel::load(&store, head.manifest.id.as_str())
        .await
        .unwrap_err();
    assert!(err.to_string().contains("not a forward model"), "{err}");
}
