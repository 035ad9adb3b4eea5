//! End-to-end: ROS 2 MCAP logs written by the official writers (Python `mcap` +
//! `mcap-ros2-support`, and the Rust `mcap` crate for JSON channels) ingest into the
//! same tables as LIBERO files, with the same guarantees.

use crate::common::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const TOPICS: &[&str] = &[
    "--image-topic",
    "/agentview/image",
    "--wrist-image-topic",
    "/wrist/image",
    "--action-topic",
    "/action",
    "--joint-topic",
    "/joint_states",
];

/// Writes the MCAP log of `demo` of the LIBERO fixture with the Python writers.
fn log_of(dir: &Path, name: &str, demo: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/libero_to_mcap.py");
    let status = std::process::Command::new(python())
        .arg(&script)
        .arg(fixture())
        .arg(demo)
        .arg(&out)
        .args(extra)
        .status()
        .unwrap();
    assert!(status.success(), "libero_to_mcap.py failed");
    out
}

fn ingest_mcap(store: &str, file: &Path, extra: &[&str]) -> std::process::Output {
    let f = file.display().to_string();
    let mut args = vec!["ingest", "mcap", &f];
    args.extend_from_slice(TOPICS);
    args.extend_from_slice(extra);
    run(store, &args)
}

/// Compares the MCAP episode with the HDF5 demo_0 episode: same step count, actions
/// to 1e-6, and frames equal up to the vertical flip (or within `jpeg_tol`).
fn compare_with_hdf5(dir: &Path, store: &str, jpeg_tol: f64) {
    let out = dir.join("both.parquet").display().to_string();
    sql_to_parquet(
        store,
        "SELECT e.source_format, e.demo_key, s.step, s.action, s.agentview_rgb, s.eye_in_hand_rgb, s.joint_states \
             FROM steps s JOIN episodes e USING (episode_id) WHERE e.demo_key IN ('demo_0', 'episode_0') ORDER BY 1, 3",
        &out,
    );
    let script = r#"
import sys, numpy as np, pyarrow.parquet as pq
rows = pq.read_table(sys.argv[1]).to_pylist()
tol = float(sys.argv[2])
h = [r for r in rows if r["source_format"] == "libero_hdf5"]
m = [r for r in rows if r["source_format"] == "ros2_mcap"]
assert len(h) == len(m) == 25, (len(h), len(m))
worst = 0.0
for a, b in zip(h, m):
    assert a["step"] == b["step"]
    assert np.max(np.abs(np.array(a["action"]) - np.array(b["action"]))) <= 1e-6
    fa = np.frombuffer(a["agentview_rgb"], np.uint8).reshape(128, 128, 3)[::-1].astype(float)
    fb = np.frombuffer(b["agentview_rgb"], np.uint8).reshape(128, 128, 3).astype(float)
    wa = np.frombuffer(a["eye_in_hand_rgb"], np.uint8).reshape(128, 128, 3)[::-1]
    wb = np.frombuffer(b["eye_in_hand_rgb"], np.uint8).reshape(128, 128, 3)
    assert np.array_equal(wa, wb), "wrist frame (bgr8 on the wire) differs"
    assert np.allclose(a["joint_states"], b["joint_states"])
    worst = max(worst, np.abs(fa - fb).mean())
if tol == 0:
    assert worst == 0, worst
else:
    assert worst <= tol, worst
print(worst)
"#;
    py(script, &[&out, &jpeg_tol.to_string()]);
}

#[test]
fn mcap_log_of_demo_0_matches_the_hdf5_ingest() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    let log = log_of(d.path(), "demo0.mcap", "demo_0", &["--pad", "5"]);
    ok(
        &store,
        &["ingest", "libero", &fixture().display().to_string()],
    );
    let out = ingest_mcap(&store, &log, &["--dataset", "libero_spatial"]);
    assert!(out.status.success(), "{}", stderr(&out));
    compare_with_hdf5(d.path(), &store, 0.0);
    // The MCAP episode sits next to the LIBERO ones in episodes and transitions.
    let rows = sql_json(
        &store,
        "SELECT e.source_format, e.image_convention, count(*) AS n FROM transitions t JOIN episodes e USING (episode_id) GROUP BY 1, 2 ORDER BY 1",
        &[],
    );
    assert_eq!(rows.len(), 2);
    assert_eq!(
        (rows[1]["source_format"].as_str(), rows[1]["n"].as_i64()),
        (Some("ros2_mcap"), Some(24))
    );
    assert_eq!(rows[1]["image_convention"], "upright");
    let attrs = sql_json(
        &store,
        "SELECT attrs FROM episodes WHERE source_format = 'ros2_mcap'",
        &[],
    );
    let a: serde_json::Value = serde_json::from_str(attrs[0]["attrs"].as_str().unwrap()).unwrap();
    assert_eq!(a["alignment"]["clock"], "image_topic");
    assert_eq!(a["alignment"]["dropped_steps"], 0);
    // Idempotent like LIBERO ingest.
    let before = tables(&store);
    let again = ingest_mcap(&store, &log, &[]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("already ingested"));
    assert_eq!(tables(&store), before);
}

#[test]
fn jpeg_log_decodes_within_jpeg_tolerance() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    let log = log_of(d.path(), "jpeg.mcap", "demo_0", &["--jpeg"]);
    ok(
        &store,
        &["ingest", "libero", &fixture().display().to_string()],
    );
    let out = ingest_mcap(&store, &log, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    compare_with_hdf5(d.path(), &store, 4.0);
}

#[test]
fn mapping_file_gives_the_topics_once() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    let log = log_of(d.path(), "m.mcap", "demo_1", &[]);
    let mapping = d.path().join("robot.toml");
    std::fs::write(
        &mapping,
        "image_topic = \"/agentview/image\"\naction_topic = \"/action\"\njoint_topic = \"/joint_states\"\n\
         dataset = \"lab_robot\"\ntask_name = \"stack\"\nlanguage = \"stack the cups\"\n",
    )
    .unwrap();
    let m = mapping.display().to_string();
    ok(
        &store,
        &[
            "ingest",
            "mcap",
            &log.display().to_string(),
            "--mapping",
            &m,
            "--rate",
            "10",
        ],
    );
    let e = sql_json(
        &store,
        "SELECT dataset, task_name, language, fps, n_steps, attrs FROM episodes",
        &[],
    );
    assert_eq!(
        (e[0]["dataset"].as_str(), e[0]["task_name"].as_str()),
        (Some("lab_robot"), Some("stack"))
    );
    assert_eq!(e[0]["fps"], 10.0);
    let n = e[0]["n_steps"].as_i64().unwrap();
    assert!(
        (12..=13).contains(&n),
        "25 frames at 20 Hz resampled to 10 Hz: {n}"
    );
    let a: serde_json::Value = serde_json::from_str(e[0]["attrs"].as_str().unwrap()).unwrap();
    assert_eq!(a["alignment"]["clock"], "fixed_rate");
}

/// A JSON-encoded log written with the Rust `mcap` writer: two runs of actions with
/// a pause between them, images as base64 `data`.
fn json_log(path: &Path) {
    use base64_free::encode;
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(path).unwrap(),
    ))
    .unwrap();
    let img_schema = w
        .add_schema(
            "sensor_msgs/msg/Image",
            "jsonschema",
            b"{\"type\": \"object\"}",
        )
        .unwrap();
    let act_schema = w
        .add_schema(
            "geometry_msgs/msg/TwistStamped",
            "jsonschema",
            b"{\"type\": \"object\"}",
        )
        .unwrap();
    let grip_schema = w
        .add_schema(
            "std_msgs/msg/Float32",
            "jsonschema",
            b"{\"type\": \"object\"}",
        )
        .unwrap();
    let meta = BTreeMap::new();
    let img = w.add_channel(img_schema, "/cam", "json", &meta).unwrap();
    let act = w
        .add_channel(act_schema, "/cmd_vel", "json", &meta)
        .unwrap();
    let grip = w
        .add_channel(grip_schema, "/gripper", "json", &meta)
        .unwrap();
    let ms = 1_000_000u64;
    let mut seq = 0;
    for (run, start) in [(0u64, 1_000 * ms), (1, 5_000 * ms)] {
        for k in 0..10u64 {
            let t = start + k * 100 * ms;
            let stamp = serde_json::json!({"sec": t / 1_000_000_000, "nanosec": t % 1_000_000_000});
            let v = (run * 10 + k) as f64;
            let twist = serde_json::json!({"header": {"stamp": stamp, "frame_id": "base"},
                "twist": {"linear": {"x": v, "y": 0.5, "z": -0.5}, "angular": {"x": 0.0, "y": 0.1, "z": 0.2}}});
            let g = serde_json::json!({"data": if k < 5 { -1.0 } else { 1.0 }});
            let pixels: Vec<u8> = (0..4 * 4 * 3)
                .map(|i| (i as u64 + v as u64) as u8)
                .collect();
            let image = serde_json::json!({"header": {"stamp": {"sec": (t + 2 * ms) / 1_000_000_000, "nanosec": (t + 2 * ms) % 1_000_000_000}, "frame_id": "cam"},
                "height": 4, "width": 4, "encoding": "rgb8", "is_bigendian": 0, "step": 12, "data": encode(&pixels)});
            for (ch, msg, time) in [(act, twist, t), (grip, g, t), (img, image, t + 2 * ms)] {
                seq += 1;
                let h = mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: seq,
                    log_time: time,
                    publish_time: time,
                };
                w.write_to_known_channel(&h, msg.to_string().as_bytes())
                    .unwrap();
            }
        }
    }
    w.finish().unwrap();
}

/// Base64 without pulling a crate into the tests: the reader must accept it.
mod base64_free {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    pub fn encode(b: &[u8]) -> String {
        let mut s = String::new();
        for c in b.chunks(3) {
            let n = (c[0] as u32) << 16
                | (*c.get(1).unwrap_or(&0) as u32) << 8
                | *c.get(2).unwrap_or(&0) as u32;
            for i in 0..4 {
                if i <= c.len() {
                    s.push(A[(n >> (18 - 6 * i) & 63) as usize] as char);
                } else {
                    s.push('=');
                }
            }
        }
        s
    }
}

#[test]
fn json_channels_from_the_rust_writer_ingest_and_split_on_gap() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    let log = d.path().join("json.mcap");
    json_log(&log);
    let f = log.display().to_string();
    let args = [
        "ingest",
        "mcap",
        &f,
        "--image-topic",
        "/cam",
        "--action-topic",
        "/cmd_vel",
        "--gripper-topic",
        "/gripper",
        "--split-on-gap",
        "1.0",
    ];
    ok(&store, &args);
    let e = sql_json(
        &store,
        "SELECT demo_key, n_steps FROM episodes ORDER BY demo_key",
        &[],
    );
    assert_eq!(e.len(), 2, "{e:?}");
    assert_eq!(
        (e[0]["n_steps"].as_i64(), e[1]["n_steps"].as_i64()),
        (Some(10), Some(10))
    );
    let s = sql_json(
        &store,
        "SELECT e.demo_key, s.step, s.action, s.image_height FROM steps s JOIN episodes e USING (episode_id) ORDER BY 1, 2",
        &[],
    );
    let a0: Vec<f64> = serde_json::from_value(s[3]["action"].clone()).unwrap();
    assert_eq!(a0, vec![3.0, 0.5, -0.5, 0.0, 0.1, 0.2, -1.0]);
    let a1: Vec<f64> = serde_json::from_value(s[17]["action"].clone()).unwrap();
    assert_eq!(a1, vec![17.0, 0.5, -0.5, 0.0, 0.1, 0.2, 1.0]);
    assert_eq!(s[0]["image_height"], 4);
}

/// Ingesting `log` fails naming the file and every `expect`, and leaves the store as it was.
fn refused(dir: &Path, log: &Path, extra: &[&str], expect: &[&str]) {
    let store = store_with_fixture(dir);
    let f = log.display().to_string();
    let mut args = vec!["ingest", "mcap", &f];
    args.extend_from_slice(TOPICS);
    args.extend_from_slice(extra);
    assert_refused(&store, &args, log, expect);
}

/// The log of demo_0 as `full.mcap` and its first two thirds as `cut.mcap`, as a
/// recorder that crashed leaves it (no summary, no end magic).
fn full_and_cut(dir: &Path) -> (PathBuf, PathBuf) {
    let log = log_of(dir, "full.mcap", "demo_0", &[]);
    let bytes = std::fs::read(&log).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    (log, cut)
}

#[test]
fn truncated_mcap_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let (_, cut) = full_and_cut(d.path());
    refused(d.path(), &cut, &[], &["MCAP"]);
}

/// The episode's steps (step and action) and its attrs, from a store with one episode.
fn steps_and_attrs(store: &str) -> (Vec<serde_json::Value>, serde_json::Value) {
    let steps = sql_json(store, "SELECT step, action FROM steps ORDER BY step", &[]);
    let attrs = sql_json(store, "SELECT attrs FROM episodes", &[]);
    let a = serde_json::from_str(attrs[0]["attrs"].as_str().unwrap()).unwrap();
    (steps, a)
}

#[test]
fn salvage_ingests_the_complete_part_of_a_truncated_log() {
    let d = tempfile::tempdir().unwrap();
    let (log, cut) = full_and_cut(d.path());
    let (whole, salvaged) = (d.path().join("whole"), d.path().join("salvaged"));
    let (whole, salvaged) = (whole.to_str().unwrap(), salvaged.to_str().unwrap());
    let out = ingest_mcap(whole, &log, &["--salvage"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = ingest_mcap(salvaged, &cut, &["--salvage"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let (all, undamaged) = steps_and_attrs(whole);
    let (some, a) = steps_and_attrs(salvaged);
    assert_eq!(all.len(), 25);
    assert!(
        undamaged["salvage"].is_null(),
        "an undamaged log reads the same with --salvage: {}",
        undamaged["salvage"]
    );
    assert!(
        !some.is_empty() && some.len() < all.len(),
        "{} steps",
        some.len()
    );
    assert_eq!(
        some,
        all[..some.len()],
        "the recovered steps are the log's first ones"
    );
    assert_eq!(a["salvage"]["salvaged"], true);
    let recovered = a["salvage"]["recovered_messages"].as_u64().unwrap();
    let total: u64 = undamaged["messages"]
        .as_object()
        .unwrap()
        .values()
        .map(|n| n.as_u64().unwrap())
        .sum();
    assert!(recovered > 0 && recovered < total, "{recovered} of {total}");
    assert!(a["salvage"]["lost"].as_str().unwrap().contains("damaged"));
}

/// Every column of every step, frames as digests, in step order.
fn all_steps(store: &str) -> Vec<serde_json::Value> {
    sql_json(
        store,
        "SELECT episode_id, step, action, joint_states, is_first, is_last, done, \
         md5(agentview_rgb) AS agent, md5(eye_in_hand_rgb) AS wrist, image_height, image_width \
         FROM steps ORDER BY step",
        &[],
    )
}

#[test]
fn a_log_too_long_for_frame_memory_reads_the_same_in_two_passes() {
    let d = tempfile::tempdir().unwrap();
    // 150 steps: more than one chunk of steps.
    let log = log_of(d.path(), "long.mcap", "demo_0", &["--repeat", "6"]);
    let (once, twice) = (d.path().join("once"), d.path().join("twice"));
    let (once, twice) = (once.to_str().unwrap(), twice.to_str().unwrap());
    let out = ingest_mcap(once, &log, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = ingest_mcap(twice, &log, &["--frame-memory", "100KB"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let (a, b) = (all_steps(once), all_steps(twice));
    assert_eq!(a.len(), 150);
    assert_eq!(a, b, "the two-pass read gives the same steps");
    let flags: Vec<_> = a
        .iter()
        .map(|r| (r["is_first"].clone(), r["is_last"].clone()))
        .collect();
    assert_eq!(flags[0], (true.into(), false.into()));
    assert_eq!(flags[149], (false.into(), true.into()));
    assert!(flags[1..149]
        .iter()
        .all(|f| *f == (false.into(), false.into())));
    let steps: Vec<u64> = a.iter().map(|r| r["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, (0..150).collect::<Vec<_>>());
}

#[test]
fn a_bad_frame_late_in_a_two_pass_read_is_refused_and_leaves_nothing() {
    let d = tempfile::tempdir().unwrap();
    // The short frame is step 140's: in the second chunk of the second pass.
    let log = log_of(
        d.path(),
        "late.mcap",
        "demo_0",
        &["--repeat", "6", "--short-image-at", "140"],
    );
    let store = d.path().join("s");
    let store = store.to_str().unwrap();
    let out = ingest_mcap(store, &log, &["--frame-memory", "1"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("late.mcap") && err.contains("message 140"),
        "{err}"
    );
    let steps = d.path().join("s/tables/steps");
    let files: Vec<_> = std::fs::read_dir(&steps)
        .map(|r| {
            r.flatten()
                .filter(|e| e.path().extension().is_some_and(|x| x == "parquet"))
                .collect()
        })
        .unwrap_or_default();
    assert!(files.is_empty(), "no staged step file is left: {files:?}");
}

#[test]
fn bad_chunk_crc_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let log = log_of(d.path(), "crc.mcap", "demo_0", &["--no-compression"]);
    let mut bytes = std::fs::read(&log).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&log, &bytes).unwrap();
    refused(d.path(), &log, &[], &["corrupt MCAP data", "CRC"]);
}

#[test]
fn unknown_schema_on_a_mapped_topic_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let log = log_of(d.path(), "pb.mcap", "demo_0", &["--protobuf-action"]);
    refused(
        d.path(),
        &log,
        &[],
        &["topic /action", "unknown schema", "protobuf"],
    );
}

#[test]
fn absent_mapped_topic_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let log = log_of(d.path(), "ok.mcap", "demo_0", &[]);
    refused(
        d.path(),
        &log,
        &["--gripper-topic", "/gripper_cmd"],
        &["topic /gripper_cmd", "absent"],
    );
}

#[test]
fn image_data_length_mismatch_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let log = log_of(d.path(), "short.mcap", "demo_0", &["--short-image-at", "3"]);
    refused(
        d.path(),
        &log,
        &[],
        &[
            "topic /agentview/image, message 3, field data",
            "height x step",
        ],
    );
}

#[test]
fn corrupt_jpeg_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let log = log_of(
        d.path(),
        "badjpeg.mcap",
        "demo_0",
        &["--jpeg", "--corrupt-jpeg-at", "2"],
    );
    refused(
        d.path(),
        &log,
        &[],
        &[
            "topic /agentview/image, message 2, field data",
            "corrupt Jpeg",
        ],
    );
}

#[test]
fn action_array_of_wrong_length_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let log = log_of(d.path(), "act5.mcap", "demo_0", &["--action-dims", "5"]);
    refused(
        d.path(),
        &log,
        &[],
        &[
            "topic /action, message 0, field data",
            "5 values, expected 7",
        ],
    );
}

#[test]
fn one_topic_can_feed_two_roles() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    let log = log_of(d.path(), "two.mcap", "demo_0", &[]);
    let out = ingest_mcap(&store, &log, &["--gripper-topic", "/joint_states"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let e = sql_json(&store, "SELECT n_steps FROM episodes", &[]);
    assert_eq!(e[0]["n_steps"], 25);
    // The action topic carries 7 values, so the gripper topic is unused: said, and
    // recorded with the episode.
    let unused = "gripper_topic /joint_states is not used";
    assert!(stderr(&out).contains(unused), "{}", stderr(&out));
    let (_, attrs) = steps_and_attrs(&store);
    let warnings = attrs["warnings"].as_array().unwrap();
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap().contains(unused)),
        "{attrs}"
    );
}

#[test]
fn joint_states_as_the_action_are_warned_of_and_recorded() {
    let d = tempfile::tempdir().unwrap();
    let store = d.path().join("store").display().to_string();
    let log = log_of(d.path(), "joints.mcap", "demo_0", &[]);
    let f = log.display().to_string();
    let args = [
        "ingest",
        "mcap",
        &f,
        "--image-topic",
        "/agentview/image",
        "--action-topic",
        "/joint_states",
    ];
    let out = run(&store, &args);
    assert!(out.status.success(), "{}", stderr(&out));
    let said = "its joint positions are stored as the action";
    assert!(stderr(&out).contains(said), "{}", stderr(&out));
    let (_, attrs) = steps_and_attrs(&store);
    assert!(attrs["warnings"].to_string().contains(said), "{attrs}");
}

/// Writes a log with the official Python writer whose image, joint and action topics
/// are each stamped 1-3 ms either side of a 20 Hz tick (tick k carries k in
/// action[0], position[0] and every pixel); returns it and the stamps written, per
/// topic (`image`, `joints`, `action`).
fn jittered_log(dir: &Path, steps: usize, seed: u64) -> (PathBuf, BTreeMap<String, Vec<u64>>) {
    let out = dir.join(format!("jittered_{seed}.mcap"));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/jittered_mcap.py");
    let status = std::process::Command::new(python())
        .arg(&script)
        .arg(&out)
        .args(["--steps", &steps.to_string(), "--seed", &seed.to_string()])
        .status()
        .unwrap();
    assert!(status.success(), "jittered_mcap.py failed");
    let stamps = std::fs::read_to_string(format!("{}.json", out.display())).unwrap();
    (out, serde_json::from_str(&stamps).unwrap())
}

const JITTERED_TOPICS: &[&str] = &[
    "--image-topic",
    "/camera/image",
    "--joint-topic",
    "/joint_states",
    "--action-topic",
    "/action",
];

/// Ingests `log` into a fresh store under `dir` with `extra` flags; returns per step
/// (action[0], joint position[0], pixel 0) and the episode's `attrs.alignment`.
fn ingest_jittered(
    dir: &Path,
    name: &str,
    log: &Path,
    extra: &[&str],
) -> (Vec<(f64, f64, u8)>, serde_json::Value) {
    let store = dir.join(name).display().to_string();
    let f = log.display().to_string();
    let mut args = vec!["ingest", "mcap", &f];
    args.extend_from_slice(JITTERED_TOPICS);
    args.extend_from_slice(extra);
    ok(&store, &args);
    let rows = sql_json(
        &store,
        "SELECT action[1] AS a, joint_states[1] AS j, agentview_rgb AS img FROM steps ORDER BY step",
        &[],
    );
    let steps = rows
        .iter()
        .map(|r| {
            let hex = r["img"].as_str().unwrap();
            let px = u8::from_str_radix(&hex[..2], 16).unwrap();
            (r["a"].as_f64().unwrap(), r["j"].as_f64().unwrap(), px)
        })
        .collect();
    let e = sql_json(&store, "SELECT attrs FROM episodes", &[]);
    let attrs: serde_json::Value = serde_json::from_str(e[0]["attrs"].as_str().unwrap()).unwrap();
    (steps, attrs["alignment"].clone())
}

#[test]
fn jittered_clocks_keep_every_step_with_its_own_action() {
    let d = tempfile::tempdir().unwrap();
    for seed in [0, 1] {
        let (log, _) = jittered_log(d.path(), 164, seed);
        let (steps, al) = ingest_jittered(d.path(), &format!("store_{seed}"), &log, &[]);
        assert_eq!(steps.len(), 164, "seed {seed}: {al}");
        assert_eq!(al["dropped_steps"], 0);
        assert_eq!(al["match"], "nearest");
        let tol = al["tolerance_s"].as_f64().unwrap();
        assert!((tol - 0.025).abs() < 0.001, "half the ~20 Hz period: {tol}");
        for (k, (a, j, px)) in steps.into_iter().enumerate() {
            assert_eq!(
                (a, j, px),
                (k as f64, k as f64, k as u8),
                "seed {seed}, step {k}: action, joints and frame of tick {k}"
            );
        }
    }
}

/// What a latest-at-or-before rule within `alignment.tolerance_s` yields: for each
/// image stamp with an action and joints in reach, the ticks they come from (brute
/// force over the stamps the writer used).
fn latest_expected(
    stamps: &BTreeMap<String, Vec<u64>>,
    al: &serde_json::Value,
) -> Vec<(f64, f64, u8)> {
    let tol = (al["tolerance_s"].as_f64().unwrap() * 1e9).round() as u64;
    let latest = |topic: &str, t: u64| stamps[topic].iter().rposition(|s| *s <= t && t - *s <= tol);
    stamps["image"]
        .iter()
        .enumerate()
        .filter_map(|(k, &t)| {
            let (a, j) = (latest("action", t)?, latest("joints", t)?);
            Some((a as f64, j as f64, k as u8))
        })
        .collect()
}

#[test]
fn latest_match_keeps_the_causal_rule_available() {
    let d = tempfile::tempdir().unwrap();
    let (log, stamps) = jittered_log(d.path(), 164, 0);
    // With a tolerance of 60 ms every step is kept, but a topic stamped just after
    // the image tick is paired with the previous tick's message.
    let (steps, al) = ingest_jittered(
        d.path(),
        "store_60",
        &log,
        &["--match", "latest", "--tolerance", "0.06"],
    );
    assert_eq!(al["match"], "latest");
    assert_eq!(al["tolerance_s"], 0.06);
    assert_eq!(steps, latest_expected(&stamps, &al));
    let stale = steps.iter().filter(|(a, _, px)| *a as u8 != *px).count();
    assert!(
        stale > 0,
        "two-sided jitter makes latest pick earlier actions"
    );
    // Its default tolerance stays one period: steps with no sample that recent are dropped.
    let (steps, al) = ingest_jittered(d.path(), "store_default", &log, &["--match", "latest"]);
    let tol = al["tolerance_s"].as_f64().unwrap();
    assert!((tol - 0.05).abs() < 0.002, "one ~20 Hz period: {tol}");
    assert_eq!(steps, latest_expected(&stamps, &al));
    assert_eq!(al["dropped_steps"], 164 - steps.len());
    assert!(steps.len() < 164);
}
