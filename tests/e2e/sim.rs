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

/// The JSON document an `eval --json` prints, up to its closing brace (a summary
/// line may follow it).
fn json_before_the_summary(out: &str) -> serde_json::Value {
    let end = out.rfind("\n}").map(|i| i + 2).unwrap_or(out.len());
    serde_json::from_str(&out[..end]).unwrap()
}

/// One store through the whole closed loop: the store's path, the folder it is in
/// and the simulator's Python.
struct Loop {
    dir: tempfile::TempDir,
    store: String,
    python: String,
}

impl Loop {
    fn new() -> Loop {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("store").display().to_string();
        Loop {
            dir,
            store,
            python: sim_python(),
        }
    }

    /// The stdout of a successful eval of `run` on one episode of task 0 (64 px, one
    /// worker), with `extra` flags.
    fn eval(&self, run: &str, extra: &[&str]) -> String {
        let mut args = vec![
            "eval",
            "--run",
            run,
            "--tasks",
            "0",
            "--episodes",
            "1",
            "--image-size",
            "64",
            "--workers",
            "1",
        ];
        args.extend_from_slice(extra);
        ok_sim(&self.store, &args)
    }

    /// The stderr of an eval of `run` from `init_states`, which must be refused.
    fn refused(&self, run: &str, init_states: &str) -> String {
        let args = [
            "eval",
            "--run",
            run,
            "--tasks",
            "0",
            "--init-states",
            init_states,
            "--episodes",
            "1",
        ];
        let env = [("RAIDSTORE_SIM_PYTHON", self.python.as_str())];
        let out = run_env(&self.store, &args, &env);
        assert!(!out.status.success());
        stderr(&out)
    }

    /// Two expert demos of task 0, both cameras at 64 px, into the store and a
    /// folder of robomimic files in the official layout.
    fn collect(&self) {
        let store = &self.store;
        let h5: PathBuf = self.dir.path().join("h5");
        let h5s = h5.display().to_string();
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
                "--render",
                "fast",
            ];
            args.extend_from_slice(extra);
            ok_sim_output(store, &args)
        };
        let (out, err) = collect(&["--hdf5-out", &h5s]);
        assert!(out.contains("task  0: 2/2 solved"), "{out}\n{err}");
        assert!(out.contains("ingested 1 of 1 files"), "{out}");
        let rows = sql_json(
            store,
            "SELECT dataset, source_format, task_index, count(*) AS n FROM episodes GROUP BY 1, 2, 3",
            &[],
        );
        assert_eq!(rows.len(), 1, "{rows:?}");
        assert_eq!(rows[0]["dataset"], "libero_spatial_scripted");
        assert_eq!(rows[0]["source_format"], "sim");
        assert_eq!(rows[0]["task_index"], 0);
        assert_eq!(rows[0]["n"], 2);
        // Every episode's attrs say how its frames were drawn.
        let modes = sql_json(
            store,
            "SELECT count(*) AS n FROM episodes WHERE attrs LIKE '%\"render_mode\":\"fast\"%'",
            &[],
        );
        assert_eq!(modes[0]["n"], 2, "{modes:?}");
        // Collecting the same rollouts again writes the same bytes: an ingest no-op.
        let (again, err) = collect(&[]);
        assert!(again.contains("1 already in the store"), "{again}\n{err}");
        // The files are the official layout: `ingest libero` reads them, and the same
        // bytes are already in the store.
        let again = ok(store, &["ingest", "libero", &h5s]);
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
    }

    /// A RAID run of 2 epochs on a bank of the demos; its id.
    fn train(&self) -> String {
        let store = &self.store;
        ok(store, &["features"]);
        ok(
            store,
            &[
                "bank",
                "build",
                "scripted",
                "--dataset",
                "libero_spatial_scripted",
            ],
        );
        let run: serde_json::Value = serde_json::from_str(&ok(
            store,
            &["train", "--bank", "scripted", "--epochs", "2", "--json"],
        ))
        .unwrap();
        run["id"].as_str().unwrap().to_string()
    }

    /// An eval from an init state the bank's demos started from is refused, and
    /// runs when allowed, saying so in its manifest.
    fn seen_init_states_are_refused_unless_allowed(&self, run_id: &str) {
        let err = self.refused(run_id, "1");
        assert!(
            err.contains("libero_spatial task 0, init state 1: bank scripted@")
                && err.contains("dataset libero_spatial_scripted"),
            "{err}"
        );
        // Allowed, it runs, and the manifest says so.
        let out = self.eval(
            run_id,
            &[
                "--init-states",
                "1",
                "--max-steps",
                "2",
                "--json",
                "--allow-seen-init-states",
            ],
        );
        let allowed = json_before_the_summary(&out);
        assert_eq!(allowed["allow_seen_init_states"], true);
        assert_eq!(allowed["seen_init_states"][0]["init_state"], 1, "{allowed}");
    }

    /// One closed-loop episode of 20 steps, recorded: its manifest, its figure, its
    /// `evals` row and its recorded episode.
    fn evaluate_and_record(&self, run_id: &str) {
        let store = &self.store;
        let out = self.eval(run_id, &["--max-steps", "20", "--record", "--json"]);
        let eval = json_before_the_summary(&out);
        assert_eq!(eval["kind"], "eval");
        assert_eq!(eval["subject"]["run_id"], run_id);
        // `--render auto` deployed the policy in the mode of its bank's frames, and
        // the manifest splits a step's time.
        let render = &eval["render"];
        assert_eq!(render["mode"], "fast", "{render}");
        assert_eq!(render["requested"], "auto");
        assert_eq!(render["bank_modes"], serde_json::json!(["fast"]));
        assert!(render["warning"].is_null(), "{render}");
        let per_step = &eval["timing"]["per_step"];
        for part in ["render_ms", "physics_ms", "policy_ms", "ipc_ms"] {
            assert!(
                per_step[part].as_f64().unwrap() >= 0.0,
                "{part}: {per_step}"
            );
        }
        assert!(per_step["physics_ms"].as_f64().unwrap() > 0.0, "{per_step}");
        assert!(per_step["render_ms"].as_f64().unwrap() > 0.0, "{per_step}");

        let episodes = eval["episodes"].as_array().unwrap();
        assert_eq!(episodes.len(), 1);
        assert!(episodes[0]["failure"].is_null(), "{eval}");
        assert!(episodes[0]["steps"].as_u64().unwrap() <= 20);
        let eval_id = eval["id"].as_str().unwrap();
        let folder = self.dir.path().join("store/runs").join(eval_id);
        assert!(folder.join("manifest.json").is_file());
        assert!(folder.join("strip_task_0.png").is_file());
        let rows = sql_json(
            store,
            "SELECT eval_id, task, steps FROM evals ORDER BY created_at",
            &[],
        );
        assert_eq!(rows.len(), 2, "the allowed one, then this one");
        assert_eq!(rows[1]["eval_id"], eval_id);
        let recorded = sql_json(
            store,
            &format!("SELECT count(*) AS n FROM episodes WHERE dataset = 'sim/{eval_id}' AND source_format = 'sim'"),
            &[],
        );
        assert_eq!(recorded[0]["n"], 1);
    }

    /// Asking for other frames than the bank's is allowed, and said.
    fn other_frames_than_the_banks_are_said(&self, run_id: &str) {
        let out = self.eval(run_id, &["--max-steps", "1", "--render", "faithful"]);
        assert!(
            out.contains("frames: faithful (asked faithful; bank's: fast)")
                && out.contains("--render faithful contradicts the bank, whose frames are fast"),
            "{out}"
        );
    }

    /// GRPO from the run: 2 updates of 2 rollouts, 15 steps each; its run refuses
    /// the init states it trained on, and lists its checkpoint's files.
    fn grpo(&self, run_id: &str) {
        let store = &self.store;
        let out = ok_sim(
            store,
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
        assert!(
            out.contains("frames: fast (asked auto)"),
            "GRPO follows the bank: {out}"
        );
        let rows = sql_json(
            store,
            "SELECT run_id, kind FROM runs WHERE kind = 'grpo'",
            &[],
        );
        assert_eq!(rows.len(), 1, "{rows:?}");
        // Its 2 updates trained on init states 0 and 1 (the first of its default 0-39).
        let grpo_id = rows[0]["run_id"].as_str().unwrap();
        let err = self.refused(grpo_id, "1");
        assert!(
            err.contains("init state 1: bank scripted@")
                && err.contains(&format!("; GRPO run {grpo_id}, update 2")),
            "{err}"
        );
        let folder = self
            .dir
            .path()
            .join("store/runs")
            .join(rows[0]["run_id"].as_str().unwrap());
        // The manifest lists the current checkpoint generation's files by path.
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(folder.join("manifest.json")).unwrap()).unwrap();
        let listed: Vec<&String> = manifest["files"].as_object().unwrap().keys().collect();
        for name in [
            "reward.png",
            "success.png",
            "kl.png",
            "updates.json",
            "model.safetensors",
        ] {
            let path = listed
                .iter()
                .find(|p| p.ends_with(&format!("/{name}")))
                .unwrap_or_else(|| panic!("{name} not in {listed:?}"));
            assert!(folder.join(path).is_file(), "{path}");
        }
    }
}

#[test]
fn collect_train_and_evaluate_in_the_real_simulator() {
    let lp = Loop::new();
    lp.collect();
    let run_id = lp.train();
    lp.seen_init_states_are_refused_unless_allowed(&run_id);
    lp.evaluate_and_record(&run_id);
    lp.other_frames_than_the_banks_are_said(&run_id);
    lp.grpo(&run_id);
}
