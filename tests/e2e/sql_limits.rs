//! End-to-end: `raidstore sql` is bounded. It never writes inside the store, stops a
//! query at its memory limit or its timeout with a message naming the flag, prints
//! long cells cut short, ends quietly when its reader leaves, and reports a broken
//! table in one line.

use crate::common::*;
use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};

/// The error line of a failed run (asserting it failed).
fn failure(store: &str, args: &[&str]) -> String {
    let out = run(store, args);
    assert!(!out.status.success(), "raidstore {args:?} succeeded");
    stderr(&out)
}

/// Every file under `dir` with its bytes, to show nothing in it changed.
fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else {
                files.push((p.display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    files.sort();
    files
}

#[test]
fn output_inside_the_store_is_refused_and_the_store_unchanged() {
    let d = tempfile::tempdir().unwrap();
    let store = store_with_fixture(d.path());
    let root = Path::new(&store);
    let before = snapshot(root);
    let log = root.join("tables/episodes/_delta_log/00000000000000000000.json");
    assert!(log.exists(), "fixture store has no {}", log.display());
    let via_dotdot = d.path().join("elsewhere/../store/tables/x.json");
    std::fs::create_dir(d.path().join("elsewhere")).unwrap();
    for target in [log.clone(), root.join("out.csv"), via_dotdot] {
        let t = target.display().to_string();
        for format in ["json", "csv", "parquet", "table"] {
            let err = failure(
                &store,
                &["sql", "SELECT 1 AS one", "--format", format, "--output", &t],
            );
            assert!(err.contains(&t), "error does not name the path:\n{err}");
            assert!(err.contains("inside the store"), "{err}");
            assert!(
                err.contains(&std::fs::canonicalize(root).unwrap().display().to_string()),
                "error does not name the store:\n{err}"
            );
        }
    }
    assert_eq!(snapshot(root), before, "the store changed");
    // Beside the store, output is written as before.
    let beside = d.path().join("one.json");
    ok(
        &store,
        &[
            "sql",
            "SELECT 1 AS one",
            "--format",
            "json",
            "--output",
            &beside.display().to_string(),
        ],
    );
    assert_eq!(
        std::fs::read_to_string(beside).unwrap().trim(),
        r#"[{"one":1}]"#
    );
}

#[test]
fn a_hard_link_into_the_store_is_refused_and_output_replaces_never_truncates() {
    let d = tempfile::tempdir().unwrap();
    let store = store_with_fixture(d.path());
    let root = Path::new(&store);
    let before = snapshot(root);
    let log = root.join("tables/episodes/_delta_log/00000000000000000000.json");
    let link = d.path().join("out.json");
    std::fs::hard_link(&log, &link).unwrap();
    let t = link.display().to_string();
    let err = failure(
        &store,
        &["sql", "SELECT 1 AS one", "--format", "json", "--output", &t],
    );
    assert!(
        err.contains(&t) && err.contains("inside the store"),
        "{err}"
    );
    assert_eq!(snapshot(root), before, "the store changed");
    ok(&store, &["tables"]);
    // Output onto an existing file outside the store replaces it whole.
    let out = d.path().join("replaced.json");
    std::fs::write(&out, "a longer file than the result will be").unwrap();
    let o = out.display().to_string();
    ok(
        &store,
        &["sql", "SELECT 1 AS one", "--format", "json", "--output", &o],
    );
    assert_eq!(
        std::fs::read_to_string(&out).unwrap().trim(),
        r#"[{"one":1}]"#
    );
}

#[test]
fn bank_export_inside_the_store_is_refused_and_a_missing_folder_named() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("synth");
    small_synth(&data, 2, 3, 7);
    let store = d.path().join("store").display().to_string();
    ok(&store, &["ingest", "libero", &data.display().to_string()]);
    ok(&store, &["features"]);
    ok(
        &store,
        &["bank", "build", "b1", "--dataset", "synthetic_libero"],
    );
    let root = Path::new(&store);
    let before = snapshot(root);
    let log = root.join("tables/episodes/_delta_log/00000000000000000000.json");
    let link = d.path().join("linked.arrow");
    std::fs::hard_link(&log, &link).unwrap();
    for target in [log.clone(), root.join("b1.arrow"), link] {
        let t = target.display().to_string();
        let err = failure(&store, &["bank", "export", "b1", "--out", &t]);
        assert!(
            err.contains(&t) && err.contains("inside the store"),
            "{err}"
        );
    }
    assert_eq!(snapshot(root), before, "the store changed");
    ok(&store, &["tables"]);
    let missing = d.path().join("nonexistent/dir/x.arrow");
    let m = missing.display().to_string();
    let err = failure(&store, &["bank", "export", "b1", "--out", &m]);
    assert!(err.contains(&m) && err.contains("does not exist"), "{err}");
    assert!(!err.contains(".partial"), "{err}");
    let good = d.path().join("b1.arrow");
    ok(
        &store,
        &["bank", "export", "b1", "--out", &good.display().to_string()],
    );
    assert!(std::fs::metadata(&good).unwrap().len() > 0);
}

#[test]
fn a_query_over_the_memory_limit_is_refused_naming_the_flag() {
    let d = tempfile::tempdir().unwrap();
    let store = store_with_fixture(d.path());
    // 50 x 50 pairs of 49 KB frames, about 250 MB for DISTINCT to hold; 2500 new
    // values of 100 KB to return. (The frames of a plain cross join are shared, not
    // copied, so only new values make a big result.)
    for q in [
        "SELECT DISTINCT a.agentview_rgb, b.agentview_rgb FROM steps a, steps b",
        "SELECT repeat('x', 100000) FROM steps a, steps b",
    ] {
        let err = failure(&store, &["sql", q, "--memory-limit", "32MiB"]);
        assert!(
            err.contains("query exceeded the memory limit of 32 MiB")
                && err.contains("(--memory-limit)"),
            "{q}:\n{err}"
        );
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    }
    // The default limit holds both.
    let rows = sql_json(
        &store,
        "SELECT count(*) AS n FROM \
         (SELECT DISTINCT a.agentview_rgb, b.agentview_rgb FROM steps a, steps b)",
        &[],
    );
    assert_eq!(rows[0]["n"], 2500);
}

#[test]
fn an_endless_query_stops_at_the_timeout_naming_the_flag() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    for q in [
        "SELECT count(*) FROM generate_series(1, 100000000000)",
        "WITH RECURSIVE r(n) AS (SELECT 1 UNION ALL SELECT n + 1 FROM r) SELECT count(*) FROM r",
    ] {
        let err = failure(&store, &["sql", q, "--timeout", "1s"]);
        assert!(
            err.contains("error: query timed out after 1 s (--timeout)"),
            "{q}:\n{err}"
        );
    }
}

#[test]
fn limit_flags_refuse_what_they_cannot_read() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    let err = failure(&store, &["sql", "SELECT 1", "--memory-limit", "lots"]);
    assert!(err.contains("invalid size `lots`"), "{err}");
    let err = failure(&store, &["sql", "SELECT 1", "--timeout", "soon"]);
    assert!(err.contains("invalid duration `soon`"), "{err}");
    // Both spellings of each are read.
    for (m, t) in [("512MB", "30"), ("2GiB", "1m30s")] {
        ok(
            &store,
            &["sql", "SELECT 1", "--memory-limit", m, "--timeout", t],
        );
    }
}

#[test]
fn table_format_cuts_a_megabyte_cell() {
    let d = tempfile::tempdir().unwrap();
    let store = store_with_fixture(d.path());
    let out = ok(
        &store,
        &[
            "sql",
            "SELECT arrow_cast(repeat('é', 1000000), 'Utf8View') AS s, 1 AS n",
        ],
    );
    let row = out.lines().nth(3).unwrap();
    assert!(
        row.starts_with(&format!("| {}… |", "é".repeat(59))),
        "{row}"
    );
    assert!(out.len() < 1000, "{} bytes of output", out.len());
    // The episodes row with its long attrs: every line of the table is bounded too.
    let out = ok(&store, &["sql", "SELECT * FROM episodes"]);
    let columns = out.lines().nth(1).unwrap().matches('|').count() - 1;
    for line in out.lines() {
        assert!(
            line.chars().count() <= columns * (60 + 3) + 1,
            "line of {} chars",
            line.chars().count()
        );
    }
    assert!(out.ends_with("(2 rows)\n"), "{out}");
}

#[test]
fn a_reader_that_leaves_early_ends_the_command_quietly() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    // Standard output and standard error share one pipe, as in `2>&1 | head`.
    let (mut reader, writer) = std::io::pipe().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_raidstore"))
        .args([
            "--store",
            &store,
            "sql",
            "SELECT * FROM generate_series(1, 5000000)",
        ])
        .args(["--format", "csv"])
        .env_remove("RAIDSTORE_STORE")
        .stdout(writer.try_clone().unwrap())
        .stderr(writer)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    let mut head = [0u8; 100];
    reader.read_exact(&mut head).unwrap();
    drop(reader);
    let status = child.wait().unwrap();
    use std::os::unix::process::ExitStatusExt;
    assert!(
        status.code() == Some(0) || status.signal() == Some(13),
        "exit {status:?} (101 is a panic)"
    );
}

#[test]
fn a_broken_table_is_reported_in_one_line_naming_it() {
    let d = tempfile::tempdir().unwrap();
    let store = store_with_fixture(d.path());
    let log = Path::new(&store).join("tables/episodes/_delta_log");
    for e in std::fs::read_dir(&log).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "json") {
            std::fs::write(&p, "{ not json\n").unwrap();
        }
    }
    let out = run_env(
        &store,
        &["sql", "SELECT count(*) FROM episodes"],
        &[("RUST_BACKTRACE", "1")],
    );
    assert!(!out.status.success());
    let err = stderr(&out);
    assert_eq!(err.trim_end().lines().count(), 1, "not one line:\n{err}");
    assert!(
        err.contains("`episodes`"),
        "error does not name the table:\n{err}"
    );
    // The detail is there for whoever asks for it.
    let out = run_env(
        &store,
        &["sql", "SELECT count(*) FROM episodes"],
        &[("RUST_BACKTRACE", "1"), ("RAIDSTORE_LOG", "debug")],
    );
    assert!(stderr(&out).lines().count() > 1, "{}", stderr(&out));
}

/// Makes every file and folder under `dir` read-only, or writable again.
fn set_writable(dir: &Path, writable: bool) {
    use std::os::unix::fs::PermissionsExt;
    let mut todo = vec![dir.to_path_buf()];
    while let Some(p) = todo.pop() {
        let is_dir = p.is_dir();
        let mode = match (is_dir, writable) {
            (true, true) => 0o755,
            (true, false) => 0o555,
            (false, true) => 0o644,
            (false, false) => 0o444,
        };
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        if is_dir {
            todo.extend(std::fs::read_dir(&p).unwrap().map(|e| e.unwrap().path()));
        }
    }
}

#[test]
fn a_read_only_store_fails_in_one_line_without_a_panic() {
    use std::os::unix::fs::PermissionsExt;
    let d = tempfile::tempdir().unwrap();
    let store = store_with_fixture(d.path());
    let synth = d.path().join("synth");
    small_synth(&synth, 1, 1, 0);
    let synth = synth.display().to_string();
    let args = ["--store", &store, "ingest", "libero", &synth];
    let as_root = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| o.stdout == b"0\n");
    let before = tables(&store);
    set_writable(Path::new(&store), false);
    let out = if as_root {
        // Permissions do not stop root: write as `nobody`, to whom the store (owned by
        // root) is read-only.
        std::fs::set_permissions(d.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
        let Ok(out) = Command::new("setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups"])
            .arg(env!("CARGO_BIN_EXE_raidstore"))
            .args(args)
            .env_remove("RAIDSTORE_STORE")
            .env_remove("RAIDSTORE_LOG")
            .env("RUST_BACKTRACE", "1")
            .output()
        else {
            eprintln!("skipped: running as root without setpriv to drop privileges");
            return;
        };
        out
    } else {
        run_env(&store, &args[2..], &[("RUST_BACKTRACE", "1")])
    };
    set_writable(Path::new(&store), true);
    assert!(
        !out.status.success(),
        "ingest into a read-only store succeeded"
    );
    let err = stderr(&out);
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains("Permission denied"), "{err}");
    let errors: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(
        errors.len() <= 2,
        "more than the error and the summary:\n{err}"
    );
    assert!(
        errors.iter().any(
            |l| l.starts_with("error: ") && l.contains(".hdf5: commit failed: table `steps`: ")
        ),
        "{err}"
    );
    assert_eq!(tables(&store), before, "the store changed");
}
