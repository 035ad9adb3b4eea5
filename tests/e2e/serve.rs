//! End-to-end tests of `raidstore serve`, queried by clients no one here wrote:
//! Python's `adbc_driver_flightsql` (the DBAPI analysts use) and `pyarrow.flight`
//! for the `healthz` action. The endpoint is read-only, refuses strangers, sees
//! each rebuild's rows without a restart, rebuilds on its schedule, and stops
//! cleanly on SIGTERM.

use crate::common::*;
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The Python client: runs each query of argv[3] (a JSON list) through ADBC's
/// DBAPI and prints, per query, the result as a list of row dicts or the error.
const ADBC_CLIENT: &str = r#"
import json, sys
import adbc_driver_flightsql.dbapi as flight_sql
from adbc_driver_flightsql import DatabaseOptions
uri, token, queries = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
kw = {} if token == "-" else {DatabaseOptions.AUTHORIZATION_HEADER.value: "Bearer " + token}
out = []
try:
    conn = flight_sql.connect(uri, db_kwargs=kw)
    with conn.cursor() as cur:
        for q in queries:
            sql, params = (q, None) if isinstance(q, str) else (q[0], q[1])
            try:
                cur.execute(sql, params)
                table = cur.fetch_arrow_table()
                out.append({"rows": table.to_pylist(), "type": type(table).__name__})
            except Exception as e:
                out.append({"error": f"{type(e).__name__}: {e}"})
    conn.close()
except Exception as e:
    out = [{"error": f"{type(e).__name__}: {e}"}] * len(queries)
print(json.dumps(out, default=str))
"#;

/// Runs each query of argv[2] (a JSON list) through ADBC with the driver's
/// defaults and prints, per query, its rows, the bytes of its values, and the
/// bytes of the buffers that arrived (what the server sent), or the error.
const ADBC_SIZES_CLIENT: &str = r#"
import json, sys
import adbc_driver_flightsql.dbapi as flight_sql
import pyarrow as pa, pyarrow.compute as pc
def value_bytes(table):
    n = 0
    for col in table.columns:
        t = col.type
        if pa.types.is_binary_view(t) or pa.types.is_binary(t) or pa.types.is_large_binary(t):
            n += pc.sum(pc.binary_length(col.cast(pa.large_binary()))).as_py() or 0
        elif pa.types.is_string_view(t) or pa.types.is_string(t) or pa.types.is_large_string(t):
            n += pc.sum(pc.binary_length(col.cast(pa.large_string()))).as_py() or 0
        else:
            n += col.nbytes
    return n
uri, queries = sys.argv[1], json.loads(sys.argv[2])
out = []
conn = flight_sql.connect(uri)
with conn.cursor() as cur:
    for q in queries:
        try:
            cur.execute(q)
            t = cur.fetch_arrow_table()
            out.append({"rows": t.num_rows, "values": value_bytes(t),
                        "received": sum(b.get_total_buffer_size() for b in t.to_batches())})
        except Exception as e:
            out.append({"error": f"{type(e).__name__}: {e}"})
conn.close()
print(json.dumps(out))
"#;

/// `healthz` through pyarrow's Flight client.
const HEALTHZ_CLIENT: &str = r#"
import sys
import pyarrow.flight as fl
uri, token = sys.argv[1], sys.argv[2]
client = fl.FlightClient(uri)
opts = fl.FlightCallOptions(headers=[(b"authorization", b"Bearer " + token.encode())])
for r in client.do_action(fl.Action("healthz", b""), opts):
    print(r.body.to_pybytes().decode())
"#;

/// A running `raidstore serve`; killed if a test fails before stopping it. Its
/// stderr goes to a file, so that a long run's log can never fill a pipe and stall it.
struct Server {
    child: Child,
    uri: String,
    log: std::path::PathBuf,
}

impl Server {
    fn start(store: &str, extra: &[&str]) -> Server {
        let log = Path::new(store).with_extension("serve.log");
        let mut child = Command::new(env!("CARGO_BIN_EXE_raidstore"))
            .args(["--store", store, "serve", "--addr", "127.0.0.1:0"])
            .args(extra)
            .env_remove("RAIDSTORE_STORE")
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .expect("raidstore serve starts");
        let addr = announced(&mut child, "serving Flight SQL on grpc://");
        Server {
            child,
            uri: format!("grpc://{addr}"),
            log,
        }
    }

    /// Runs `queries` through ADBC with `token` ("-": none).
    fn query(&self, token: &str, queries: Value) -> Vec<Value> {
        let out = py(ADBC_CLIENT, &[&self.uri, token, &queries.to_string()]);
        serde_json::from_str::<Value>(&out)
            .unwrap()
            .as_array()
            .unwrap()
            .clone()
    }

    fn healthz(&self, token: &str) -> Value {
        serde_json::from_str(&py(HEALTHZ_CLIENT, &[&self.uri, token])).unwrap()
    }

    /// SIGTERM, then the exit status and everything it wrote to stderr.
    fn terminate(mut self) -> (std::process::ExitStatus, String) {
        let pid = self.child.id().to_string();
        let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(killed.success());
        let status = self.child.wait().unwrap();
        (
            status,
            std::fs::read_to_string(&self.log).unwrap_or_default(),
        )
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A store rebuilt once from two synthetic tasks, a third staged for later, and
/// the pipeline file.
fn rebuilt_store(dir: &Path) -> (String, std::path::PathBuf, std::path::PathBuf) {
    let store = dir.join("store").display().to_string();
    let staged = dir.join("staged");
    small_synth(&staged, 3, 3, 5);
    let incoming = dir.join("incoming");
    std::fs::create_dir_all(&incoming).unwrap();
    for t in [0, 1] {
        let f = format!("synthetic_task_{t}_demo.hdf5");
        std::fs::copy(staged.join(&f), incoming.join(&f)).unwrap();
    }
    let config = dir.join("pipeline.toml");
    std::fs::write(&config, PIPELINE).unwrap();
    ok(
        &store,
        &["rebuild", "--config", &config.display().to_string()],
    );
    (store, staged, config)
}

fn count(result: &Value) -> i64 {
    result["rows"][0]["n"]
        .as_i64()
        .unwrap_or_else(|| panic!("no count in {result}"))
}

fn sql_count(store: &str, query: &str) -> i64 {
    sql_json(store, query, &[])[0]["n"].as_i64().unwrap()
}

#[test]
fn adbc_reads_fresh_rows_and_is_refused_writes_and_without_the_token() {
    let dir = tempfile::tempdir().unwrap();
    let (store, staged, config) = rebuilt_store(dir.path());
    let token = dir.path().join("token");
    std::fs::write(&token, "t0ken-for-tests\n").unwrap();
    let server = Server::start(&store, &["--token-file", &token.display().to_string()]);
    let tok = "t0ken-for-tests";

    let count_q = "SELECT count(*) AS n FROM transitions";
    let join_q = "SELECT b.name, count(*) AS n FROM episodes e JOIN banks b \
                  ON e.dataset = b.dataset GROUP BY b.name";
    let param_q = "SELECT count(*) AS n FROM episodes WHERE task_index = $1";
    let r = server.query(
        tok,
        serde_json::json!([
            count_q,
            join_q,
            [param_q, [1]],
            "INSERT INTO episodes SELECT * FROM episodes",
            "CREATE TABLE t AS SELECT 1",
            "SET datafusion.execution.batch_size = 1",
        ]),
    );
    assert_eq!(r[0]["type"], "Table", "pyarrow tables: {r:?}");
    assert_eq!(count(&r[0]), sql_count(&store, count_q));
    assert_eq!(r[1]["rows"][0]["name"], "spatial", "{}", r[1]);
    assert_eq!(
        count(&r[1]),
        sql_count(&store, "SELECT count(*) AS n FROM episodes")
    );
    assert_eq!(count(&r[2]), 3, "three demos of task 1: {}", r[2]);
    for refused in &r[3..6] {
        let e = refused["error"]
            .as_str()
            .unwrap_or_else(|| panic!("ran: {refused}"));
        assert!(e.contains("read-only"), "{e}");
    }
    let before = tables(&store);

    // Strangers are refused, whatever they send.
    for bad in ["-", "wrong-token"] {
        let r = server.query(bad, serde_json::json!([count_q]));
        let e = r[0]["error"]
            .as_str()
            .unwrap_or_else(|| panic!("ran: {r:?}"));
        assert!(e.to_lowercase().contains("unauthenticated"), "{e}");
    }

    // A rebuild adds a file; the running endpoint sees its rows at once.
    let old = count(&server.query(tok, serde_json::json!([count_q]))[0]);
    assert_eq!(tables(&store), before, "no query wrote anything");
    let f = "synthetic_task_2_demo.hdf5";
    std::fs::copy(staged.join(f), dir.path().join("incoming").join(f)).unwrap();
    ok(
        &store,
        &["rebuild", "--config", &config.display().to_string()],
    );
    let new = count(&server.query(tok, serde_json::json!([count_q]))[0]);
    assert!(
        new > old,
        "{new} transitions after the rebuild, {old} before"
    );
    assert_eq!(new, sql_count(&store, count_q));

    let health = server.healthz(tok);
    assert_eq!(health["status"], "serving");
    let (status, stderr) = server.terminate();
    assert!(
        status.success(),
        "serve did not stop cleanly on SIGTERM:\n{stderr}"
    );
}

#[test]
fn serve_rebuilds_on_its_schedule_and_reports_it_in_healthz() {
    let dir = tempfile::tempdir().unwrap();
    let (store, staged, config) = rebuilt_store(dir.path());
    let f = "synthetic_task_2_demo.hdf5";
    std::fs::copy(staged.join(f), dir.path().join("incoming").join(f)).unwrap();
    let token = dir.path().join("token");
    std::fs::write(&token, "tok").unwrap();
    // Every 2 seconds (a 6-field expression starts with seconds).
    let server = Server::start(
        &store,
        &[
            "--config",
            &config.display().to_string(),
            "--schedule",
            "*/2 * * * * *",
            "--timezone",
            "Europe/Berlin",
            "--token-file",
            &token.display().to_string(),
        ],
    );
    let deadline = Instant::now() + Duration::from_secs(240);
    let health = loop {
        let h = server.healthz("tok");
        if h["last_rebuild"]["ok"] == true {
            break h;
        }
        assert!(
            Instant::now() < deadline,
            "no scheduled rebuild finished: {h}"
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    assert!(
        health["schedule"]
            .as_str()
            .unwrap()
            .contains("Europe/Berlin"),
        "{health}"
    );
    let rows = sql_json(
        &store,
        "SELECT files_ingested AS n FROM rebuilds ORDER BY started_at",
        &[],
    );
    assert!(
        rows.len() >= 2,
        "the first rebuild and a scheduled one: {rows:?}"
    );
    let ingested: i64 = rows.iter().map(|r| r["n"].as_i64().unwrap()).sum();
    assert_eq!(ingested, 3, "each file ingested once: {rows:?}");
    let (status, stderr) = server.terminate();
    assert!(status.success(), "{stderr}");
    assert!(
        stderr.contains("scheduled rebuild"),
        "runs are logged:\n{stderr}"
    );
    // SIGTERM left no rebuild half done: the lease is free for the next one.
    ok(
        &store,
        &["rebuild", "--config", &config.display().to_string()],
    );
}

#[test]
fn adbc_fetches_frames_with_its_defaults_and_the_bytes_sent_are_the_results() {
    // One file of 320 steps with two 128 px frames each, about 31 MB: the store on
    // which a message passed the 16 MiB ADBC accepts (17 MB, slices carrying all
    // the frames of their batch).
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let demos = dir.path().join("demos").display().to_string();
    #[rustfmt::skip]
    let synth = ["synth", "--out", &demos, "--tasks", "1", "--demos", "20", "--seed", "7",
                 "--min-steps", "16", "--max-steps", "16", "--image-size", "128"];
    ok("unused", &synth);
    ok(&store, &["ingest", "libero", &demos]);
    let server = Server::start(&store, &["--memory-limit", "128MiB"]);
    let queries = serde_json::json!([
        "SELECT * FROM steps",
        // Every output batch of a cross join shares the frames of its build side.
        "SELECT s.*, k.n FROM steps s CROSS JOIN (VALUES (1), (2), (3)) AS k(n)",
    ]);
    let out = py(ADBC_SIZES_CLIENT, &[&server.uri, &queries.to_string()]);
    let results: Vec<Value> = serde_json::from_str(&out).unwrap();
    for (r, rows) in results.iter().zip([320, 960]) {
        assert!(r.get("error").is_none(), "{r}");
        assert_eq!(r["rows"], rows, "{r}");
        let (values, received) = (
            r["values"].as_f64().unwrap(),
            r["received"].as_f64().unwrap(),
        );
        assert!(values > 30e6 * (rows / 320) as f64, "{r}");
        assert!(
            received <= 1.5 * values,
            "{received} bytes sent for {values} bytes of values: {r}"
        );
    }
    let (status, stderr) = server.terminate();
    assert!(status.success(), "{stderr}");
}
