//! End-to-end: a Ballista scheduler and two executors, started from this binary as
//! local processes (`raidstore cluster scheduler|executor`), answer the store's
//! queries (`sql --cluster`) with the same rows as `raidstore sql` in process, and
//! the executors did the work (their shuffle folders hold the job).

use crate::common::*;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// A scheduler and its executors, killed when dropped.
struct Cluster {
    children: Vec<Child>,
    url: String,
    work_dirs: Vec<tempfile::TempDir>,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn raidstore() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_raidstore"));
    cmd.env_remove("RAIDSTORE_STORE");
    cmd
}

impl Cluster {
    /// A scheduler on a free port and `executors` executors, each running two tasks
    /// at once, registered with it.
    fn start(executors: usize) -> Cluster {
        let mut scheduler = raidstore()
            .args(["cluster", "scheduler", "--bind", "127.0.0.1:0"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let url = announced(&mut scheduler, "ballista scheduler listening on ");
        let scheduler_addr = url.strip_prefix("df://").unwrap().to_string();
        let mut cluster = Cluster {
            children: vec![scheduler],
            url,
            work_dirs: Vec::new(),
        };
        for _ in 0..executors {
            let (flight, grpc) = (free_port(), free_port());
            let work = tempfile::tempdir().unwrap();
            let child = raidstore()
                .args(["cluster", "executor", "--scheduler", &scheduler_addr])
                .args([
                    "--port",
                    &flight.to_string(),
                    "--grpc-port",
                    &grpc.to_string(),
                ])
                .args(["--concurrent-tasks", "2", "--work-dir"])
                .arg(work.path())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            cluster.children.push(child);
            cluster.work_dirs.push(work);
            wait_for_port(flight, "an executor", Duration::from_secs(60));
            wait_for_port(grpc, "an executor", Duration::from_secs(60));
        }
        // Registration is the executor's first call to the scheduler, once it serves.
        std::thread::sleep(Duration::from_secs(1));
        cluster
    }

    /// Whether any executor's shuffle folder holds a job's files.
    fn ran_a_job(&self) -> bool {
        self.work_dirs
            .iter()
            .any(|d| std::fs::read_dir(d.path()).unwrap().next().is_some())
    }
}

/// The rows of `query` as JSON, run in process or on `cluster`.
fn rows(store: &str, query: &str, cluster: Option<&str>) -> Vec<serde_json::Value> {
    match cluster {
        None => sql_json(store, query, &[]),
        // A query the cluster cannot finish fails the test instead of hanging it.
        Some(url) => sql_json(store, query, &["--cluster", url, "--timeout", "120s"]),
    }
}

fn small_store(dir: &Path) -> String {
    let data = dir.join("synth");
    small_synth(&data, 3, 3, 7);
    let store = dir.join("store").display().to_string();
    ok(&store, &["ingest", "libero", &data.display().to_string()]);
    ok(&store, &["features", "--encoder", "builtin"]);
    store
}

#[test]
fn a_scheduler_and_two_executors_answer_the_transitions_group_by_as_sql_does() {
    let dir = tempfile::tempdir().unwrap();
    let store = small_store(dir.path());
    let cluster = Cluster::start(2);
    let queries = [
        "SELECT task, task_name, count(DISTINCT episode_id) AS episodes, count(*) AS transitions, \
         count(feat_next) AS with_features, min(step) AS first, max(next_step) AS last, \
         round(avg(action[1]), 6) AS mean_dx FROM transitions GROUP BY 1, 2 ORDER BY 1",
        "SELECT e.task_index, count(*) AS steps FROM steps s JOIN episodes e USING (episode_id) \
         GROUP BY 1 ORDER BY 1",
        "SELECT count(*) AS n, count(DISTINCT source_sha256) AS files FROM sources",
    ];
    for q in queries {
        let local = rows(&store, q, None);
        assert!(!local.is_empty(), "{q}");
        assert_eq!(rows(&store, q, Some(&cluster.url)), local, "{q}");
    }
    assert!(cluster.ran_a_job(), "the executors wrote no shuffle files");
}

#[test]
fn a_cluster_url_that_is_not_a_scheduler_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store").display().to_string();
    let out = run(
        &store,
        &["sql", "SELECT 1", "--cluster", "http://localhost:50050"],
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("expected df://HOST:PORT"),
        "{}",
        stderr(&out)
    );
}
