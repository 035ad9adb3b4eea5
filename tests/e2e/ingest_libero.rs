//! End-to-end: ingesting the real LIBERO fixture, idempotence, SQL, alignment.

use crate::common::*;
use std::path::Path;

fn ingested() -> (tempfile::TempDir, String) {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let fx = fixture().display().to_string();
    let out = ok(&store, &["ingest", "libero", &fx]);
    assert!(out.contains("2 episodes, 50 steps"), "{out}");
    (dir, store)
}

#[test]
fn fixture_ingests_two_episodes_fifty_steps_48_transitions() {
    let (_d, store) = ingested();
    let rows = sql_json(
        &store,
        "SELECT (SELECT count(*) FROM episodes) AS e, (SELECT count(*) FROM steps) AS s, (SELECT count(*) FROM transitions) AS t",
        &[],
    );
    assert_eq!(rows[0]["e"], 2);
    assert_eq!(rows[0]["s"], 50);
    assert_eq!(rows[0]["t"], 48);
    let eps = sql_json(&store, "SELECT * FROM episodes ORDER BY demo_key", &[]);
    assert_eq!(eps[0]["demo_key"], "demo_0");
    assert_eq!(eps[0]["dataset"], "libero_spatial");
    assert_eq!(eps[0]["task_index"], 0);
    assert_eq!(
        eps[0]["task_name"],
        "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate"
    );
    assert_eq!(
        eps[0]["language"],
        "pick the akita black bowl between the plate and the ramekin and place it on the plate"
    );
    assert_eq!(eps[0]["image_convention"], "opengl");
    assert_eq!(eps[0]["fps"], 20.0);
    assert_eq!(eps[0]["source_format"], "libero_hdf5");
    let attrs: serde_json::Value = serde_json::from_str(eps[0]["attrs"].as_str().unwrap()).unwrap();
    assert_eq!(attrs["demo"]["init_state"].as_array().unwrap().len(), 92);
    assert!(
        attrs.get("file").is_none(),
        "the file's attributes are kept once"
    );
    // The file's attributes, once per file, in `sources`.
    let src = sql_json(&store, "SELECT * FROM sources", &[]);
    assert_eq!(src.len(), 1);
    assert_eq!(src[0]["source_sha256"], eps[0]["source_sha256"]);
    assert_eq!(src[0]["source_uri"], eps[0]["source_uri"]);
    assert_eq!(
        (&src[0]["source_format"], &src[0]["n_episodes"]),
        (&serde_json::json!("libero_hdf5"), &serde_json::json!(2))
    );
    let bytes = std::fs::metadata(fixture()).unwrap().len();
    assert_eq!(src[0]["bytes"], bytes);
    let file: serde_json::Value = serde_json::from_str(src[0]["attrs"].as_str().unwrap()).unwrap();
    assert!(file["env_args"].as_str().unwrap().contains("OSC_POSE"));
    assert!(file["bddl_file_content"].is_string());
    let flags = sql_json(
        &store,
        "SELECT sum(CAST(is_first AS INT)) AS f, sum(CAST(is_last AS INT)) AS l, sum(CAST(done AS INT)) AS d FROM steps",
        &[],
    );
    assert_eq!(
        (
            flags[0]["f"].as_i64(),
            flags[0]["l"].as_i64(),
            flags[0]["d"].as_i64()
        ),
        (Some(2), Some(2), Some(2))
    );
}

#[test]
fn reingest_same_file_adds_nothing() {
    let (_d, store) = ingested();
    let before = tables(&store);
    let out = ok(
        &store,
        &["ingest", "libero", &fixture().display().to_string()],
    );
    assert!(out.contains("already ingested"), "{out}");
    assert_eq!(
        tables(&store),
        before,
        "Delta versions and row counts must not change"
    );
}

/// The Parquet files under `dir`, committed or not.
fn parquet_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "parquet"))
        .count()
}

#[test]
fn two_copies_in_one_run_land_once_and_leave_no_stray_file() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    std::fs::create_dir(&src).unwrap();
    for name in ["a.hdf5", "b.hdf5"] {
        std::fs::copy(fixture(), src.join(name)).unwrap();
    }
    let store = dir.path().join("store").display().to_string();
    // One source per batch: the copy is decoded and staged before the first lands.
    let out = ok(
        &store,
        &[
            "ingest",
            "libero",
            &src.display().to_string(),
            "--commit-files",
            "1",
        ],
    );
    assert!(
        out.contains("ingested 1 of 2 files (1 already in the store"),
        "{out}"
    );
    let steps = dir.path().join("store/tables/steps");
    let listed = sql_json(&store, "SELECT count(*) AS n FROM steps", &[]);
    assert_eq!(listed[0]["n"], 50);
    assert_eq!(
        parquet_files(&steps),
        1,
        "the copy's staged file is removed"
    );
}

#[test]
fn a_changed_file_at_a_known_path_is_refused_until_it_replaces_the_old() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let (path, f) = fixture_copy(dir.path(), "task0_demo.hdf5");
    drop(f);
    let p = path.display().to_string();
    ok(&store, &["ingest", "libero", &p]);
    {
        let f = h5_for_editing().open_rw(&path).unwrap();
        let ds = f.dataset("data/demo_0/rewards").unwrap();
        let mut r = ds.read_raw::<u8>().unwrap();
        r[0] = 1;
        ds.write_raw(&r).unwrap();
    }
    // Added beside the old version, each demo would be in the store twice.
    assert_refused(
        &store,
        &["ingest", "libero", &p],
        &path,
        &["changed since it was ingested", "--replace"],
    );
    let old = sql_json(
        &store,
        "SELECT DISTINCT source_sha256 AS s FROM episodes",
        &[],
    );
    let said = ok(&store, &["ingest", "libero", &p, "--replace"]);
    assert!(said.contains("superseded"), "{said}");
    let rows = sql_json(
        &store,
        "SELECT count(DISTINCT source_sha256) AS n, count(*) AS e, min(source_sha256) AS s FROM episodes",
        &[],
    );
    assert_eq!(
        (rows[0]["n"].as_i64(), rows[0]["e"].as_i64()),
        (Some(1), Some(2))
    );
    assert_ne!(
        rows[0]["s"], old[0]["s"],
        "the new version replaced the old"
    );
    let n = sql_json(&store, "SELECT count(*) AS n FROM steps", &[]);
    assert_eq!(n[0]["n"], 50, "the old version's steps went with it");
}

#[test]
fn actions_and_frames_equal_what_h5py_reads() {
    let (d, store) = ingested();
    let out = d.path().join("steps.parquet").display().to_string();
    sql_to_parquet(
        &store,
        "SELECT e.demo_key, s.step, s.action, s.agentview_rgb, s.eye_in_hand_rgb, s.states, s.joint_states, s.reward, s.done \
             FROM steps s JOIN episodes e USING (episode_id) ORDER BY e.demo_key, s.step",
        &out,
    );
    let script = r#"
import sys, h5py, numpy as np, pyarrow.parquet as pq
t = pq.read_table(sys.argv[2]).to_pylist()
f = h5py.File(sys.argv[1], "r")
n = 0
for row in t:
    g = f["data"][row["demo_key"]]
    s = row["step"]
    assert np.allclose(np.array(row["action"], dtype=np.float32), g["actions"][s].astype(np.float32), atol=0, rtol=0), s
    assert row["agentview_rgb"] == g["obs/agentview_rgb"][s].tobytes()
    assert row["eye_in_hand_rgb"] == g["obs/eye_in_hand_rgb"][s].tobytes()
    assert np.array_equal(np.array(row["states"]), g["states"][s])
    assert np.array_equal(np.array(row["joint_states"]), g["obs/joint_states"][s])
    assert row["reward"] == float(g["rewards"][s]) and row["done"] == bool(g["dones"][s])
    n += 1
print(n)
"#;
    let n = py(script, &[&fixture().display().to_string(), &out]);
    assert_eq!(n.trim(), "50");
}

#[test]
fn pyarrow_reads_the_delta_tables_parquet_files_directly() {
    let (_d, store) = ingested();
    let script = r#"
import sys, glob, pyarrow.parquet as pq, pyarrow as pa
root = sys.argv[1]
steps = pa.concat_tables([pq.read_table(p) for p in glob.glob(root + "/tables/steps/*.parquet")])
eps = pa.concat_tables([pq.read_table(p) for p in glob.glob(root + "/tables/episodes/*.parquet")])
assert steps.num_rows == 50 and eps.num_rows == 2, (steps.num_rows, eps.num_rows)
for c in ["episode_id", "step", "action", "agentview_rgb", "image_height", "is_first"]:
    assert c in steps.column_names, c
assert len(steps.column("action")[0].as_py()) == 7
assert len(steps.column("agentview_rgb")[0].as_py()) == 128 * 128 * 3
print("ok")
"#;
    assert_eq!(py(script, &[&store]).trim(), "ok");
}

#[test]
fn transitions_pair_obs_t_with_the_next_action_by_default() {
    let (_d, store) = ingested();
    let q = "SELECT t.step, t.next_step, t.action_step, t.alignment, t.action = s.action AS matches \
             FROM transitions t JOIN steps s ON s.episode_id = t.episode_id AND s.step = t.action_step \
             ORDER BY t.episode_id, t.step LIMIT 5";
    let next = sql_json(&store, q, &[]);
    for r in &next {
        assert_eq!(r["action_step"], r["next_step"]);
        assert_eq!(r["alignment"], "next");
        assert_eq!(r["matches"], true);
    }
    let same = sql_json(&store, q, &["--alignment", "same"]);
    for r in &same {
        assert_eq!(r["action_step"], r["step"]);
        assert_eq!(r["alignment"], "same");
    }
    let last = sql_json(&store, "SELECT max(step) AS m FROM transitions", &[]);
    assert_eq!(
        last[0]["m"], 23,
        "no terminal row: T-1 transitions per 25-step demo"
    );
}

#[test]
fn sql_refuses_statements_that_write() {
    let (d, store) = ingested();
    let before = tables(&store);
    let target = d.path().join("x.parquet").display().to_string();
    for q in [
        "INSERT INTO episodes SELECT * FROM episodes".to_string(),
        format!("COPY (SELECT * FROM episodes) TO '{target}'"),
        format!("CREATE EXTERNAL TABLE t STORED AS PARQUET LOCATION '{target}'"),
        "CREATE TABLE t AS SELECT 1".to_string(),
        "DROP VIEW transitions".to_string(),
    ] {
        let out = run(&store, &["sql", &q]);
        assert!(!out.status.success(), "{q} was accepted");
        assert!(stderr(&out).contains("read-only"), "{q}: {}", stderr(&out));
    }
    assert!(!std::path::Path::new(&target).exists());
    assert_eq!(tables(&store), before);
}

#[test]
fn sql_writes_csv_json_and_parquet() {
    let (d, store) = ingested();
    let q = "SELECT episode_id, step, action FROM steps ORDER BY episode_id, step";
    let csv = ok(&store, &["sql", q, "--format", "csv"]);
    assert_eq!(csv.lines().count(), 51);
    assert!(csv.starts_with("episode_id,step,action"));
    let table = ok(&store, &["sql", "SELECT agentview_rgb FROM steps LIMIT 1"]);
    assert!(table.contains("<49152 bytes>"), "{table}");
    let out = d.path().join("o.parquet").display().to_string();
    ok(&store, &["sql", q, "--format", "parquet", "--output", &out]);
    let n = py(
        "import sys, pyarrow.parquet as pq; print(pq.read_table(sys.argv[1]).num_rows)",
        &[&out],
    );
    assert_eq!(n.trim(), "50");
    let err = run(&store, &["sql", q, "--format", "parquet"]);
    assert!(!err.status.success() && stderr(&err).contains("--output"));
}

#[test]
fn empty_store_answers_sql_with_empty_tables() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("s").display().to_string();
    let rows = sql_json(&store, "SELECT count(*) AS n FROM transitions", &[]);
    assert_eq!(rows[0]["n"], 0);
    assert!(tables(&store).contains("episodes"));
}

/// A copy of the fixture edited by the h5py script `edit` (gets the path as argv[1]).
fn h5py_edited(dir: &std::path::Path, name: &str, edit: &str) -> String {
    let p = dir.join(name);
    std::fs::copy(fixture(), &p).unwrap();
    let script = format!("import sys, h5py\nf = h5py.File(sys.argv[1], 'r+')\n{edit}\nf.close()\n");
    py(&script, &[&p.display().to_string()]);
    p.display().to_string()
}

#[test]
fn symlink_loops_end_and_each_file_is_read_once() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir(&data).unwrap();
    std::fs::copy(fixture(), data.join("a_demo.hdf5")).unwrap();
    std::os::unix::fs::symlink(".", data.join("here")).unwrap();
    std::os::unix::fs::symlink("..", data.join("up")).unwrap();
    let store = dir.path().join("store").display().to_string();
    let out = ok(&store, &["ingest", "libero", &data.display().to_string()]);
    assert!(out.contains("ingested 1 of 1 files"), "{out}");
}

#[test]
fn members_that_are_not_demos_are_named_and_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let p = h5py_edited(
        dir.path(),
        "extra_demo.hdf5",
        "f.copy('data/demo_1', 'data/demo_a')\nf.create_group('data/foo')",
    );
    let store = dir.path().join("store").display().to_string();
    let out = run(&store, &["ingest", "libero", &p]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("data/demo_a: skipped") && err.contains("data/foo: skipped"),
        "{err}"
    );
    let eps = sql_json(&store, "SELECT attrs FROM episodes", &[]);
    assert_eq!(eps.len(), 2);
    let attrs: serde_json::Value = serde_json::from_str(eps[0]["attrs"].as_str().unwrap()).unwrap();
    assert_eq!(attrs["skipped_keys"], serde_json::json!(["demo_a", "foo"]));
}

#[test]
fn robomimic_image_names_and_lzf_files_ingest_like_libero_ones() {
    let dir = tempfile::tempdir().unwrap();
    let renamed = h5py_edited(
        dir.path(),
        "robomimic_demo.hdf5",
        "for d in ['demo_0', 'demo_1']:\n    o = f[f'data/{d}/obs']\n    o.move('agentview_rgb', 'agentview_image')\n    o.move('eye_in_hand_rgb', 'robot0_eye_in_hand_image')",
    );
    let lzf = dir.path().join("lzf_demo.hdf5").display().to_string();
    let script = "import sys, h5py\nsrc = h5py.File(sys.argv[1], 'r')\ndst = h5py.File(sys.argv[2], 'w')\n\
        def cp(name, obj):\n    if isinstance(obj, h5py.Dataset):\n        d = dst.create_dataset(name, data=obj[()], compression='lzf' if obj.ndim > 1 else None)\n    else:\n        dst.require_group(name)\n    for k, v in obj.attrs.items():\n        dst[name].attrs[k] = v\n\
        src.visititems(cp)\nfor k, v in src['data'].attrs.items():\n    dst['data'].attrs[k] = v\ndst.close()\n";
    py(script, &[&fixture().display().to_string(), &lzf]);
    let (_d, reference) = ingested();
    let frames = |store: &str| {
        sql_json(
            store,
            "SELECT demo_key, step, md5(agentview_rgb) AS a, md5(eye_in_hand_rgb) AS w, action[1] AS x, joint_states \
             FROM steps JOIN episodes USING (episode_id) ORDER BY 1, 2",
            &[],
        )
    };
    for (i, file) in [renamed, lzf].iter().enumerate() {
        let store = dir.path().join(format!("store-{i}")).display().to_string();
        let out = ok(&store, &["ingest", "libero", file]);
        assert!(out.contains("2 episodes, 50 steps"), "{file}: {out}");
        assert_eq!(frames(&store), frames(&reference), "{file}");
    }
}

/// Commits in table `name` of the local store `store` (files in its Delta log).
fn commits(store: &str, name: &str) -> usize {
    let log = std::path::Path::new(store).join(format!("tables/{name}/_delta_log"));
    std::fs::read_dir(log)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "json")
        })
        .count()
}

#[test]
fn sources_are_committed_together_up_to_the_batch_limits() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("c"),
    );
    small_synth(&a, 2, 3, 1);
    small_synth(&b, 3, 2, 2);
    small_synth(&c, 2, 2, 3);
    let store = dir.path().join("store").display().to_string();
    let path = |p: &std::path::Path| p.display().to_string();
    let said = ok(&store, &["ingest", "libero", &path(&a)]);
    assert!(said.contains("ingested 2 of 2 files"), "{said}");
    assert_eq!(
        commits(&store, "episodes"),
        2,
        "the creation, then both files at once"
    );
    assert_eq!(commits(&store, "steps"), 2);
    ok(
        &store,
        &["ingest", "libero", &path(&b), "--commit-files", "1"],
    );
    assert_eq!(commits(&store, "episodes"), 5, "then one commit per file");
    ok(
        &store,
        &["ingest", "libero", &path(&c), "--commit-bytes", "1"],
    );
    assert_eq!(
        commits(&store, "episodes"),
        7,
        "a batch is full at its first file"
    );
    let n = sql_json(&store, "SELECT count(*) AS n FROM episodes", &[]);
    assert_eq!(n[0]["n"], 6 + 6 + 4);
    let said = ok(
        &store,
        &["ingest", "libero", &path(&a), &path(&b), &path(&c)],
    );
    assert!(
        said.contains("ingested 0 of 7 files (7 already in the store"),
        "{said}"
    );
    assert_eq!(commits(&store, "episodes"), 7, "nothing new, no commit");
}
