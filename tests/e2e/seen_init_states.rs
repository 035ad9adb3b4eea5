//! `eval` refuses the init states its policy has seen: a LIBERO file whose demos
//! start from known benchmark init states is ingested (ingest records which),
//! banked and trained on, and an eval from those init states is refused, naming
//! them, before any simulator starts.

use crate::common::*;
use std::path::PathBuf;

/// A copy of the LIBERO fixture whose demo_0 starts from init state 7 of task 0
/// (its `init_state` set to that state as the LIBERO package holds it) and whose
/// demo_1 is a simulator recording of init state 3 (`init_state_index`).
fn fixture_with_known_starts(dir: &std::path::Path) -> PathBuf {
    let sample: serde_json::Value = serde_json::from_str(include_str!(
        "../data/libero_spatial_task0_init_state7.json"
    ))
    .unwrap();
    let state: Vec<f64> = serde_json::from_value(sample["init_state"].clone()).unwrap();
    let (path, f) = fixture_copy(dir, "libero_spatial_task0_demo.hdf5");
    let demo_0 = f.group("data/demo_0").unwrap();
    demo_0
        .attr("init_state")
        .unwrap()
        .write_raw(&state)
        .unwrap();
    f.group("data/demo_1")
        .unwrap()
        .new_attr::<i64>()
        .shape(())
        .create("init_state_index")
        .unwrap()
        .write_scalar(&3i64)
        .unwrap();
    path
}

/// Checks that `store`'s two episodes (of [`fixture_with_known_starts`]) record
/// where they started: init state 7 by its state, 3 by its index.
fn assert_starts_recorded(store: &str) {
    let rows = sql_json(
        store,
        "SELECT demo_key, attrs FROM episodes ORDER BY demo_key",
        &[],
    );
    let started = |i: usize| {
        let attrs: serde_json::Value =
            serde_json::from_str(rows[i]["attrs"].as_str().unwrap()).unwrap();
        attrs["benchmark_init_states"].clone()
    };
    let at = |index: usize, by: &str| serde_json::json!([{ "suite": "libero_spatial", "task": 0, "index": index, "by": by }]);
    assert_eq!(started(0), at(7, "init_state"));
    assert_eq!(started(1), at(3, "init_state_index"));
}

#[test]
fn eval_refuses_the_init_states_the_banks_demos_started_from() {
    let dir = tempfile::tempdir().unwrap();
    let file = fixture_with_known_starts(dir.path());
    let store = dir.path().join("store").display().to_string();
    ok(&store, &["ingest", "libero", &file.display().to_string()]);
    // Ingest recorded where each demo started.
    assert_starts_recorded(&store);

    ok(&store, &["features"]);
    ok(
        &store,
        &["bank", "build", "fx", "--dataset", "libero_spatial"],
    );
    let trained: serde_json::Value = serde_json::from_str(&ok(
        &store,
        &["train", "--bank", "fx", "--epochs", "1", "--json"],
    ))
    .unwrap();
    let run_id = trained["id"].as_str().unwrap();
    // The check comes before any simulator: a Python that is not there fails any
    // evaluation that gets past it, at once.
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--run",
            run_id,
            "--tasks",
            "0",
            "--workers",
            "1",
            "--max-steps",
            "1",
            "--python",
            "/nonexistent/python",
        ];
        args.extend_from_slice(extra);
        run(&store, &args)
    };
    let refused = "would be evaluated from";
    let out = eval(&["--init-states", "0-9"]);
    let err = stderr(&out);
    assert!(!out.status.success(), "{err}");
    for want in [
        refused,
        "2 init state(s)",
        "libero_spatial task 0, init state 3: bank fx@",
        "libero_spatial task 0, init state 7: bank fx@",
        "dataset libero_spatial, episode ",
        "(demo_0 of ",
        "(demo_1 of ",
        "--allow-seen-init-states",
    ] {
        assert!(err.contains(want), "lacks `{want}`:\n{err}");
    }
    assert!(!err.contains("init state 4:"), "{err}");
    // The default init states are the last 10 of 0-49, not collect's first 10.
    let err = stderr(&eval(&[]));
    assert!(!err.contains(refused), "{err}");
    // Allowed, the seen ones get past the check.
    let err = stderr(&eval(&[
        "--init-states",
        "3",
        "--episodes",
        "1",
        "--allow-seen-init-states",
    ]));
    assert!(!err.contains(refused), "{err}");
}

#[test]
fn a_round_trip_through_lerobot_keeps_the_init_states_the_demos_started_from() {
    let dir = tempfile::tempdir().unwrap();
    let file = fixture_with_known_starts(dir.path());
    let store = dir.path().join("store").display().to_string();
    ok(&store, &["ingest", "libero", &file.display().to_string()]);
    let exported = dir.path().join("exported").display().to_string();
    ok(
        &store,
        &[
            "export",
            "lerobot",
            "--dataset",
            "libero_spatial",
            "--video",
            "none",
            "--out",
            &exported,
        ],
    );
    let back = dir.path().join("back").display().to_string();
    ok(
        &back,
        &["ingest", "lerobot", &exported, "--dataset", "roundtrip"],
    );
    assert_starts_recorded(&back);
    // A bank and a run on the imported demos: eval still refuses their init states.
    ok(&back, &["features"]);
    ok(&back, &["bank", "build", "rt", "--dataset", "roundtrip"]);
    let trained: serde_json::Value = serde_json::from_str(&ok(
        &back,
        &["train", "--bank", "rt", "--epochs", "1", "--json"],
    ))
    .unwrap();
    let run_id = trained["id"].as_str().unwrap();
    let out = run(
        &back,
        &[
            "eval",
            "--run",
            run_id,
            "--tasks",
            "0",
            "--workers",
            "1",
            "--max-steps",
            "1",
            "--python",
            "/nonexistent/python",
            "--init-states",
            "0-9",
        ],
    );
    let err = stderr(&out);
    assert!(!out.status.success(), "{err}");
    for want in [
        "would be evaluated from",
        "libero_spatial task 0, init state 3: bank rt@",
        "libero_spatial task 0, init state 7: bank rt@",
    ] {
        assert!(err.contains(want), "lacks `{want}`:\n{err}");
    }
}
