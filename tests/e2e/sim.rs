//! The CI smoke on the real LIBERO simulator, through the binary: `sim collect`
//! makes scripted-expert demos and ingests them (re-ingesting the same files is a
//! no-op), a RAID run is trained on them, and `eval` runs it closed-loop for one
//! short episode, recording the rollout; `grpo` fine-tunes the run for 2 updates.

use crate::common::*;
use std::path::PathBuf;

fn sim_python() -> String {
    raid_testkit::sim_python().display().to_string()
}

fn ok_sim(store: &str, args: &[&str]) -> String {
    ok_sim_output(store, args).0
}

/// Standard output and standard error of a successful simulator command (per-episode
/// errors, which a tally only counts, are notes on standard error).
fn ok_sim_output(store: &str, args: &[&str]) -> (String, String) {
    let python = sim_python();
    let out = run_env(store, args, &[("RAIDSTORE_SIM_PYTHON", python.as_str())]);
    assert!(
        out.status.success(),
        "raidstore {args:?} failed:\n{}",
        stderr(&out)
    );
    let err = stderr(&out);
    (String::from_utf8(out.stdout).unwrap(), err)
}

#[test]
fn collect_train_and_evaluate_in_the_real_simulator() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let h5: PathBuf = dir.path().join("h5");
    let h5s = h5.display().to_string();

    // Two expert demos of task 0, both cameras at 64 px, into the store and DIR.
    let collect = |extra: &[&str]| {
        let mut args = vec![
            "sim",
            "collect",
            "--tasks",
            "0",
            "--episodes",
            "2",
            "--image-size",
            "64",
        ];
        args.extend_from_slice(extra);
        ok_sim_output(&store, &args)
    };
    let (out, err) = collect(&["--hdf5-out", &h5s]);
    assert!(out.contains("task  0: 2/2 solved"), "{out}\n{err}");
    assert!(out.contains("ingested 1 of 1 files"), "{out}");
    let rows = sql_json(
        &store,
        "SELECT dataset, source_format, task_index, count(*) AS n FROM episodes GROUP BY 1, 2, 3",
        &[],
    );
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert_eq!(rows[0]["dataset"], "libero_spatial_scripted");
    assert_eq!(rows[0]["source_format"], "sim");
    assert_eq!(rows[0]["task_index"], 0);
    assert_eq!(rows[0]["n"], 2);
    // Collecting the same rollouts again writes the same bytes: an ingest no-op.
    let (again, err) = collect(&[]);
    assert!(again.contains("1 already in the store"), "{again}\n{err}");
    // The files are the official layout: `ingest libero` reads them, and the same
    // bytes are already in the store.
    let again = ok(&store, &["ingest", "libero", &h5s]);
    assert!(again.contains("already ingested"), "{again}");
    let file = std::fs::read_dir(&h5)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    assert!(file.to_string_lossy().ends_with(
        "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate_demo.hdf5"
    ));
    let f = hdf5::File::open(&file).unwrap();
    let data = f.group("data").unwrap();
    let conv: hdf5::types::VarLenUnicode = data
        .attr("macros_image_convention")
        .unwrap()
        .read_scalar()
        .unwrap();
    assert_eq!(conv.as_str(), "opengl");
    let frames = data.dataset("demo_0/obs/eye_in_hand_rgb").unwrap();
    assert_eq!(&frames.shape()[1..], &[64, 64, 3]);

    // A run on them, then one closed-loop episode of 20 steps, recorded.
    ok(&store, &["features"]);
    ok(
        &store,
        &[
            "bank",
            "build",
            "scripted",
            "--dataset",
            "libero_spatial_scripted",
        ],
    );
    let run: serde_json::Value = serde_json::from_str(&ok(
        &store,
        &["train", "--bank", "scripted", "--epochs", "2", "--json"],
    ))
    .unwrap();
    let run_id = run["id"].as_str().unwrap();
    let out = ok_sim(
        &store,
        &[
            "eval",
            "--run",
            run_id,
            "--tasks",
            "0",
            "--episodes",
            "1",
            "--max-steps",
            "20",
            "--image-size",
            "64",
            "--workers",
            "1",
            "--record",
            "--json",
        ],
    );
    let json_end = out.rfind("\n}").map(|i| i + 2).unwrap_or(out.len());
    let eval: serde_json::Value = serde_json::from_str(&out[..json_end]).unwrap();
    assert_eq!(eval["kind"], "eval");
    assert_eq!(eval["subject"]["run_id"], run_id);
    let episodes = eval["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 1);
    assert!(episodes[0]["failure"].is_null(), "{eval}");
    assert!(episodes[0]["steps"].as_u64().unwrap() <= 20);
    let eval_id = eval["id"].as_str().unwrap();
    let folder = dir.path().join("store/runs").join(eval_id);
    assert!(folder.join("manifest.json").is_file());
    assert!(folder.join("strip_task_0.png").is_file());
    let rows = sql_json(&store, "SELECT eval_id, task, steps FROM evals", &[]);
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["eval_id"], eval_id);
    let recorded = sql_json(
        &store,
        &format!("SELECT count(*) AS n FROM episodes WHERE dataset = 'sim/{eval_id}' AND source_format = 'sim'"),
        &[],
    );
    assert_eq!(recorded[0]["n"], 1);

    // GRPO from the run: 2 updates of 2 rollouts, 15 steps each.
    let out = ok_sim(
        &store,
        &[
            "grpo",
            "--run",
            run_id,
            "--task",
            "0",
            "--group",
            "2",
            "--updates",
            "2",
            "--horizon",
            "15",
            "--image-size",
            "64",
        ],
    );
    assert!(out.contains("2 updates (0 skipped)"), "{out}");
    let rows = sql_json(
        &store,
        "SELECT run_id, kind FROM runs WHERE kind = 'grpo'",
        &[],
    );
    assert_eq!(rows.len(), 1, "{rows:?}");
    let folder = dir
        .path()
        .join("store/runs")
        .join(rows[0]["run_id"].as_str().unwrap());
    for name in [
        "manifest.json",
        "reward.png",
        "success.png",
        "kl.png",
        "updates.json",
        "model.safetensors",
    ] {
        assert!(folder.join(name).is_file(), "{name}");
    }
}
