//! End-to-end: the built-in synthetic dataset ingests and answers SQL.

use crate::common::*;

#[test]
fn synthetic_dataset_ingests_and_groups_by_task() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("synthetic_libero");
    let store = d.path().join("store").display().to_string();
    let data_s = data.display().to_string();
    let args = [
        "synth",
        "--out",
        &data_s,
        "--tasks",
        "3",
        "--demos",
        "2",
        "--min-steps",
        "10",
        "--max-steps",
        "12",
        "--image-size",
        "64",
    ];
    ok(&store, &args);
    let first: Vec<u8> = std::fs::read(data.join("synthetic_task_1_demo.hdf5")).unwrap();
    ok(&store, &args);
    assert_eq!(
        std::fs::read(data.join("synthetic_task_1_demo.hdf5")).unwrap(),
        first,
        "same seed, same bytes"
    );

    let out = ok(&store, &["ingest", "libero", &data_s]);
    assert!(
        out.contains("ingested 3 of 3 files") && out.contains("6 episodes"),
        "{out}"
    );
    let rows = sql_json(
        &store,
        "SELECT task_name, count(*) AS n FROM transitions GROUP BY 1 ORDER BY 1",
        &[],
    );
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[0]["task_name"], "synthetic_task_0");
    let eps = sql_json(&store, "SELECT DISTINCT e.dataset, t.task, t.task_name FROM episodes e JOIN transitions t USING (episode_id) ORDER BY t.task", &[]);
    assert_eq!(eps[2]["dataset"], "synthetic_libero");
    assert_eq!(eps[2]["task"], 2);
    let attrs = sql_json(
        &store,
        "SELECT attrs, image_convention, language FROM episodes LIMIT 1",
        &[],
    );
    let src = sql_json(&store, "SELECT attrs FROM sources LIMIT 1", &[]);
    let a: serde_json::Value = serde_json::from_str(src[0]["attrs"].as_str().unwrap()).unwrap();
    assert!(a["synthetic"].as_str().unwrap().contains("procedural"));
    assert_eq!(attrs[0]["image_convention"], "opengl");
    assert!(attrs[0]["language"].as_str().unwrap().contains("synthetic"));
}

#[test]
fn synthetic_files_have_the_libero_layout_h5py_expects() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("syn").display().to_string();
    ok(
        "unused",
        &[
            "synth",
            "--out",
            &data,
            "--tasks",
            "1",
            "--demos",
            "2",
            "--min-steps",
            "5",
            "--max-steps",
            "6",
        ],
    );
    let script = r#"
import sys, json, h5py, numpy as np
f = h5py.File(sys.argv[1] + "/synthetic_task_0_demo.hdf5", "r")
d = f["data"]
for k in ["env_name", "problem_info", "macros_image_convention", "bddl_file_name", "bddl_file_content", "env_args", "num_demos", "total"]:
    assert k in d.attrs, k
assert json.loads(d.attrs["problem_info"])["language_instruction"]
assert d.attrs["macros_image_convention"] == "opengl"
g = d["demo_0"]
T = g["actions"].shape[0]
assert g.attrs["num_samples"] == T and g.attrs["init_state"].shape == (92,)
assert g["actions"].dtype == np.float64 and g["actions"].shape == (T, 7)
assert np.all(np.abs(g["actions"][:]) <= 1.0)
assert g["states"].shape == (T, 92) and g["robot_states"].shape == (T, 9)
assert g["rewards"].dtype == np.uint8 and g["dones"][-1] == 1 and g["dones"][:-1].sum() == 0
for k, w in [("joint_states", 7), ("gripper_states", 2), ("ee_states", 6), ("ee_pos", 3), ("ee_ori", 3)]:
    assert g["obs"][k].shape == (T, w) and g["obs"][k].dtype == np.float64, k
for k in ["agentview_rgb", "eye_in_hand_rgb"]:
    assert g["obs"][k].shape == (T, 128, 128, 3) and g["obs"][k].dtype == np.uint8, k
print("ok")
"#;
    assert_eq!(py(script, &[&data]).trim(), "ok");
}
