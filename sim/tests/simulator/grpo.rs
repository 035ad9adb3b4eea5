//! GRPO in the real LIBERO simulator, driven as a library, on a tiny RAID run
//! (trained by the stage libraries on a synthetic bank: the machinery is what is
//! tested — resume, reproducibility, faults, crashes, refusals — not the learning).

use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::RUNS_DIR;
use raid_schemas::RunManifest;
use raid_sim::eval::{evaluate, EvalError, EvalOptions};
use raid_sim::grpo::files::{self, current_file};
use raid_sim::grpo::{
    grpo, GrpoConfig, GrpoError, GrpoOptions, RewardKind, UpdateRecord, TORCH_THREADS,
};
use raid_sim::Timeouts;
use raid_store::Store;
use raid_train::checkpoint::Checkpoint;
use raid_train::{train_run, ModelKind, TrainConfig};
use std::path::{Path, PathBuf};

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
            render: raid_sim::render::RenderChoice::Auto,
        },
        workers: 2,
        python: raid_testkit::sim_python(),
        worker_env: Vec::new(),
        timeouts: Timeouts::default(),
        resume: None,
        progress: false,
    }
}

fn run_folder(root: &Path, run: &str) -> PathBuf {
    root.join("store").join(RUNS_DIR).join(run)
}

/// File `name` of the checkpoint generation manifest `m` lists.
fn file(root: &Path, m: &RunManifest, name: &str) -> Vec<u8> {
    let key = current_file(m, name).unwrap();
    std::fs::read(run_folder(root, m.id.as_str()).join(key)).unwrap()
}

/// The tensors of file `name` of the generation `m` lists.
fn tensors(root: &Path, m: &RunManifest, name: &str) -> raid_train::checkpoint::Tensors {
    Checkpoint::from_bytes(&file(root, m, name), name)
        .unwrap()
        .tensors
}

/// What the run folder holds at its top, sorted.
fn folder_entries(root: &Path, run: &str) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(run_folder(root, run))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// One episode from init state `init_state` (the runs' updates trained on 0 and 1).
fn one_episode(run: &str, init_state: usize) -> EvalOptions {
    EvalOptions {
        tasks: vec![0],
        init_states: vec![init_state],
        max_steps: 5,
        workers: 1,
        image_size: 64,
        ..EvalOptions::for_run(run, raid_testkit::sim_python())
    }
}

/// The files of the run folder that are not as manifest `m` lists them (absent
/// from it, or with other bytes), by path inside the folder.
fn unlisted_files(root: &Path, m: &RunManifest) -> Vec<String> {
    let folder = run_folder(root, m.id.as_str());
    let mut out = Vec::new();
    let mut todo = vec![folder.clone()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(d).unwrap() {
            let path = e.unwrap().path();
            if path.is_dir() {
                todo.push(path);
                continue;
            }
            let key = path.strip_prefix(&folder).unwrap().to_string_lossy();
            let sha = sha256_hex(&std::fs::read(&path).unwrap());
            if key != "manifest.json" && m.files.get(key.as_ref()) != Some(&sha) {
                out.push(key.into_owned());
            }
        }
    }
    out.sort();
    out
}

async fn evaluate_one_episode(store: &Store, run: &str) -> raid_sim::eval::EvalReport {
    evaluate(store, &one_episode(run, 2)).await.unwrap()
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
            sha256_hex(&file(dir.path(), &whole.manifest, name)),
            sha256_hex(&file(dir.path(), &resumed.manifest, name)),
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
        assert!(
            w.files.contains_key(&current_file(w, name).unwrap()),
            "{name}"
        );
    }
    // Each folder holds its manifest and its current generation only (the resumed
    // run wrote two: the first was removed once the second's manifest was in).
    assert_eq!(
        folder_entries(dir.path(), w.id.as_str()),
        ["gen-000001", "manifest.json"]
    );
    assert_eq!(
        folder_entries(dir.path(), r.id.as_str()),
        ["gen-000002", "manifest.json"]
    );
    assert_eq!(w.timing.torch_threads, i64::from(TORCH_THREADS));
    assert_eq!(TORCH_THREADS, 1);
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
    let report = evaluate_one_episode(&store, w.id.as_str()).await;
    assert_eq!(report.manifest.subject.run_id, w.id);
    assert_eq!(report.manifest.episodes.len(), 1);
    // ... but not from an init state its updates trained on, unless allowed.
    let err = evaluate(&store, &one_episode(w.id.as_str(), 1))
        .await
        .unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, EvalError::Seen(_)), "{text}");
    assert!(
        text.contains(&format!("init state 1: GRPO run {}, update", w.id)),
        "{text}"
    );
    let mut allowed = one_episode(w.id.as_str(), 1);
    allowed.allow_seen_init_states = true;
    let m = evaluate(&store, &allowed).await.unwrap().manifest;
    assert!(m.allow_seen_init_states);
    assert_eq!(
        (m.seen_init_states.len(), m.seen_init_states[0].init_state),
        (1, 1)
    );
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

#[tokio::test(flavor = "multi_thread")]
async fn the_best_checkpoints_hold_the_weights_that_earned_their_score() {
    let dir = tempfile::tempdir().unwrap();
    let (store, raid, _) = store_with_runs(dir.path()).await;
    let one = grpo(&store, &options(&raid, 1)).await.unwrap();
    let g = one.manifest.grpo.as_ref().unwrap();
    assert_eq!((g.best_reward_update, g.best_success_update), (1, 1));
    // Update 1's rollouts acted with the initial weights: those earned its scores.
    let initial = store.run_manifest(&raid).await.unwrap().unwrap();
    let initial = tensors(dir.path(), &initial, files::BEST_REWARD);
    let m = &one.manifest;
    assert!(tensors(dir.path(), m, files::BEST_REWARD) == initial);
    assert!(tensors(dir.path(), m, files::BEST_SUCCESS) == initial);
    // `last` is after the step (what a resume continues from).
    assert!(tensors(dir.path(), m, files::LAST) != initial);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_resume_after_only_skipped_updates_makes_the_first_real_update_best() {
    let dir = tempfile::tempdir().unwrap();
    let (store, raid, _) = store_with_runs(dir.path()).await;
    let mut opts = options(&raid, 1);
    opts.workers = 1;
    opts.worker_env = vec![("RAIDSIM_WORKER_FAULT".into(), "crash_at_step:3".into())];
    let first = grpo(&store, &opts).await.unwrap();
    assert!(first.log[0].skipped.is_some());
    let mut more = options(&raid, 2);
    more.resume = Some(first.manifest.id.to_string());
    let resumed = grpo(&store, &more).await.unwrap();
    let u = &resumed.log[1];
    assert!(u.skipped.is_none());
    // The shaped reward of these short rollouts is below 0: it still is the best,
    // as in an uninterrupted run (no update before it ran).
    assert!(u.mean_reward < 0.0, "{}", u.mean_reward);
    let g = resumed.manifest.grpo.as_ref().unwrap();
    assert_eq!(
        (g.best_reward_update, g.best_mean_reward),
        (2, u.mean_reward)
    );
    assert_eq!((g.best_success_update, g.updates_skipped), (2, 1));
}

/// What the crash test's child process reads: the store, the RAID run, the GRPO
/// run it resumes.
const CHILD_STORE: &str = "RAIDSIM_TEST_GRPO_STORE";
const CHILD_RAID: &str = "RAIDSIM_TEST_GRPO_RAID";
const CHILD_RESUME: &str = "RAIDSIM_TEST_GRPO_RESUME";

/// The child of the crash test (run by it, in a process of its own, with the
/// fault hook set): resumes a run to 2 updates. Does nothing otherwise.
#[tokio::test(flavor = "multi_thread")]
#[ignore = "run by a_crash_between_a_checkpoints_files_and_its_manifest_keeps_the_previous_one"]
async fn crash_child_resumes_the_run_its_environment_names() {
    let var = |k| std::env::var(k).ok();
    let (Some(root), Some(raid), Some(id)) = (var(CHILD_STORE), var(CHILD_RAID), var(CHILD_RESUME))
    else {
        return;
    };
    let store = Store::open(&root).unwrap();
    let mut opts = options(&raid, 2);
    opts.resume = Some(id);
    grpo(&store, &opts).await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_crash_between_a_checkpoints_files_and_its_manifest_keeps_the_previous_one() {
    let dir = tempfile::tempdir().unwrap();
    let (store, raid, _) = store_with_runs(dir.path()).await;
    let first = grpo(&store, &options(&raid, 1)).await.unwrap();
    let id = first.manifest.id.to_string();
    // A second process resumes it and dies after generation 2's files, before
    // the manifest that would make them current.
    let point = raid_store::fault::GRPO_BEFORE_MANIFEST;
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "grpo::crash_child_resumes_the_run_its_environment_names",
            "--exact",
            "--ignored",
            "--nocapture",
        ])
        .env(raid_store::fault::ABORT_ENV, point)
        .env(CHILD_STORE, dir.path().join("store"))
        .env(CHILD_RAID, &raid)
        .env(CHILD_RESUME, &id)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains(&format!("{point}: aborting")),
        "the child was to abort at {point} (is `fault-injection` on?): {}\n{stderr}",
        out.status
    );
    let on_disk = store.run_manifest(&id).await.unwrap().unwrap();
    assert_eq!(
        on_disk.files, first.manifest.files,
        "the manifest is the old one"
    );
    assert_eq!(on_disk.grpo.as_ref().unwrap().updates_done, 1);
    let unlisted = unlisted_files(dir.path(), &on_disk);
    assert!(
        unlisted.iter().any(|f| f.ends_with(files::LAST)),
        "the crash came after the new files: {unlisted:?}"
    );
    // The previous generation is whole: `raidstore eval` takes it ...
    let report = evaluate_one_episode(&store, &id).await;
    assert_eq!(report.manifest.subject.run_id.as_str(), id);
    // ... and a resume continues from it, replacing the orphaned files.
    let mut more = options(&raid, 2);
    more.resume = Some(id.clone());
    let resumed = grpo(&store, &more).await.unwrap();
    assert_eq!(resumed.log.len(), 2);
    assert_eq!(timeless(&resumed.log[..1]), timeless(&first.log));
    assert_eq!(
        folder_entries(dir.path(), &id),
        ["gen-000002", "manifest.json"]
    );
    assert!(unlisted_files(dir.path(), &resumed.manifest).is_empty());
    assert_eq!(
        file(dir.path(), &resumed.manifest, files::LOG),
        serde_json::to_vec_pretty(&resumed.log).unwrap()
    );
}
