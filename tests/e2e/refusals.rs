//! End-to-end: what raidstore refuses, as a hostile or careless user meets it.
//! Output files are created new under random names (a name planted beside the
//! target is never written through) and stay out of the store however the path is
//! spelled (`missing/..`, a link); a dataset is known by the files its reader
//! reads (a note added beside them, or a store kept inside, changes nothing); a
//! changed source is told as changed; an interrupted export leaves nothing a later
//! one does not remove.

use crate::common::*;
use std::path::Path;
use std::process::{Command, Stdio};

/// The first Delta log file of the store's `steps` table, and its bytes.
fn steps_log(store: &str) -> (std::path::PathBuf, Vec<u8>) {
    let log = Path::new(store).join("tables/steps/_delta_log/00000000000000000000.json");
    let bytes = std::fs::read(&log).unwrap();
    (log, bytes)
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// `raidstore synth` of one tiny task into `out`.
fn synth_into(store: &str, out: &Path) -> std::process::Output {
    let o = out.display().to_string();
    run(
        store,
        &[
            "synth",
            "--out",
            &o,
            "--tasks",
            "1",
            "--demos",
            "1",
            "--min-steps",
            "5",
            "--max-steps",
            "6",
            "--image-size",
            "16",
        ],
    )
}

#[test]
fn a_temporary_name_planted_beside_an_output_is_never_written_through() {
    let tmp = tempfile::tempdir().unwrap();
    let store = store_with_fixture(tmp.path());
    let (log, before) = steps_log(&store);
    let out = tmp.path().join("out");
    std::fs::create_dir(&out).unwrap();
    // The fixed temporary name the writer used to truncate: a link, and a hard link.
    let planted = out.join("synthetic_task_0_demo.hdf5.partial");
    std::os::unix::fs::symlink(&log, &planted).unwrap();
    let said = synth_into(&store, &out);
    assert!(said.status.success(), "{}", stderr(&said));
    assert_eq!(
        std::fs::read(&log).unwrap(),
        before,
        "a store file was overwritten"
    );
    std::fs::remove_file(&planted).unwrap();
    std::fs::remove_file(out.join("synthetic_task_0_demo.hdf5")).unwrap();
    std::fs::hard_link(&log, &planted).unwrap();
    let said = synth_into(&store, &out);
    assert!(said.status.success(), "{}", stderr(&said));
    assert_eq!(
        std::fs::read(&log).unwrap(),
        before,
        "a store file was overwritten"
    );
    ok(&store, &["tables"]);
    // The written file is whole, and no temporary file is left.
    assert_eq!(
        names(&out),
        [
            "synthetic_task_0_demo.hdf5",
            "synthetic_task_0_demo.hdf5.partial"
        ]
    );
    // The final name as a link into the store is refused like any output.
    std::fs::remove_file(out.join("synthetic_task_0_demo.hdf5")).unwrap();
    std::os::unix::fs::symlink(&log, out.join("synthetic_task_0_demo.hdf5")).unwrap();
    let said = synth_into(&store, &out);
    assert!(!said.status.success());
    assert!(
        stderr(&said).contains("inside the store"),
        "{}",
        stderr(&said)
    );
    assert_eq!(std::fs::read(&log).unwrap(), before);
}

#[test]
fn a_missing_folder_then_dotdot_does_not_lead_into_the_store() {
    let tmp = tempfile::tempdir().unwrap();
    let store = store_with_fixture(tmp.path());
    let before = tables(&store);
    let into_store = |rest: &str| {
        tmp.path()
            .join(format!("nosuch/../store/{rest}"))
            .display()
            .to_string()
    };
    let out = synth_into(&store, Path::new(&into_store("tables/syn")));
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("inside the store"),
        "{}",
        stderr(&out)
    );
    let evil = into_store("tables/episodes/_delta_log/evil");
    let out = run(
        &store,
        &[
            "export",
            "lerobot",
            "--dataset",
            "libero_spatial",
            "--video",
            "none",
            "--out",
            &evil,
        ],
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("inside the store"),
        "{}",
        stderr(&out)
    );
    for args in [
        vec!["sql", "SELECT 1", "--output", &evil],
        vec!["bank", "export", "none", "--out", &evil],
    ] {
        let out = run(&store, &args);
        assert!(!out.status.success());
        let err = stderr(&out);
        assert!(
            err.contains("inside the store") || err.contains("no bank"),
            "{err}"
        );
    }
    assert!(!tmp.path().join("nosuch").exists());
    assert!(!tmp.path().join("store/tables/syn").exists());
    assert!(!tmp
        .path()
        .join("store/tables/episodes/_delta_log/evil")
        .exists());
    assert_eq!(tables(&store), before);
    // A missing folder outside the store is told once, naming the path.
    let missing = tmp.path().join("nosuch/out.csv").display().to_string();
    let err = stderr(&run(&store, &["sql", "SELECT 1", "--output", &missing]));
    assert_eq!(err.matches("does not exist").count(), 1, "{err}");
}

#[test]
fn a_dataset_is_known_by_the_files_its_reader_reads() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("ds");
    copy_tree(&lerobot_fixture("v3_image"), &data);
    let store = tmp.path().join("store").display().to_string();
    let d = data.display().to_string();
    ok(&store, &["ingest", "lerobot", &d]);
    let before = tables(&store);
    // A note beside the data: the same dataset, nothing added.
    std::fs::write(data.join("README.md"), "# my dataset\n").unwrap();
    let again = ok(&store, &["ingest", "lerobot", &d]);
    assert!(
        again.contains("already ingested") && again.contains("as dataset `ds`"),
        "{again}"
    );
    assert_eq!(tables(&store), before);
    // Ingested from inside, into the default store there: run twice, one copy.
    for _ in 0..2 {
        let out = Command::new(env!("CARGO_BIN_EXE_raidstore"))
            .args(["ingest", "lerobot", "."])
            .current_dir(&data)
            .env_remove("RAIDSTORE_STORE")
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let inner = data.join("raidstore-data").display().to_string();
    let n = sql_json(&inner, "SELECT count(*) AS n FROM episodes", &[]);
    assert_eq!(
        n[0]["n"], 3,
        "the store inside the dataset is not part of it"
    );
    // Another reading asked for: told where the source is, and why nothing is added.
    let said = ok(&store, &["ingest", "lerobot", &d, "--dataset", "other"]);
    assert!(
        said.contains("as dataset `ds`") && said.contains("a source is in a store once"),
        "{said}"
    );
    // A changed dataset at the same path is refused as changed, then replaced.
    let info = data.join("meta/info.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&info).unwrap()).unwrap();
    v["robot_type"] = "franka".into();
    std::fs::write(&info, v.to_string()).unwrap();
    let out = run(&store, &["ingest", "lerobot", &d]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("changed since it was ingested") && err.contains("--replace"),
        "{err}"
    );
    assert_eq!(tables(&store), before);
    ok(&store, &["ingest", "lerobot", &d, "--replace"]);
    let n = sql_json(&store, "SELECT count(*) AS n FROM episodes", &[]);
    assert_eq!(n[0]["n"], 3, "the new version replaced the old, never both");
}

/// Fixture dataset `name` under `tests/data/lerobot/`.
fn lerobot_fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/lerobot")
        .join(name)
}

#[test]
fn a_bad_dataset_fails_alone_and_the_run_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("all/good");
    let huge = tmp.path().join("all/huge");
    copy_tree(&lerobot_fixture("v3_image"), &good);
    copy_tree(&lerobot_fixture("v3_video"), &huge);
    let info = huge.join("meta/info.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&info).unwrap()).unwrap();
    v["features"]["observation.images.image"]["shape"] = serde_json::json!([100000, 100000, 3]);
    std::fs::write(&info, v.to_string()).unwrap();
    // A FIFO beside the datasets, and one inside a dataset: neither blocks the run.
    for fifo in [tmp.path().join("all/pipe"), good.join("pipe")] {
        assert!(Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
    }
    let store = tmp.path().join("store").display().to_string();
    let all = tmp.path().join("all").display().to_string();
    let out = run(&store, &["ingest", "lerobot", &all]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("features.observation.images.image.shape")
            && err.contains("each side must be"),
        "{err}"
    );
    assert!(
        !err.contains("panicked") && !err.contains("memory allocation"),
        "{err}"
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("ingested 1 of 2"), "{said}");
    let rows = sql_json(&store, "SELECT count(*) AS n FROM episode_stats", &[]);
    assert!(
        rows[0]["n"].as_i64().unwrap() > 0,
        "the good dataset got its statistics"
    );
}

#[test]
fn an_interrupted_export_leaves_nothing_that_outlives_it() {
    let tmp = tempfile::tempdir().unwrap();
    let store = store_with_fixture(tmp.path());
    let out = tmp.path().join("exports/ds");
    std::fs::create_dir_all(tmp.path().join("exports")).unwrap();
    let o = out.display().to_string();
    let export = |extra: &[&str]| {
        let mut args = vec![
            "--store",
            &store,
            "export",
            "lerobot",
            "--dataset",
            "libero_spatial",
            "--out",
            &o,
        ];
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_raidstore"))
            .args(&args)
            .env_remove("RAIDSTORE_STORE")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    // Stopped politely (SIGTERM) and outright (SIGKILL) while it encodes.
    for signal in ["-TERM", "-KILL"] {
        let mut child = export(&["--video", "av1", "--crf", "1"]);
        let staging = wait_for_staging(&tmp.path().join("exports"));
        assert!(staging.is_some(), "the export never started writing");
        let status = Command::new("kill")
            .arg(signal)
            .arg(child.id().to_string())
            .status()
            .unwrap();
        assert!(status.success());
        let _ = child.wait();
        if signal == "-TERM" {
            assert_eq!(
                names(&tmp.path().join("exports")),
                Vec::<String>::new(),
                "SIGTERM cleans up"
            );
        }
    }
    // What the killed one left, the next export removes.
    let child = export(&["--video", "none"]);
    let done = child.wait_with_output().unwrap();
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    assert_eq!(names(&tmp.path().join("exports")), ["ds"]);
    // A link to an empty folder is followed, the link left as it is.
    let real = tmp.path().join("real");
    std::fs::create_dir(&real).unwrap();
    let link = tmp.path().join("link");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let l = link.display().to_string();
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
            &l,
        ],
    );
    assert!(real.join("meta/info.json").is_file());
    // A file as --out is told as a file; a rate factor AV1 does not honour is refused.
    let file = real.join("meta/info.json").display().to_string();
    let err = stderr(&run(
        &store,
        &[
            "export",
            "lerobot",
            "--dataset",
            "libero_spatial",
            "--out",
            &file,
        ],
    ));
    assert!(err.contains("is a file, not a folder"), "{err}");
    let fresh = tmp.path().join("fresh").display().to_string();
    let err = stderr(&run(
        &store,
        &[
            "export",
            "lerobot",
            "--dataset",
            "libero_spatial",
            "--out",
            &fresh,
            "--crf",
            "0",
        ],
    ));
    assert!(err.contains("--crf 0: av1 takes 1 to 63"), "{err}");
    assert!(!Path::new(&fresh).exists());
}

/// The staging folder an export is writing in `parent`, once it appears (10 s at most).
fn wait_for_staging(parent: &Path) -> Option<std::path::PathBuf> {
    for _ in 0..200 {
        let found = std::fs::read_dir(parent).unwrap().flatten().find(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.contains("raidstore-staging") && !n.ends_with(".lock")
        });
        if let Some(e) = found {
            // Well into the export: its encoders are running.
            std::thread::sleep(std::time::Duration::from_millis(300));
            return Some(e.path());
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    None
}

#[test]
fn flags_that_mean_nothing_are_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let store = tmp.path().join("store").display().to_string();
    let f = fixture().display().to_string();
    let err = stderr(&run(&store, &["ingest", "libero", &f, "--dataset", ""]));
    assert!(
        err.contains("--dataset") && err.contains("cannot be empty"),
        "{err}"
    );
    let err = stderr(&run(&store, &["eval", "--run", "x", "--max-steps", "0"]));
    assert!(
        err.contains("--max-steps") && err.contains("1 or more"),
        "{err}"
    );
    let err = stderr(&run(&store, &["sim", "collect", "--dataset", ""]));
    assert!(
        err.contains("--dataset") && err.contains("cannot be empty"),
        "{err}"
    );
}
