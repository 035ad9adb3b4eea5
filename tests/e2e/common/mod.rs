//! Helpers shared by the end-to-end tests: run the binary, find fixtures and the
//! project venv, build bad input files from the real fixture.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The real LIBERO file written by LIBERO's own dataset script.
pub fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/libero_spatial_task0_demo.hdf5")
}

/// The project's Python (set up by `make setup`).
pub fn python() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        p.exists(),
        "{} missing: run `make setup` first",
        p.display()
    );
    p
}

/// Copies the folder `from` to `to`.
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let p = entry.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

/// Runs `raidstore --store STORE ARGS...` with extra environment.
pub fn run_env(store: &str, args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_raidstore"));
    cmd.arg("--store").arg(store).args(args);
    cmd.env_remove("RAIDSTORE_STORE");
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().expect("raidstore runs")
}

/// Runs `raidstore --store STORE ARGS...`.
pub fn run(store: &str, args: &[&str]) -> Output {
    run_env(store, args, &[])
}

/// Runs and asserts success; returns stdout.
pub fn ok(store: &str, args: &[&str]) -> String {
    let out = run(store, args);
    assert!(
        out.status.success(),
        "raidstore {args:?} failed:\n{}",
        stderr(&out)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Standard error as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

/// Runs a SQL query and returns the rows as JSON objects.
pub fn sql_json(store: &str, query: &str, extra: &[&str]) -> Vec<serde_json::Value> {
    let mut args = vec!["sql", query, "--format", "json"];
    args.extend_from_slice(extra);
    let text = ok(store, &args);
    let v: serde_json::Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    v.as_array().unwrap().clone()
}

/// `raidstore tables` output: what must not change when an ingest is refused.
pub fn tables(store: &str) -> String {
    ok(store, &["tables"])
}

/// Runs a Python script with the venv's interpreter; returns stdout.
pub fn py(script: &str, args: &[&str]) -> String {
    let out = Command::new(python())
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(out.status.success(), "python failed:\n{}", stderr(&out));
    String::from_utf8(out.stdout).unwrap()
}

/// A copy of the fixture at `dir/name`, opened read-write for editing.
pub fn fixture_copy(dir: &Path, name: &str) -> (PathBuf, hdf5::File) {
    let p = dir.join(name);
    std::fs::copy(fixture(), &p).unwrap();
    let f = h5_for_editing().open_rw(&p).unwrap();
    (p, f)
}

/// How tests open or create the HDF5 files they edit: without HDF5's file lock.
/// libhdf5 takes the lock on a descriptor without close-on-exec, so a `raidstore`
/// that another test spawns while the file is open inherits the descriptor and
/// holds the lock for its whole life; the next ingest of the file then fails with
/// "unable to lock file" (EAGAIN). The tests' own edits need no lock.
pub fn h5_for_editing() -> hdf5::FileBuilder {
    let mut b = hdf5::File::with_options();
    b.with_fapl(|p| p.file_locking(false));
    b
}

/// A store under `dir` that already holds the good fixture, so "unchanged" is a real check.
pub fn store_with_fixture(dir: &Path) -> String {
    let store = dir.join("store").display().to_string();
    ok(
        &store,
        &["ingest", "libero", &fixture().display().to_string()],
    );
    store
}

/// Runs the ingest `args` of the bad file `bad` against `store` and checks the promise
/// for bad input: failure, an error naming the file and every part of `expect`, and
/// the store exactly as it was (same Delta versions, same row counts).
pub fn assert_refused(store: &str, args: &[&str], bad: &Path, expect: &[&str]) {
    let before = tables(store);
    let out = run(store, args);
    assert!(
        !out.status.success(),
        "bad input {} accepted",
        bad.display()
    );
    let err = stderr(&out);
    assert!(
        err.contains(&bad.display().to_string()),
        "error does not name the file:\n{err}"
    );
    for e in expect {
        assert!(err.contains(e), "error lacks `{e}`:\n{err}");
    }
    assert_eq!(tables(store), before, "store changed");
}

/// Runs `query` and writes its result to the Parquet file `out` (read back with pyarrow).
pub fn sql_to_parquet(store: &str, query: &str, out: &str) {
    ok(
        store,
        &["sql", query, "--format", "parquet", "--output", out],
    );
}

/// Writes a small synthetic dataset (`tasks` x `demos` episodes of 12-16 steps,
/// 32 px frames) to `out`.
pub fn small_synth(out: &Path, tasks: usize, demos: usize, seed: u64) {
    let (o, t, d, s) = (
        out.display().to_string(),
        tasks.to_string(),
        demos.to_string(),
        seed.to_string(),
    );
    let args = [
        "synth",
        "--out",
        &o,
        "--tasks",
        &t,
        "--demos",
        &d,
        "--seed",
        &s,
        "--min-steps",
        "12",
        "--max-steps",
        "16",
        "--image-size",
        "32",
    ];
    ok("unused", &args);
}

/// A loopback port that is free now (a process started next can bind it).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Waits until `port` on loopback accepts connections, at most `within`; the
/// failure names `what` should have started.
pub fn wait_for_port(port: u16, what: &str, within: std::time::Duration) {
    let deadline = std::time::Instant::now() + within;
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(std::time::Instant::now() < deadline, "{what} did not start");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// What `child` announces once it listens: the rest of its first line of standard
/// output after `prefix` (its standard output stays open).
pub fn announced(child: &mut std::process::Child, prefix: &str) -> String {
    use std::io::BufRead;
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.as_mut().expect("stdout is piped"))
        .read_line(&mut line)
        .unwrap();
    line.trim()
        .strip_prefix(prefix)
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string()
}

/// A moto_server on a free loopback port, killed on drop.
pub struct Moto {
    child: std::process::Child,
    /// Its endpoint URL.
    pub endpoint: String,
}

impl Moto {
    /// Starts one and waits until it accepts connections.
    pub fn start() -> Moto {
        let port = free_port();
        let bin = python().parent().unwrap().join("moto_server");
        let child = Command::new(&bin)
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", bin.display()));
        wait_for_port(port, "moto_server", std::time::Duration::from_secs(30));
        Moto {
            child,
            endpoint: format!("http://127.0.0.1:{port}"),
        }
    }

    /// The AWS variables that point a client at it.
    pub fn env(&self) -> Vec<(&'static str, String)> {
        vec![
            ("AWS_ENDPOINT_URL", self.endpoint.clone()),
            ("AWS_ACCESS_KEY_ID", "testing".into()),
            ("AWS_SECRET_ACCESS_KEY", "testing".into()),
            ("AWS_REGION", "us-east-1".into()),
            ("AWS_ALLOW_HTTP", "true".into()),
        ]
    }

    /// Creates bucket `name` on the moto server (an S3 CreateBucket call).
    pub fn create_bucket(&self, name: &str) {
        let script = "import sys, boto3\n\
            boto3.client('s3', endpoint_url=sys.argv[1], aws_access_key_id='testing', \
            aws_secret_access_key='testing', region_name='us-east-1').create_bucket(Bucket=sys.argv[2])";
        py(script, &[&self.endpoint, name]);
    }

    /// Writes the bytes of local file `from` as object `key` of `bucket`.
    pub fn upload(&self, bucket: &str, key: &str, from: &Path) {
        let script = "import sys, boto3\n\
            boto3.client('s3', endpoint_url=sys.argv[1], aws_access_key_id='testing', \
            aws_secret_access_key='testing', region_name='us-east-1')\
            .upload_file(sys.argv[4], sys.argv[2], sys.argv[3])";
        let from = from.display().to_string();
        py(script, &[&self.endpoint, bucket, key, &from]);
    }

    /// Runs raidstore against `store` with its environment.
    pub fn run(&self, store: &str, args: &[&str]) -> std::process::Output {
        let env = self.env();
        let pairs: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();
        run_env(store, args, &pairs)
    }

    /// Runs and asserts success; returns stdout.
    pub fn ok(&self, store: &str, args: &[&str]) -> String {
        let out = self.run(store, args);
        assert!(
            out.status.success(),
            "raidstore {args:?} on S3 failed:\n{}",
            stderr(&out)
        );
        String::from_utf8(out.stdout).unwrap()
    }
}

impl Drop for Moto {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The pipeline file of the rebuild and serve tests: the synthetic LIBERO files
/// under `incoming/`, the built-in encoder, one bank.
pub const PIPELINE: &str = r#"
[[source]]
format = "libero"
paths = ["incoming/*.hdf5"]

[[encoder]]
encoder = "builtin"

[[bank]]
name = "spatial"
dataset = "synthetic_libero"
val_fraction = 0.25
"#;

/// LeRobot's venv (`make setup` installs lerobot 0.4.4 there).
pub fn lerobot_python() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv-lerobot/bin/python");
    assert!(
        p.exists(),
        "{} missing: run `make setup` first",
        p.display()
    );
    p
}

/// Runs `script` (under `tests/data/`) with LeRobot's venv, offline; returns stdout.
pub fn lerobot_script(script: &str, args: &[&str]) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(script);
    let out = Command::new(lerobot_python())
        .arg(&path)
        .args(args)
        .env("HF_HUB_OFFLINE", "1")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{script} {args:?} failed:\n{}",
        stderr(&out)
    );
    String::from_utf8(out.stdout).unwrap()
}
