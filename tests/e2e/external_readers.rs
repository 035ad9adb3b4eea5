//! End-to-end: the store's tables are plain Delta tables that the tools users already
//! have read as they are: Polars (`pl.read_delta`), Python `deltalake` and DuckDB
//! (`delta_scan`) read every table, and agree with `raidstore sql` row for row.

use crate::common::*;
use std::path::Path;

/// Ingests the LIBERO fixture and an MCAP log of it, adds built-in features and
/// statistics: every table written, by every writer.
fn full_store(dir: &Path) -> String {
    let store = dir.join("store").display().to_string();
    ok(
        &store,
        &["ingest", "libero", &fixture().display().to_string()],
    );
    let log = dir.join("demo0.mcap");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/libero_to_mcap.py");
    let status = std::process::Command::new(python())
        .arg(&script)
        .arg(fixture())
        .arg("demo_0")
        .arg(&log)
        .status()
        .unwrap();
    assert!(status.success(), "libero_to_mcap.py failed");
    ok(
        &store,
        &[
            "ingest",
            "mcap",
            &log.display().to_string(),
            "--image-topic",
            "/agentview/image",
            "--action-topic",
            "/action",
            "--joint-topic",
            "/joint_states",
        ],
    );
    ok(&store, &["features", "--encoder", "builtin"]);
    store
}

/// Per table: row count and a checksum of its numeric list column, as raidstore sees it.
fn raidstore_view(store: &str) -> serde_json::Value {
    let one = |q: &str| sql_json(store, q, &[])[0].clone();
    serde_json::json!({
        "episodes": one("SELECT count(*) AS n FROM episodes")["n"],
        "steps": one("SELECT count(*) AS n FROM raw_steps")["n"],
        "features": one("SELECT count(*) AS n FROM features")["n"],
        "episode_stats": one("SELECT count(*) AS n FROM episode_stats")["n"],
        "action_sum": one("SELECT sum(action[1] + action[7]) AS s FROM raw_steps")["s"],
        "feat_sum": one("SELECT sum(feat[1] + feat[384]) AS s FROM features")["s"],
    })
}

#[test]
fn polars_and_deltalake_read_every_table_and_agree_with_sql() {
    let dir = tempfile::tempdir().unwrap();
    let store = full_store(dir.path());
    let expected = raidstore_view(&store);
    let script = r#"
import json, sys
import polars as pl
from deltalake import DeltaTable
root, expected = sys.argv[1], json.loads(sys.argv[2])
for name in ["episodes", "steps", "features", "episode_stats"]:
    path = f"{root}/tables/{name}"
    df = pl.read_delta(path)
    at = DeltaTable(path).to_pyarrow_table()
    assert df.height == at.num_rows == expected[name], (name, df.height, at.num_rows, expected[name])
steps = pl.read_delta(f"{root}/tables/steps")
s = steps.select((pl.col("action").list.get(0) + pl.col("action").list.get(6)).sum()).item()
assert abs(s - expected["action_sum"]) <= 1e-6 * max(1.0, abs(s)), (s, expected["action_sum"])
feats = pl.read_delta(f"{root}/tables/features")
f = feats.select((pl.col("feat").list.get(0) + pl.col("feat").list.get(383)).sum()).item()
assert abs(f - expected["feat_sum"]) <= 1e-4 * max(1.0, abs(f)), (f, expected["feat_sum"])
print("ok")
"#;
    let out = py(script, &[&store, &expected.to_string()]);
    assert_eq!(out.trim(), "ok");
}

/// The Python of the DuckDB venv (`make setup`: DuckDB with its Delta extension).
fn duckdb_python() -> std::path::PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv-duckdb/bin/python");
    assert!(
        p.exists(),
        "{} missing: run `make setup` first",
        p.display()
    );
    p
}

#[test]
fn duckdb_delta_scan_reads_every_table_and_agrees_with_sql_row_for_row() {
    let dir = tempfile::tempdir().unwrap();
    let store = full_store(dir.path());
    let expected = raidstore_view(&store);
    let per_episode = "SELECT episode_id, count(*) AS n, min(step) AS lo, max(step) AS hi, \
        round(sum(action[1]), 4) AS a1 FROM {steps} GROUP BY 1 ORDER BY 1";
    let ours = sql_json(&store, &per_episode.replace("{steps}", "raw_steps"), &[]);
    let script = r#"
import glob, json, os, sys
import duckdb, duckdb_extension_delta
root, expected, query, ours = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
ext = glob.glob(os.path.join(os.path.dirname(duckdb_extension_delta.__file__), "extensions/*/delta.duckdb_extension"))[0]
con = duckdb.connect(config={"allow_unsigned_extensions": "true"})
con.execute(f"LOAD '{ext}'")
scan = lambda name: f"delta_scan('{root}/tables/{name}')"
for name in ["episodes", "steps", "features", "episode_stats"]:
    n = con.execute(f"SELECT count(*) FROM {scan(name)}").fetchone()[0]
    assert n == expected[name], (name, n, expected[name])
cur = con.execute(query.replace("{steps}", scan("steps")))
cols = [d[0] for d in cur.description]
theirs = [dict(zip(cols, r)) for r in cur.fetchall()]
assert len(theirs) == len(ours), (len(theirs), len(ours))
for t, o in zip(theirs, ours):
    assert t["episode_id"] == o["episode_id"] and (t["n"], t["lo"], t["hi"]) == (o["n"], o["lo"], o["hi"]), (t, o)
    assert abs(t["a1"] - o["a1"]) <= 1e-3, (t, o)
print("ok", len(theirs))
"#;
    let out = std::process::Command::new(duckdb_python())
        .args(["-c", script, &store, &expected.to_string(), per_episode])
        .arg(serde_json::Value::Array(ours.clone()).to_string())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "duckdb: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert_eq!(said.trim(), format!("ok {}", ours.len()));
}
