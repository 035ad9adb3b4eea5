//! GRPO in the real LIBERO simulator, driven as a library, on a tiny RAID run
//! (trained by the stage libraries on a synthetic bank: the machinery is what is
//! tested — resume, reproducibility, faults, refusals — not the learning).

use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::RUNS_DIR;
use raid_sim::eval::{evaluate, EvalOptions};
use raid_sim::grpo::job::files;
use raid_sim::grpo::{grpo, GrpoConfig, GrpoError, GrpoOptions, RewardKind, UpdateRecord};
use raid_sim::Timeouts;
use raid_store::Store;
use raid_train::{train_run, ModelKind, TrainConfig};
use std::path::Path;

async fn store_with_runs(root: &Path) -> (Store, String, String) {
    let (store, _) = raid_testkit::store_with_bank(root, "agentview", "fx").await;
    let train = |model| TrainConfig {
        model,
        epochs: 2,
        batch: 16,
        hidden: 32,
        attn_dim: 16,
        ..Default::default()
    };
    let raid = train_run(&store, "fx", &train(ModelKind::Raid), false)
        .await
        .unwrap();
    let direct = train_run(&store, "fx", &train(ModelKind::Direct), false)
        .await
        .unwrap();
    (
        store,
        raid.manifest.id.to_string(),
        direct.manifest.id.to_string(),
    )
}

fn options(run: &str, updates: usize) -> GrpoOptions {
    GrpoOptions {
        config: GrpoConfig {
            run: run.into(),
            suite: "libero_spatial".into(),
            task: 0,
            group: 2,
            updates,
            horizon: 12,
            beta: 0.08,
            lr: 1e-3,
            grad_clip: 0.5,
            reward: RewardKind::Shaped,
            init_states: vec![0, 1],
            seed: 7,
            image_size: 64,
            checkpoint_every: 10,
        },
        workers: 2,
        python: raid_testkit::sim_python(),
        worker_env: Vec::new(),
        timeouts: Timeouts::default(),
        resume: None,
        progress: false,
    }
}

fn file(root: &Path, run: &str, name: &str) -> Vec<u8> {
    std::fs::read(root.join("store").join(RUNS_DIR).join(run).join(name)).unwrap()
}

/// The log without wall times (which differ run to run).
fn timeless(log: &[UpdateRecord]) -> Vec<UpdateRecord> {
    log.iter()
        .cloned()
        .map(|mut r| {
            r.seconds = 0.0;
            r
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn four_updates_equal_two_plus_a_two_update_resume_and_eval_takes_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let (store, raid, _) = store_with_runs(dir.path()).await;
    let whole = grpo(&store, &options(&raid, 4)).await.unwrap();
    let first = grpo(&store, &options(&raid, 2)).await.unwrap();
    let mut more = options(&raid, 4);
    more.resume = Some(first.manifest.id.to_string());
    let resumed = grpo(&store, &more).await.unwrap();
    assert_eq!(resumed.manifest.id, first.manifest.id, "resumed in place");
    assert_eq!(resumed.log.len(), 4);
    // The same seed, the same per-update log; the same weights, bit for bit.
    assert_eq!(timeless(&whole.log), timeless(&resumed.log));
    for name in [
        files::LAST,
        files::BEST_REWARD,
        files::BEST_SUCCESS,
        files::OPTIMIZER,
    ] {
        assert_eq!(
            sha256_hex(&file(dir.path(), whole.manifest.id.as_str(), name)),
            sha256_hex(&file(dir.path(), resumed.manifest.id.as_str(), name)),
            "{name}"
        );
    }
    let (w, r) = (&whole.manifest, &resumed.manifest);
    assert_eq!(w.kind, "grpo");
    assert_eq!(w.grpo.as_ref().unwrap().updates_done, 4);
    assert_eq!(w.bank.id, r.bank.id);
    for name in [
        files::REWARD_PNG,
        files::SUCCESS_PNG,
        files::KL_PNG,
        files::LOG,
    ] {
        assert!(w.files.contains_key(name), "{name}");
    }
    // Every update moved the policy a little and stayed near the reference.
    assert!(whole
        .log
        .iter()
        .all(|u| u.skipped.is_none() && u.kl >= 0.0 && u.returns.len() == 2));
    assert!(whole.log[3]
        .log_std
        .iter()
        .all(|v| (-3.0..=0.0).contains(v)));
    // `raidstore eval` takes a GRPO run like any other.
    let report = evaluate(
        &store,
        &EvalOptions {
            tasks: vec![0],
            init_states: vec![0],
            max_steps: 5,
            workers: 1,
            image_size: 64,
            ..EvalOptions::for_run(w.id.as_str(), raid_testkit::sim_python())
        },
    )
    .await
    .unwrap();
    assert_eq!(report.manifest.subject.run_id, w.id);
    assert_eq!(report.manifest.episodes.len(), 1);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_worker_that_dies_in_every_rollout_skips_the_update_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let (store, raid, _) = store_with_runs(dir.path()).await;
    let mut opts = options(&raid, 1);
    opts.workers = 1;
    opts.worker_env = vec![("RAIDSIM_WORKER_FAULT".into(), "crash_at_step:3".into())];
    let report = grpo(&store, &opts).await.unwrap();
    let u = &report.log[0];
    let reason = u.skipped.as_deref().expect("skipped");
    assert!(
        reason.contains("failed twice") && reason.contains("died"),
        "{reason}"
    );
    assert_eq!(report.manifest.grpo.as_ref().unwrap().updates_skipped, 1);
    assert!(store
        .run_manifest(report.manifest.id.as_str())
        .await
        .unwrap()
        .is_some());
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_runs_resumes_and_tasks_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let (store, raid, direct) = store_with_runs(dir.path()).await;
    let err = grpo(&store, &options(&direct, 1)).await.unwrap_err();
    assert!(
        matches!(err, GrpoError::NoLogStd(ref m) if m == "direct"),
        "{err}"
    );
    let mut unknown = options(&raid, 1);
    unknown.config.task = 42;
    let err = grpo(&store, &unknown).await.unwrap_err();
    assert!(err.to_string().contains("task 42"), "{err}");
    let first = grpo(&store, &options(&raid, 1)).await.unwrap();
    let mut other = options(&raid, 2);
    other.config.beta = 0.04;
    other.resume = Some(first.manifest.id.to_string());
    let err = grpo(&store, &other).await.unwrap_err().to_string();
    assert!(err.contains("beta: 0.08 (saved) vs 0.04 (now)"), "{err}");
    let runs = store.run_manifests().await.unwrap();
    assert_eq!(runs.iter().filter(|m| m.kind == "grpo").count(), 1);
}
