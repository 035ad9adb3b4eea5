//! `export_lerobot` on real stores (synthetic demos ingested, featurised, a bank
//! built, by the stage libraries): the files, their schemas and their values,
//! read back with the crate's own Parquet reader and FFmpeg.

use deltalake::arrow::array::{Array, AsArray, RecordBatch};
use deltalake::arrow::datatypes::{DataType, Float32Type, Int64Type};
use deltalake::parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use raid_ingest::synth::{SynthOptions, DATASET};
use raid_ingest::{ingest_paths, IngestOptions, LiberoReader};
use raid_interop::{export_lerobot, ExportOptions, InteropError, Selection, Split, VideoCodec};
use raid_store::columns::{f32_matrix, i64s};
use raid_store::{Store, StoreError};
use raid_testkit::{featurised_store, small_synth, store_with_bank};
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;

mod fixtures;

use fixtures::{keep, StoreSteps};

/// All rows of the Parquet file `path`, as one batch.
fn read_parquet(path: &Path) -> RecordBatch {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    // The file's schema, with its key-value metadata (`huggingface`, `pandas`).
    let schema = builder.schema().clone();
    let batches: Vec<RecordBatch> = builder.build().unwrap().map(|b| b.unwrap()).collect();
    deltalake::arrow::compute::concat_batches(&schema, &batches).unwrap()
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// Column `name` of `b` as rows of `width` f32 (fixed-size lists).
fn vectors(b: &RecordBatch, name: &str, width: usize) -> Vec<Vec<f32>> {
    let (m, present) = f32_matrix(b, name, width).unwrap();
    assert!(present.iter().all(|p| *p), "{name} has nulls");
    m.chunks(width).map(<[f32]>::to_vec).collect()
}

/// Every frame of the MP4 at `path`, decoded by FFmpeg to packed RGB.
fn decode(path: &Path, w: usize, h: usize) -> Vec<Vec<u8>> {
    let out = Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-i"])
        .arg(path)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .output()
        .expect("ffmpeg runs (make setup installs it)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout.chunks(w * h * 3).map(<[u8]>::to_vec).collect()
}

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

#[tokio::test]
async fn a_dataset_exports_with_video_features_and_statistics() {
    let root = tempfile::tempdir().unwrap();
    // 128 px frames, as LIBERO's: SVT-AV1 encodes them (it refuses frames under 64 px).
    let synth = SynthOptions {
        image_size: 128,
        ..small_synth(3)
    };
    let prepared = featurised_store(root.path(), synth, "agentview").await;
    let store = prepared.store;
    let out = keep(&root).join("lerobot_av1");
    let mut opts = ExportOptions::new(&out);
    opts.with_features = true;
    let sel = Selection::Dataset {
        dataset: DATASET.into(),
        episodes: None,
    };
    let report = export_lerobot(&store, sel, &opts).await.unwrap();
    assert_eq!(
        (report.episodes, report.tasks),
        (6, 2),
        "{}",
        report.summary()
    );
    assert!(
        report.action_stats_from_table,
        "every episode has episode_stats rows"
    );
    assert_eq!(
        report.cameras,
        ["observation.images.image", "observation.images.wrist_image"]
    );
    assert_eq!(report.features, ["feat_builtin_agentview"]);

    let info = json(&out.join("meta/info.json"));
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["total_frames"], report.frames);
    assert_eq!(info["splits"]["train"], "0:6");
    let keys: Vec<&str> = info["features"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(keys.len(), 10);
    let feats = &info["features"];
    assert_eq!(feats["observation.images.image"]["dtype"], "video");
    assert_eq!(
        feats["observation.images.image"]["info"]["video.codec"],
        "av1"
    );
    assert_eq!(feats["observation.state"]["names"][6], "gripper1");
    assert_eq!(feats["action"]["shape"], serde_json::json!([7]));
    assert_eq!(info["raidstore"]["image_convention"], "opengl");
    assert_eq!(info["raidstore"]["provenance"]["source"], "dataset");
    let ids: Vec<String> =
        serde_json::from_value(info["raidstore"]["episode_ids"].clone()).unwrap();

    let steps = StoreSteps::read(&store).await;
    let data = read_parquet(&out.join("data/chunk-000/file-000.parquet"));
    check_data_schema(&data, 384);
    check_rows(&data, &steps, &ids, 20.0);
    let eps = read_parquet(&out.join("meta/episodes/chunk-000/file-000.parquet"));
    check_episodes(&eps, &steps, &ids);
    check_stats(&json(&out.join("meta/stats.json")), &steps, &store).await;
    check_videos(&out, &steps, &ids);
    let tasks = read_parquet(&out.join("meta/tasks.parquet"));
    assert_eq!(tasks.schema().field(1).name(), "__index_level_0__");
    assert!(tasks.schema().metadata().contains_key("pandas"));
}

/// The data file's columns, in lerobot's order and types.
fn check_data_schema(data: &RecordBatch, feat_dim: i32) {
    let schema = data.schema();
    let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
    assert_eq!(
        names,
        [
            "observation.state",
            "action",
            "feat_builtin_agentview",
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
            "task_index"
        ]
    );
    let fsl = |dim| {
        DataType::FixedSizeList(
            std::sync::Arc::new(deltalake::arrow::datatypes::Field::new(
                "element",
                DataType::Float32,
                true,
            )),
            dim,
        )
    };
    assert_eq!(schema.field(0).data_type(), &fsl(8));
    assert_eq!(schema.field(1).data_type(), &fsl(7));
    assert_eq!(schema.field(2).data_type(), &fsl(feat_dim));
    assert_eq!(schema.field(3).data_type(), &DataType::Float32);
    assert!(schema
        .fields()
        .iter()
        .skip(4)
        .all(|f| f.data_type() == &DataType::Int64));
    let hf: Value = serde_json::from_str(&schema.metadata()["huggingface"]).unwrap();
    assert_eq!(hf["info"]["features"]["action"]["length"], 7);
}

/// Every row holds its step's action and state, and the indices count up.
fn check_rows(data: &RecordBatch, steps: &StoreSteps, ids: &[String], fps: f64) {
    let (action, state) = (
        vectors(data, "action", 7),
        vectors(data, "observation.state", 8),
    );
    let (frame, episode, index) = (
        data.column_by_name("frame_index")
            .unwrap()
            .as_primitive::<Int64Type>(),
        data.column_by_name("episode_index")
            .unwrap()
            .as_primitive::<Int64Type>(),
        data.column_by_name("index")
            .unwrap()
            .as_primitive::<Int64Type>(),
    );
    let ts = data
        .column_by_name("timestamp")
        .unwrap()
        .as_primitive::<Float32Type>();
    let mut row = 0;
    for (e, id) in ids.iter().enumerate() {
        for (t, step) in steps.episodes[id].iter().enumerate() {
            assert_eq!(action[row], step.action, "episode {e} step {t}");
            assert_eq!(state[row], step.state, "episode {e} step {t}");
            assert_eq!(
                (frame.value(row), episode.value(row), index.value(row)),
                (t as i64, e as i64, row as i64)
            );
            assert_eq!(ts.value(row), (t as f64 / fps) as f32);
            row += 1;
        }
    }
    assert_eq!(row, data.num_rows());
}

/// The episodes file: lengths, index ranges, video spans, per-episode statistics.
fn check_episodes(eps: &RecordBatch, steps: &StoreSteps, ids: &[String]) {
    let len = i64s(eps, "length").unwrap();
    let (from, to) = (
        i64s(eps, "dataset_from_index").unwrap(),
        i64s(eps, "dataset_to_index").unwrap(),
    );
    let key = "videos/observation.images.image";
    let vfrom = eps
        .column_by_name(&format!("{key}/from_timestamp"))
        .unwrap()
        .as_primitive::<deltalake::arrow::datatypes::Float64Type>();
    let vto = eps
        .column_by_name(&format!("{key}/to_timestamp"))
        .unwrap()
        .as_primitive::<deltalake::arrow::datatypes::Float64Type>();
    let mut at = 0i64;
    for (e, id) in ids.iter().enumerate() {
        let n = steps.episodes[id].len() as i64;
        assert_eq!((len.value(e), from.value(e), to.value(e)), (n, at, at + n));
        assert!((vfrom.value(e) - at as f64 / 20.0).abs() < 1e-9);
        assert!((vto.value(e) - (at + n) as f64 / 20.0).abs() < 1e-9);
        at += n;
    }
    let tasks = eps.column_by_name("tasks").unwrap().as_list::<i32>();
    assert_eq!(
        tasks.value(0).as_string::<i32>().value(0),
        steps.language[&ids[0]]
    );
    // Per-episode action statistics: the episode's own min and max.
    let min = eps
        .column_by_name("stats/action/min")
        .unwrap()
        .as_list::<i32>();
    let first_min = min
        .value(0)
        .as_primitive::<deltalake::arrow::datatypes::Float64Type>()
        .value(0);
    let want = steps.episodes[&ids[0]]
        .iter()
        .map(|s| s.action[0] as f64)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(first_min, want);
    let img = eps
        .column_by_name("stats/observation.images.image/mean")
        .unwrap();
    assert_eq!(
        img.data_type().to_string().matches("List").count(),
        3,
        "(3, 1, 1) per episode"
    );
    for col in ["stats/frame_index/min", "stats/index/max"] {
        let c = eps.column_by_name(col).unwrap().as_list::<i32>();
        assert_eq!(c.value_type(), DataType::Int64, "{col}");
    }
    assert_eq!(
        eps.column_by_name("meta/episodes/file_index")
            .unwrap()
            .len(),
        ids.len()
    );
}

/// stats.json: the action's statistics are `raidstore stats`'s; state counts all frames.
async fn check_stats(stats: &Value, steps: &StoreSteps, store: &Store) {
    let frames: usize = steps.episodes.values().map(Vec::len).sum();
    let report = raid_stats::dataset_stats(store, Some(DATASET), None)
        .await
        .unwrap();
    let action = &report.fields["action"];
    for (d, s) in action.iter().enumerate() {
        assert_eq!(stats["action"]["mean"][d].as_f64().unwrap(), s.mean);
        assert_eq!(stats["action"]["std"][d].as_f64().unwrap(), s.std);
        assert_eq!(stats["action"]["q99"][d].as_f64().unwrap(), s.quantiles[4]);
    }
    assert_eq!(stats["observation.state"]["count"][0], frames);
    assert_eq!(stats["index"]["max"][0], frames - 1);
    for k in [
        "min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99",
    ] {
        assert!(stats["observation.images.wrist_image"][k].is_array(), "{k}");
    }
    let m = stats["observation.images.image"]["mean"][0][0][0]
        .as_f64()
        .unwrap();
    assert!((0.0..=1.0).contains(&m));
}

/// The worst and the mean PSNR of the third-person video under `out` (frames of
/// `w` x `h`) against the store's frames of episodes `ids`, in that order.
fn agentview_psnr(
    out: &Path,
    steps: &StoreSteps,
    ids: &[String],
    (w, h): (usize, usize),
) -> (f64, f64) {
    let video = out.join("videos/observation.images.image/chunk-000/file-000.mp4");
    let frames = decode(&video, w, h);
    let want: Vec<&Vec<u8>> = ids
        .iter()
        .flat_map(|id| steps.episodes[id].iter().map(|s| &s.agentview))
        .collect();
    assert_eq!(frames.len(), want.len());
    let p: Vec<f64> = frames.iter().zip(&want).map(|(a, b)| psnr(a, b)).collect();
    let worst = p.iter().copied().fold(f64::INFINITY, f64::min);
    (worst, p.iter().sum::<f64>() / p.len() as f64)
}

/// The videos hold every frame, in episode order, close to the store's. These
/// synthetic renders have saturated colour edges that 4:2:0 chroma loses: a lossless
/// yuv420p round trip of them keeps 32.3 dB at worst (33.8 mean), so the bar here is
/// set from that; real LIBERO frames are held to 35 dB below.
fn check_videos(out: &Path, steps: &StoreSteps, ids: &[String]) {
    let (worst, mean) = agentview_psnr(out, steps, ids, (128, 128));
    assert!(
        worst >= 29.0 && mean >= 32.0,
        "PSNR worst {worst:.1} dB, mean {mean:.1} dB"
    );
    assert!(out
        .join("videos/observation.images.wrist_image/chunk-000/file-000.mp4")
        .is_file());
}

/// Real LIBERO frames (128 px) keep 35 dB PSNR on every frame in AV1 and H.264 at the
/// default rate factor (20). lerobot's own writer on these frames (pyav, SVT-AV1
/// 3.0, g=2, crf=30, preset 12) kept 33.5 dB at worst, 38.2 dB mean; this export at
/// crf 30, 34.0 and 37.4 (SVT-AV1 1.4). H.264 at 20 keeps 36.2 dB worst, 38.4 mean.
#[tokio::test]
async fn real_libero_frames_keep_35_db_at_the_default_rate_factor() {
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path().join("store").to_str().unwrap()).unwrap();
    let file =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/libero_spatial_task0_demo.hdf5");
    let report = ingest_paths(
        &store,
        Arc::new(LiberoReader),
        &[file],
        &IngestOptions::default(),
    )
    .await
    .unwrap();
    assert_eq!(report.failed(), 0, "{}", report.summary());
    let steps = StoreSteps::read(&store).await;
    let ids: Vec<String> = steps.episodes.keys().cloned().collect();
    let (h, w) = (steps.height, steps.width);
    for codec in [VideoCodec::Av1, VideoCodec::H264] {
        let out = keep(&root).join(format!("libero_{codec}"));
        let mut opts = ExportOptions::new(&out);
        opts.video = codec;
        let sel = Selection::Dataset {
            dataset: "libero_spatial".into(),
            episodes: None,
        };
        let report = export_lerobot(&store, sel, &opts).await.unwrap();
        assert_eq!(report.episodes, ids.len());
        let info = json(&out.join("meta/info.json"));
        let order: Vec<String> =
            serde_json::from_value(info["raidstore"]["episode_ids"].clone()).unwrap();
        let (worst, mean) = agentview_psnr(&out, &steps, &order, (w, h));
        let (min_worst, min_mean) = match codec {
            VideoCodec::Av1 => (35.0, 36.0),
            _ => (35.0, 36.0),
        };
        assert!(
            worst >= min_worst && mean >= min_mean,
            "{codec}: PSNR worst {worst:.1} dB, mean {mean:.1} dB"
        );
    }
}

#[tokio::test]
async fn a_bank_split_exports_with_png_frames_and_its_id() {
    let root = tempfile::tempdir().unwrap();
    let (store, manifest) = store_with_bank(root.path(), "agentview", "fx").await;
    let out = keep(&root).join("lerobot_png");
    let mut opts = ExportOptions::new(&out);
    opts.video = VideoCodec::None;
    let sel = Selection::Bank {
        reference: "fx@latest".into(),
        split: Split::Train,
    };
    let report = export_lerobot(&store, sel, &opts).await.unwrap();
    let info = json(&out.join("meta/info.json"));
    let prov = &info["raidstore"]["provenance"];
    assert_eq!(
        (prov["source"].as_str(), prov["split"].as_str()),
        (Some("bank"), Some("train"))
    );
    assert_eq!(prov["bank_id"], manifest.id.as_str());
    let ids: Vec<String> =
        serde_json::from_value(info["raidstore"]["episode_ids"].clone()).unwrap();
    let train: Vec<String> = manifest
        .splits
        .train
        .iter()
        .map(|e| e.as_str().to_string())
        .collect();
    assert_eq!(ids, train);
    assert_eq!(report.episodes, train.len());
    assert_eq!(info["video_path"], Value::Null);
    assert_eq!(
        info["features"]["observation.images.image"]["dtype"],
        "image"
    );
    assert!(!out.join("videos").exists());

    let steps = StoreSteps::read(&store).await;
    let data = read_parquet(&out.join("data/chunk-000/file-000.parquet"));
    assert_eq!(data.schema().field(0).name(), "observation.images.image");
    let img = data.column(0).as_struct();
    let (bytes, paths) = (
        img.column(0).as_binary::<i32>(),
        img.column(1).as_string::<i32>(),
    );
    let mut row = 0;
    for id in &ids {
        for (t, step) in steps.episodes[id].iter().enumerate() {
            let png = image::load_from_memory(bytes.value(row)).unwrap().to_rgb8();
            assert_eq!(
                png.as_raw(),
                &step.agentview,
                "PNG frames are the stored bytes"
            );
            assert_eq!(paths.value(row), format!("frame-{t:06}.png"));
            row += 1;
        }
    }
    let eps = read_parquet(&out.join("meta/episodes/chunk-000/file-000.parquet"));
    assert!(eps
        .column_by_name("videos/observation.images.image/chunk_index")
        .is_none());

    // --split val and all: the other episodes, and both.
    for (split, want) in [
        (Split::Val, manifest.splits.val.len()),
        (
            Split::All,
            manifest.splits.train.len() + manifest.splits.val.len(),
        ),
    ] {
        let out = root.path().join(format!("split_{split}"));
        let mut opts = ExportOptions::new(&out);
        opts.video = VideoCodec::None;
        let sel = Selection::Bank {
            reference: "fx".into(),
            split,
        };
        assert_eq!(
            export_lerobot(&store, sel, &opts).await.unwrap().episodes,
            want
        );
    }
}

#[tokio::test]
async fn bad_requests_are_refused_and_leave_nothing() {
    let root = tempfile::tempdir().unwrap();
    let prepared = featurised_store(root.path(), small_synth(4), "agentview").await;
    let store = prepared.store;
    let sel = |episodes: Option<&str>| Selection::Dataset {
        dataset: DATASET.into(),
        episodes: episodes.map(str::to_string),
    };
    // A non-empty --out.
    let full = root.path().join("full");
    std::fs::create_dir(&full).unwrap();
    std::fs::write(full.join("x"), b"1").unwrap();
    let err = export_lerobot(&store, sel(None), &ExportOptions::new(&full))
        .await
        .unwrap_err();
    assert!(
        matches!(
            &err,
            InteropError::Out {
                error: StoreError::OutputNotEmpty { .. }
            }
        ),
        "{err}"
    );
    assert!(err.to_string().starts_with("--out "), "{err}");
    assert!(err.to_string().contains("exists and is not empty"), "{err}");
    // A file as --out is told as a file.
    let err = export_lerobot(&store, sel(None), &ExportOptions::new(full.join("x")))
        .await
        .unwrap_err()
        .to_string();
    assert!(err.contains("is a file, not a folder"), "{err}");
    // A selection of nothing, and bad SQL: no folder appears, nothing is left beside.
    let out = root.path().join("none");
    let err = export_lerobot(
        &store,
        sel(Some("task_index > 99")),
        &ExportOptions::new(&out),
    )
    .await
    .unwrap_err();
    assert!(err.to_string().contains("selects no episode"), "{err}");
    let err = export_lerobot(
        &store,
        sel(Some("no_such_column = 1")),
        &ExportOptions::new(&out),
    )
    .await
    .unwrap_err();
    assert!(
        err.to_string()
            .starts_with("selecting the episodes of dataset")
            && err.to_string().contains("no_such_column"),
        "{err}"
    );
    // An unknown bank.
    let bank = Selection::Bank {
        reference: "nope".into(),
        split: Split::Train,
    };
    let err = export_lerobot(&store, bank, &ExportOptions::new(&out))
        .await
        .unwrap_err();
    assert!(err.to_string().contains("no bank `nope`"), "{err}");
    // Inside the store.
    let inside = root.path().join("store/export");
    let err = export_lerobot(&store, sel(None), &ExportOptions::new(&inside))
        .await
        .unwrap_err();
    assert!(err.to_string().contains("it is inside the store"), "{err}");
    // A missing folder followed by `..` does not get around that.
    let sneaky = root.path().join("nosuch/../store/tables/evil");
    let err = export_lerobot(&store, sel(None), &ExportOptions::new(&sneaky))
        .await
        .unwrap_err();
    assert!(err.to_string().contains("it is inside the store"), "{err}");
    assert!(!root.path().join("nosuch").exists());
    // FFmpeg failing mid-export: the error names the program and the video.
    let mut opts = ExportOptions::new(&out);
    opts.ffmpeg = Some("false".into());
    let err = export_lerobot(&store, sel(Some("task_index = 0")), &opts)
        .await
        .unwrap_err();
    assert!(err.to_string().contains("encoding with `false`"), "{err}");
    let named = format!("{}/videos/", out.display());
    assert!(err.to_string().contains(&named), "names --out: {err}");
    assert!(!out.exists());
    let mut left: Vec<String> = std::fs::read_dir(root.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["full", "store", "synth"], "no temporary folder left");
}

#[tokio::test]
async fn an_episode_without_a_state_column_is_refused_by_name() {
    let root = tempfile::tempdir().unwrap();
    let data = root.path().join("synth");
    let files = raid_ingest::synth::write_dataset(&SynthOptions {
        out: data.clone(),
        ..small_synth(5)
    })
    .unwrap();
    // demo_1 of the first file loses its end-effector orientation.
    let f = hdf5::File::open_rw(&files[0]).unwrap();
    f.unlink("data/demo_1/obs/ee_ori").unwrap();
    drop(f);
    let store = raid_testkit::ingested_store(root.path(), small_synth(5)).await;
    let out = root.path().join("out");
    let sel = Selection::Dataset {
        dataset: DATASET.into(),
        episodes: None,
    };
    let err = export_lerobot(&store, sel, &ExportOptions::new(&out))
        .await
        .unwrap_err();
    let ctx = store.session(Default::default()).await.unwrap();
    let q = "SELECT episode_id FROM episodes WHERE demo_key = 'demo_1' AND task_index = 0";
    let b = &ctx.sql(q).await.unwrap().collect().await.unwrap()[0];
    let id = raid_store::columns::strings(b, "episode_id")
        .unwrap()
        .value(0)
        .to_string();
    assert_eq!(
        err.to_string(),
        format!("episode {id}, step 0: no `ee_ori` (observation.state = ee_pos ++ ee_ori ++ gripper_states)")
    );
    assert!(!out.exists());
    // Features asked for where there are none.
    let mut opts = ExportOptions::new(&out);
    opts.with_features = true;
    let sel = Selection::Dataset {
        dataset: DATASET.into(),
        episodes: Some("task_index = 1".into()),
    };
    let err = export_lerobot(&store, sel, &opts).await.unwrap_err();
    assert!(matches!(err, InteropError::NoFeatures), "{err}");
}
