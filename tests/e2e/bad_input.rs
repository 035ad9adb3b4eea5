//! End-to-end: every kind of bad input gets an error naming file, demo and dataset,
//! and leaves the store exactly as it was.

use crate::common::*;
use std::path::{Path, PathBuf};

/// Ingesting `bad` is refused with every part of `expect`; the store is unchanged.
fn refused(dir: &Path, bad: &Path, expect: &[&str]) {
    let store = store_with_fixture(dir);
    let b = bad.display().to_string();
    assert_refused(&store, &["ingest", "libero", &b], bad, expect);
    let n = sql_json(&store, "SELECT count(*) AS n FROM steps", &[]);
    assert_eq!(n[0]["n"], 50);
}

fn edit(dir: &Path, name: &str, f: impl FnOnce(&hdf5::File)) -> PathBuf {
    let (p, file) = fixture_copy(dir, name);
    f(&file);
    drop(file);
    p
}

fn replace<T: hdf5::H5Type>(f: &hdf5::File, path: &str, shape: &[usize], values: &[T]) {
    let (parent, name) = path.rsplit_once('/').unwrap();
    let g = f.group(parent).unwrap();
    g.unlink(name).unwrap();
    g.new_dataset::<T>()
        .shape(shape.to_vec())
        .create(name)
        .unwrap()
        .write_raw(values)
        .unwrap();
}

#[test]
fn truncated_file_leaves_store_unchanged() {
    let d = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture()).unwrap();
    let p = d.path().join("truncated_demo.hdf5");
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    refused(d.path(), &p, &["cannot"]);
}

#[test]
fn not_an_hdf5_file_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("notes_demo.hdf5");
    std::fs::write(&p, "this is not HDF5\n").unwrap();
    refused(d.path(), &p, &["cannot open as HDF5"]);
}

#[test]
fn missing_data_group_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("nodata_demo.hdf5");
    h5_for_editing()
        .create(&p)
        .unwrap()
        .create_group("mask")
        .unwrap();
    refused(d.path(), &p, &["data: missing group `data`"]);
}

#[test]
fn demo_missing_actions_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = edit(d.path(), "noact_demo.hdf5", |f| {
        f.group("data/demo_1").unwrap().unlink("actions").unwrap()
    });
    refused(d.path(), &p, &["data/demo_1/actions: missing dataset"]);
}

#[test]
fn demo_missing_agentview_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = edit(d.path(), "noimg_demo.hdf5", |f| {
        f.group("data/demo_0/obs")
            .unwrap()
            .unlink("agentview_rgb")
            .unwrap()
    });
    refused(
        d.path(),
        &p,
        &["data/demo_0/obs/agentview_rgb: missing dataset"],
    );
}

#[test]
fn length_mismatch_between_actions_and_obs_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = edit(d.path(), "short_demo.hdf5", |f| {
        replace(
            f,
            "data/demo_1/obs/joint_states",
            &[24, 7],
            &[0.0f64; 24 * 7],
        )
    });
    refused(
        d.path(),
        &p,
        &["data/demo_1/obs/joint_states: length mismatch"],
    );
    let p = edit(d.path(), "shortimg_demo.hdf5", |f| {
        replace(
            f,
            "data/demo_1/obs/agentview_rgb",
            &[24, 128, 128, 3],
            &vec![0u8; 24 * 128 * 128 * 3],
        )
    });
    refused(
        d.path(),
        &p,
        &["data/demo_1/obs/agentview_rgb: length mismatch: actions has 25 rows, frames have 24"],
    );
}

#[test]
fn wrong_action_width_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = edit(d.path(), "width_demo.hdf5", |f| {
        replace(f, "data/demo_0/actions", &[25, 6], &[0.0f64; 25 * 6])
    });
    refused(
        d.path(),
        &p,
        &["data/demo_0/actions: expected shape (T, 7), found (25, 6)"],
    );
}

#[test]
fn nan_or_inf_in_actions_is_refused() {
    let d = tempfile::tempdir().unwrap();
    for (name, bad) in [
        ("nan_demo.hdf5", f64::NAN),
        ("inf_demo.hdf5", f64::INFINITY),
    ] {
        let p = edit(d.path(), name, |f| {
            let ds = f.dataset("data/demo_1/actions").unwrap();
            let mut a = ds.read_raw::<f64>().unwrap();
            a[3 * 7 + 2] = bad;
            ds.write_raw(&a).unwrap();
        });
        refused(
            d.path(),
            &p,
            &["data/demo_1/actions: non-finite value", "at step 3, dim 2"],
        );
    }
}

#[test]
fn empty_demo_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("empty_demo.hdf5");
    {
        let f = h5_for_editing().create(&p).unwrap();
        let g = f.create_group("data/demo_0").unwrap();
        g.new_dataset::<f64>()
            .shape([0, 7])
            .create("actions")
            .unwrap();
        g.create_group("obs")
            .unwrap()
            .new_dataset::<u8>()
            .shape([0, 128, 128, 3])
            .create("agentview_rgb")
            .unwrap();
    }
    refused(d.path(), &p, &["data/demo_0/actions: empty demo: 0 steps"]);
}

#[test]
fn good_files_land_and_bad_ones_are_reported() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    let src = d.path().join("src");
    std::fs::create_dir(&src).unwrap();
    std::fs::copy(fixture(), src.join("a_good_demo.hdf5")).unwrap();
    std::fs::write(src.join("b_bad_demo.hdf5"), "garbage").unwrap();
    let out = run(&store, &["ingest", "libero", &src.display().to_string()]);
    assert!(
        !out.status.success(),
        "exit code must be non-zero when a file fails"
    );
    let err = stderr(&out);
    assert!(err.contains("b_bad_demo.hdf5"), "{err}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("ingested 1 of 2 files") && stdout.contains("1 failed"),
        "{stdout}"
    );
    let n = sql_json(&store, "SELECT count(*) AS n FROM episodes", &[]);
    assert_eq!(n[0]["n"], 2);
}

#[test]
fn nan_or_inf_in_proprio_is_refused() {
    let d = tempfile::tempdir().unwrap();
    for (name, dataset, bad) in [
        (
            "nanjoint_demo.hdf5",
            "data/demo_1/obs/joint_states",
            f64::NAN,
        ),
        (
            "infgrip_demo.hdf5",
            "data/demo_0/obs/gripper_states",
            f64::NEG_INFINITY,
        ),
        ("nanee_demo.hdf5", "data/demo_0/obs/ee_states", f64::NAN),
    ] {
        let p = edit(d.path(), name, |f| {
            let ds = f.dataset(dataset).unwrap();
            let width = ds.shape()[1];
            let mut a = ds.read_raw::<f64>().unwrap();
            a[3 * width + 1] = bad;
            ds.write_raw(&a).unwrap();
        });
        let expected = format!("{dataset}: non-finite value");
        refused(d.path(), &p, &[&expected, "at step 3, dim 1"]);
    }
}

#[test]
fn an_external_link_into_another_file_is_refused() {
    let d = tempfile::tempdir().unwrap();
    // The actions live in another file; the demo group links to them.
    let other = d.path().join("elsewhere.h5");
    let f = h5_for_editing().create(&other).unwrap();
    f.new_dataset::<f64>()
        .shape(vec![25, 7])
        .create("actions")
        .unwrap()
        .write_raw(&vec![0.0f64; 25 * 7])
        .unwrap();
    drop(f);
    let p = edit(d.path(), "linked_demo.hdf5", |f| {
        let g = f.group("data/demo_0").unwrap();
        g.unlink("actions").unwrap();
        g.link_external(other.to_str().unwrap(), "/actions", "actions")
            .unwrap();
    });
    refused(
        d.path(),
        &p,
        &["data/demo_0/actions", "an external link into another file"],
    );
    // The same link one level up, where reading a demo would follow it.
    let p = edit(d.path(), "linked_group_demo.hdf5", |f| {
        let data = f.group("data").unwrap();
        data.unlink("demo_1").unwrap();
        data.link_external(other.to_str().unwrap(), "/", "demo_1")
            .unwrap();
    });
    refused(d.path(), &p, &["data/demo_1", "an external link"]);
    // A group linked into itself ends the walk; a soft link is refused by name.
    let p = edit(d.path(), "looped_demo.hdf5", |f| {
        let g = f.group("data/demo_0").unwrap();
        g.link_hard("/data/demo_0", "again").unwrap();
        g.link_soft("/data/demo_1/actions", "alias").unwrap();
    });
    refused(d.path(), &p, &["data/demo_0/alias", "a soft link"]);
}
