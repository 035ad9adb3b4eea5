//! Standard output closed early (`raidstore bank show fx | head -1`): a command
//! whose reader has gone ends quietly with status 0, never with a panic, and a
//! command that fails still says why.

use crate::common::*;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Output, Stdio};

/// Starts `raidstore --store STORE ARGS...` with standard output (and standard
/// error, with `stderr_too`) a pipe.
fn spawn(store: &str, args: &[&str], stderr_too: bool) -> Child {
    Command::new(env!("CARGO_BIN_EXE_raidstore"))
        .arg("--store")
        .arg(store)
        .args(args)
        .env_remove("RAIDSTORE_STORE")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(if stderr_too {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .spawn()
        .expect("raidstore starts")
}

/// Runs with standard output a pipe whose reader is closed before anything is
/// written: every write to it fails with a broken pipe.
fn stdout_closed(store: &str, args: &[&str]) -> Output {
    let mut child = spawn(store, args, true);
    drop(child.stdout.take());
    child.wait_with_output().unwrap()
}

/// Asserts `raidstore ARGS` with standard output closed exits 0 without a panic.
fn assert_quiet(store: &str, args: &[&str]) {
    let out = stdout_closed(store, args);
    let err = stderr(&out);
    assert!(
        !err.contains("panicked"),
        "raidstore {args:?} panicked:\n{err}"
    );
    assert!(
        out.status.success(),
        "raidstore {args:?} with stdout closed: {}\n{err}",
        out.status
    );
    assert!(!err.contains("error:"), "raidstore {args:?}:\n{err}");
}

#[test]
fn a_closed_stdout_ends_every_listing_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synth");
    small_synth(&data, 2, 3, 7);
    let store = dir.path().join("store").display().to_string();
    let data = data.display().to_string();
    ok(&store, &["ingest", "libero", &data]);
    ok(&store, &["features"]);
    let build = [
        "bank",
        "build",
        "fx",
        "--dataset",
        "synthetic_libero",
        "--val-fraction",
        "0.34",
    ];
    ok(&store, &build);
    let m: serde_json::Value =
        serde_json::from_str(&ok(&store, &["bank", "show", "fx", "--json"])).unwrap();
    let episode = m["splits"]["val"][0].as_str().unwrap().to_string();

    let synth_out = dir.path().join("synth2").display().to_string();
    for args in [
        &["bank", "show", "fx"][..],
        &["bank", "show", "fx", "--json"],
        &["bank", "list"],
        &["bank", "resolve", "fx"],
        &["bank", "tag", "fx", "stable"],
        &["bank", "diff", "fx", "fx@stable"],
        &["bank", "verify", "fx"],
        &["bank", "gc", "--dry-run"],
        &["bank", "query", "fx", "--episode", &episode, "--step", "0"],
        &[
            "bank",
            "query",
            "fx",
            "--episode",
            &episode,
            "--step",
            "0",
            "--json",
        ],
        &build,
        &["ingest", "libero", &data],
        &["features"],
        &["stats"],
        &["stats", "--json"],
        &["encoders"],
        &["tables"],
        &["runs", "list"],
        &["sql", "SELECT episode_id FROM episodes"],
        &[
            "synth",
            "--out",
            &synth_out,
            "--tasks",
            "1",
            "--demos",
            "1",
            "--min-steps",
            "4",
            "--max-steps",
            "4",
            "--image-size",
            "8",
        ],
    ] {
        assert_quiet(&store, args);
    }

    // `| head -1`: the reader takes the first line, then goes.
    let mut child = spawn(&store, &["bank", "show", "fx"], true);
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(first.starts_with("bank fx"), "{first}");
    let out = child.wait_with_output().unwrap();
    assert!(!stderr(&out).contains("panicked"), "{}", stderr(&out));
    assert!(out.status.success(), "{}", out.status);

    // `2>&1 | head`: standard error is that closed pipe too.
    let mut child = spawn(&store, &["bank", "show", "fx"], true);
    drop(child.stdout.take());
    drop(child.stderr.take());
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");

    // A command that fails for another reason still fails, and says why.
    let out = stdout_closed(&store, &["bank", "show", "nosuch"]);
    let err = stderr(&out);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    assert!(err.contains("error:") && err.contains("nosuch"), "{err}");
}
