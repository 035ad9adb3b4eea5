//! End-to-end: the store's tables are plain Delta tables that the tools users already
//! have read as they are: Polars (`pl.read_delta`) and Python `deltalake` read every
//! table, and agree with `raidstore sql` row for row.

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
