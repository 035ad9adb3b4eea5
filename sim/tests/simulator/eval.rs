//! Closed-loop evaluation in the real LIBERO simulator, driven as a library: a
//! run trained (by the stage libraries) on a small bank is deployed with the
//! built-in encoder, the kNN world model and the bank's retrieval.
//!
//! The bank is built from synthetic demos so the fixture takes seconds; the
//! simulator, the worker and the policy path are the real ones. What is tested
//! is the machinery (determinism, faults, refusals, files), not the success rate.

use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::{RUNS_DIR, RUN_MANIFEST};
use raid_sim::error::PolicyError;
use raid_sim::eval::{evaluate, EvalError, EvalOptions};
use raid_sim::world::WorldModel;
use raid_sim::EnvError;
use raid_store::Store;
use raid_train::forward::{train_forward_run, ForwardConfig};
use raid_train::{train_run, ModelKind, TrainConfig};
use std::path::{Path, PathBuf};
use std::time::Duration;

fn libero_python() -> PathBuf {
    raid_testkit::sim_python()
}

/// A store with bank `bank` over synthetic demos (built-in features of `camera`)
/// and a tiny RAID run on it; returns the store and the run id.
async fn store_with_run(root: &Path, camera: &str, bank: &str) -> (Store, String) {
    let (store, _) = raid_testkit::store_with_bank(root, camera, bank).await;
    let config = TrainConfig {
        model: ModelKind::Raid,
        epochs: 2,
        batch: 16,
        hidden: 32,
        attn_dim: 16,
        ..Default::default()
    };
    let run = train_run(&store, bank, &config, false).await.unwrap();
    (store, run.manifest.id.to_string())
}

fn options(run: &str, init_states: Vec<usize>, max_steps: usize) -> EvalOptions {
    EvalOptions {
        tasks: vec![0],
        init_states,
        max_steps,
        workers: 1,
        image_size: 64,
        ..EvalOptions::for_run(run, libero_python())
    }
}

/// Actions of every episode, from the eval's `episodes.json`.
fn actions_of(root: &Path, eval_id: &str) -> serde_json::Value {
    let path = root
        .join("store")
        .join(RUNS_DIR)
        .join(eval_id)
        .join("episodes.json");
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn two_evals_act_identically_and_write_whole_folders() {
    let dir = tempfile::tempdir().unwrap();
    let (store, run) = store_with_run(dir.path(), "agentview", "fx").await;
    let mut opts = options(&run, vec![0], 12);
    opts.video = true;
    let a = evaluate(&store, &opts).await.unwrap();
    // The second eval runs init state 1 first, in the same worker: an episode
    // must not depend on the one before it.
    let mut after_another = opts.clone();
    after_another.init_states = vec![1, 0];
    let b = evaluate(&store, &after_another).await.unwrap();
    let (ma, mb) = (&a.manifest, &b.manifest);
    assert_ne!(ma.id, mb.id);
    assert_eq!(ma.episodes.len(), 1);
    assert_eq!(mb.episodes.len(), 2);
    let e = &ma.episodes[0];
    assert!(e.failure.is_none(), "{e:?}");
    assert!(e.success || e.steps == 12, "{e:?}");
    // Same run, bank, seed and init state: the same actions, step by step.
    assert_eq!(ma.episodes[0], mb.episodes[1]);
    let (xa, xb) = (
        actions_of(dir.path(), ma.id.as_str()),
        actions_of(dir.path(), mb.id.as_str()),
    );
    assert_eq!(xa[0], xb[1]);
    let steps = xa[0]["actions"].as_array().unwrap();
    assert_eq!(steps.len(), e.steps);
    assert!(steps
        .iter()
        .flat_map(|a| a.as_array().unwrap())
        .all(|v| (-1.0..=1.0).contains(&v.as_f64().unwrap())));
    // Provenance and numbers.
    assert_eq!(ma.subject.run_id.as_str(), run);
    assert_eq!(ma.subject.world_model, "knn");
    assert_eq!(ma.tasks.len(), 1);
    let t = &ma.tasks[0];
    assert!(t.wilson_low <= t.success_rate && t.success_rate <= t.wilson_high);
    assert!(ma.timing.env_steps >= 10 + e.steps);
    assert!(ma.timing.policy_ms_mean > 0.0);
    assert!(ma.simulator.contains_key("mujoco"), "{:?}", ma.simulator);
    // Every listed file is there with its hash; the manifest is last and whole.
    let folder = dir.path().join("store").join(RUNS_DIR).join(ma.id.as_str());
    for name in ["episodes.json", "strip_task_0.png", "first_episode.gif"] {
        assert!(ma.files.contains_key(name), "{name}: {:?}", ma.files);
    }
    for (name, sha) in &ma.files {
        assert_eq!(&sha256_hex(&std::fs::read(folder.join(name)).unwrap()), sha);
    }
    assert!(folder.join(RUN_MANIFEST).is_file());
    // The store lists evaluations apart from training runs.
    assert_eq!(store.eval_manifests().await.unwrap().len(), 2);
    assert!(store
        .run_manifests()
        .await
        .unwrap()
        .iter()
        .all(|m| m.kind == "train"));
}

/// Kills the first LIBERO worker child of this process once it has lived `after`.
fn kill_worker_after(after: Duration) -> std::thread::JoinHandle<bool> {
    let me = std::process::id();
    std::thread::spawn(move || {
        let started = std::time::Instant::now();
        while started.elapsed() < Duration::from_secs(300) {
            for entry in std::fs::read_dir("/proc").unwrap().flatten() {
                let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
                    continue;
                };
                let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
                let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
                let ppid = stat
                    .rsplit(')')
                    .next()
                    .and_then(|s| s.split_whitespace().nth(1))
                    .and_then(|p| p.parse::<u32>().ok());
                if ppid == Some(me) && String::from_utf8_lossy(&cmd).contains("libero_worker.py") {
                    std::thread::sleep(after);
                    let _ = std::process::Command::new("kill")
                        .args(["-9", &pid.to_string()])
                        .status();
                    return true;
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        false
    })
}

#[tokio::test(flavor = "multi_thread")]
async fn a_worker_killed_mid_episode_reruns_that_episode_on_a_fresh_worker() {
    let dir = tempfile::tempdir().unwrap();
    let (store, run) = store_with_run(dir.path(), "agentview", "fx").await;
    // Env creation takes ~10 s, then warm-up and steps at ~0.1 s each: killed
    // 20 s in, the worker is mid-episode (or mid-reset: either way, episode 0).
    let killer = kill_worker_after(Duration::from_secs(20));
    let opts = options(&run, vec![0, 1], 200);
    let report = evaluate(&store, &opts).await.unwrap();
    assert!(killer.join().unwrap(), "no worker was found to kill");
    let eps = &report.manifest.episodes;
    assert_eq!(eps.len(), 2);
    assert_eq!(eps[0].reruns, 1, "{:?}", eps[0]);
    assert!(
        eps[0].failure.is_none(),
        "the rerun ran to an answer: {:?}",
        eps[0]
    );
    assert_eq!((eps[1].reruns, eps[1].failure.as_deref()), (0, None));
    assert_eq!(report.manifest.tasks[0].episodes, 2);
    assert_eq!(report.manifest.tasks[0].faulted, 0);
    // The rerun is the episode as an uninterrupted eval runs it.
    let calm = evaluate(&store, &options(&run, vec![0], 200))
        .await
        .unwrap();
    assert_eq!(
        calm.manifest.episodes[0].actions_sha256,
        eps[0].actions_sha256
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_worker_that_crashes_every_episode_is_rerun_once_and_left_out_of_the_rate() {
    let dir = tempfile::tempdir().unwrap();
    let (store, run) = store_with_run(dir.path(), "agentview", "fx").await;
    // With the latent forward model as the world model this time.
    let forward = train_forward_run(
        &store,
        "fx",
        &ForwardConfig {
            epochs: 2,
            hidden: 16,
            ..Default::default()
        },
    )
    .await
    .unwrap();
    let mut opts = options(&run, vec![0, 1], 50);
    opts.world_model = WorldModel::Forward(forward.manifest.id.to_string());
    opts.worker_env = vec![("RAIDSIM_WORKER_FAULT".into(), "crash_at_step:3".into())];
    let report = evaluate(&store, &opts).await.unwrap();
    for e in &report.manifest.episodes {
        assert!(
            e.failure.as_deref().is_some_and(|r| r.contains("died")),
            "{e:?}"
        );
        assert_eq!(e.reruns, 1, "each was run again once: {e:?}");
    }
    // Faulted twice: left out of the rate, counted apart, not failures.
    let task = &report.manifest.tasks[0];
    assert_eq!((task.episodes, task.faulted, task.successes), (0, 2, 0));
    assert!(report
        .summary()
        .contains("2 faulted twice and left out of the rate"));
    let listed = store.eval_manifests().await.unwrap();
    assert_eq!(listed.len(), 1);
    assert_eq!(
        listed[0].subject.world_model,
        format!("forward:{}", forward.manifest.id)
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_run_and_a_bank_of_different_encoders_are_refused_by_id() {
    let dir = tempfile::tempdir().unwrap();
    let (store, run) = store_with_run(dir.path(), "agentview", "fx").await;
    // A second bank in the same store, on the wrist camera's features.
    let (_, _) = store_with_run(dir.path(), "eye_in_hand", "wrist").await;
    let mut opts = options(&run, vec![0], 5);
    opts.bank = Some("wrist".into());
    let err = evaluate(&store, &opts).await.unwrap_err();
    match &err {
        EvalError::Policy(PolicyError::Mismatch {
            what,
            run_value,
            bank_value,
            ..
        }) => {
            assert_eq!(*what, "encoders");
            assert_ne!(run_value, bank_value);
            let text = err.to_string();
            assert!(
                text.contains(run_value) && text.contains(bank_value),
                "{text}"
            );
        }
        other => panic!("expected a mismatch, got {other}"),
    }
    assert!(store.eval_manifests().await.unwrap().is_empty());
}

#[tokio::test(flavor = "multi_thread")]
async fn unknown_tasks_and_init_states_out_of_range_stop_the_eval_with_no_folder() {
    let dir = tempfile::tempdir().unwrap();
    let (store, run) = store_with_run(dir.path(), "agentview", "fx").await;
    let mut opts = options(&run, vec![0], 5);
    opts.tasks = vec![42];
    let err = evaluate(&store, &opts).await.unwrap_err();
    assert!(
        matches!(err, EvalError::Env(EnvError::UnknownTask { .. })),
        "{err}"
    );
    let mut opts = options(&run, vec![50], 5);
    opts.tasks = vec![0];
    let err = evaluate(&store, &opts).await.unwrap_err();
    assert!(
        matches!(err, EvalError::Env(EnvError::InitStateOutOfRange { .. })),
        "{err}"
    );
    assert!(store.eval_manifests().await.unwrap().is_empty());
}
