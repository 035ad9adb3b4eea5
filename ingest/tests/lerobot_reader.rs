//! The LeRobot reader on datasets lerobot 0.4.4's own writer made
//! (`tests/data/lerobot_write.py`; v2.1 rewritten from v3.0 by
//! `tests/data/lerobot_to_v21.py`), checked against what lerobot's own loader
//! gives (`tests/data/lerobot_expected.py`), then on damaged copies of them, each
//! refused with an error naming the file, the episode and the feature, and
//! leaving the store as it was.

use deltalake::arrow::array::{ArrayRef, Float32Array, Int64Array, RecordBatch};
use deltalake::parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use deltalake::parquet::arrow::ArrowWriter;
use raid_ingest::lerobot::{LerobotMapping, LerobotReader};
use raid_ingest::{ingest_paths, FileOutcome, IngestOptions, SourceData, SourceReader};
use raid_store::Store;
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A fixture dataset under `tests/data/lerobot/`.
fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/lerobot")
        .join(name)
}

/// What lerobot's loader gives for fixture `name`, episode by episode.
fn expected_of(name: &str) -> Vec<Value> {
    let text = std::fs::read_to_string(fixture(&format!("{name}.expected.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The dataset at `dir` read with the default (Hub LIBERO) mapping.
fn read(dir: &Path) -> Result<SourceData, raid_ingest::IngestError> {
    LerobotReader::default().read(dir, None)
}

/// `expected`'s numbers of `field` in episode `e`, as f32 rows.
fn rows(e: &Value, field: &str) -> Vec<Vec<f32>> {
    e[field]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect()
        })
        .collect()
}

/// What lerobot's loader gives for the image fixture (the same numbers as the video
/// fixtures': one writer script, one seed).
fn expected() -> Vec<Value> {
    expected_of("v3_image")
}

/// Checks the actions, the sliced state and the language of `data` against lerobot's.
fn assert_numbers_match(data: &SourceData) {
    let expected = expected();
    assert_eq!(data.episodes.len(), expected.len());
    for (ep, want) in data.episodes.iter().zip(&expected) {
        assert_eq!(ep.meta.language, want["task"].as_str().unwrap());
        assert_eq!(ep.meta.fps, 20.0);
        let actions: Vec<Vec<f32>> = ep.steps.actions.chunks(7).map(<[f32]>::to_vec).collect();
        assert_eq!(actions, rows(want, "action"));
        for (t, state) in rows(want, "state").iter().enumerate() {
            let s = &ep.steps;
            let got: Vec<f32> = [&s.ee_pos, &s.ee_ori, &s.gripper_states]
                .iter()
                .flat_map(|m| m.as_ref().unwrap().row(t).iter().map(|v| *v as f32))
                .collect();
            assert_eq!(&got, state, "episode {}, frame {t}", ep.meta.demo_key);
        }
    }
}

/// PSNR in dB of `a` against `b` (8-bit frames).
fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

/// Checks every frame of `data` against the sha256 of lerobot's frames in `expected`.
fn assert_frames_are_lerobots(data: &SourceData, expected: &[Value]) {
    for (ep, want) in data.episodes.iter().zip(expected) {
        let s = &ep.steps;
        assert_eq!((s.height, s.width, s.len), (64, 64, 10));
        for (camera, frames) in [
            ("observation.images.image", &s.agentview),
            (
                "observation.images.wrist_image",
                s.eye_in_hand.as_ref().unwrap(),
            ),
        ] {
            let hashes: Vec<String> = frames
                .chunks(s.frame_bytes())
                .map(|f| hex::encode(Sha256::digest(f)))
                .collect();
            let want: Vec<&str> = want[camera]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_str().unwrap())
                .collect();
            assert_eq!(hashes, want, "{camera} of {}", ep.meta.demo_key);
        }
    }
}

#[test]
fn an_image_dataset_reads_as_lerobot_loads_it_frame_for_frame() {
    let data = read(&fixture("v3_image")).unwrap();
    assert_numbers_match(&data);
    assert_frames_are_lerobots(&data, &expected());
    for (ep, want) in data.episodes.iter().zip(expected()) {
        assert_eq!(ep.meta.image_convention, "upright");
        // Tasks alternate (episode e is task e % 2), in the dataset's own numbering.
        let e: i32 = ep.meta.demo_key["episode_".len()..].parse().unwrap();
        assert_eq!(ep.meta.task_index, Some(e % 2));
        assert_eq!(ep.meta.attrs["tasks"][0], want["task"]);
    }
    assert_eq!(data.attrs["lerobot_info"]["codebase_version"], "v3.0");
}

#[test]
fn a_video_dataset_decodes_to_the_frames_lerobots_pyav_backend_gives() {
    let data = read(&fixture("v3_video")).unwrap();
    assert_numbers_match(&data);
    assert_frames_are_lerobots(&data, &expected_of("v3_video"));
}

#[test]
fn video_datasets_v3_and_v2_1_read_their_frames_in_place() {
    let truth = read(&fixture("v3_image")).unwrap();
    // AV1 at lerobot's crf 30 on 64 px frames: ~34 dB once, ~31 dB cut and coded again.
    for (name, floor) in [("v3_video", 30.0), ("v21_video", 27.0)] {
        let data = read(&fixture(name)).unwrap();
        assert_numbers_match(&data);
        for (ep, png) in data.episodes.iter().zip(&truth.episodes) {
            let n = ep.steps.frame_bytes();
            for (t, (got, want)) in ep
                .steps
                .agentview
                .chunks(n)
                .zip(png.steps.agentview.chunks(n))
                .enumerate()
            {
                let db = psnr(got, want);
                assert!(
                    db >= floor,
                    "{name} {} frame {t}: {db:.1} dB",
                    ep.meta.demo_key
                );
                // The frame one step off would be far worse: the frames are aligned.
                if t + 1 < ep.steps.len {
                    let next = &png.steps.agentview[(t + 1) * n..(t + 2) * n];
                    assert!(
                        psnr(got, next) < db,
                        "{name} frame {t} is closer to frame {}",
                        t + 1
                    );
                }
            }
        }
    }
}

/// A copy of fixture `name` in `dir`, to damage.
fn copy_of(name: &str, dir: &Path) -> PathBuf {
    let to = dir.join(name);
    copy_dir(&fixture(name), &to);
    to
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let p = entry.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

/// Rewrites the parquet file at `path` with `edit` applied to its one batch.
fn edit_parquet(path: &Path, edit: impl Fn(RecordBatch) -> RecordBatch) {
    let f = std::fs::File::open(path).unwrap();
    let batches: Vec<RecordBatch> = ParquetRecordBatchReaderBuilder::try_new(f)
        .unwrap()
        .build()
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let b = deltalake::arrow::compute::concat_batches(&batches[0].schema(), &batches).unwrap();
    let b = edit(b);
    let mut w =
        ArrowWriter::try_new(std::fs::File::create(path).unwrap(), b.schema(), None).unwrap();
    w.write(&b).unwrap();
    w.close().unwrap();
}

/// `b` with column `name` replaced by `values`.
fn with_column(b: RecordBatch, name: &str, values: ArrayRef) -> RecordBatch {
    let i = b.schema().index_of(name).unwrap();
    let mut cols = b.columns().to_vec();
    cols[i] = deltalake::arrow::compute::cast(&values, b.schema().field(i).data_type()).unwrap();
    RecordBatch::try_new(b.schema(), cols).unwrap()
}

/// `info.json` of `dir` with `edit` applied.
fn edit_info(dir: &Path, edit: impl Fn(&mut Value)) {
    let path = dir.join("meta/info.json");
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();
}

/// Reads the damaged `dir` and checks that the error names every part in `parts`.
fn assert_refused(dir: &Path, parts: &[&str]) -> String {
    let err = match read(dir) {
        Ok(_) => panic!("{} was read", dir.display()),
        Err(e) => e.to_string(),
    };
    eprintln!("refused: {err}");
    for part in parts {
        assert!(err.contains(part), "`{part}` not in: {err}");
    }
    err
}

const DATA: &str = "data/chunk-000/file-000.parquet";
const VIDEO: &str = "videos/observation.images.image/chunk-000/file-000.mp4";

#[test]
fn a_missing_info_or_data_file_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_image", tmp.path());
    std::fs::remove_file(dir.join(DATA)).unwrap();
    assert_refused(&dir, &[DATA, "episode 0", "the data file is missing"]);
    std::fs::remove_file(dir.join("meta/info.json")).unwrap();
    assert_refused(&dir, &["meta/info.json", "missing"]);
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v21_video", tmp.path());
    std::fs::remove_file(dir.join("data/chunk-000/episode_000001.parquet")).unwrap();
    assert_refused(&dir, &["episode_000001.parquet", "episode 1", "missing"]);
}

#[test]
fn an_unknown_version_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_image", tmp.path());
    edit_info(&dir, |v| v["codebase_version"] = "v2.0".into());
    assert_refused(
        &dir,
        &["meta/info.json", "codebase_version", "`v2.0` is not read"],
    );
}

#[test]
fn a_feature_info_lists_but_the_data_lacks_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_image", tmp.path());
    edit_info(
        &dir,
        |v| {
            v["features"]["observation.effort"] =
                serde_json::json!({"dtype": "float32", "shape": [7], "names": null})
        },
    );
    assert_refused(
        &dir,
        &[DATA, "episode 0", "observation.effort", "no such column"],
    );
}

#[test]
fn a_video_shorter_than_its_episode_and_a_corrupt_one_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_video", tmp.path());
    let video = dir.join(VIDEO);
    reencode(&dir, &["-frames:v", "25"]);
    assert_refused(
        &dir,
        &[
            VIDEO,
            "episode 2",
            "observation.images.image",
            "shorter than its episode",
        ],
    );
    let bytes = std::fs::read(fixture("v3_video").join(VIDEO)).unwrap();
    let mut corrupt = bytes[..bytes.len() / 3].to_vec();
    corrupt.extend(std::iter::repeat_n(0x5a, bytes.len() / 3));
    std::fs::write(&video, corrupt).unwrap();
    assert_refused(
        &dir,
        &[
            VIDEO,
            "episode 0, observation.images.image, frame",
            "FFmpeg cannot decode",
        ],
    );
}

#[test]
fn timestamps_off_the_grid_are_named_by_episode_and_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_image", tmp.path());
    edit_parquet(&dir.join(DATA), |b| {
        let mut t: Vec<f32> = (0..b.num_rows()).map(|i| (i % 10) as f32 / 20.0).collect();
        t[13] += 0.01;
        with_column(b, "timestamp", Arc::new(Float32Array::from(t)))
    });
    assert_refused(
        &dir,
        &[DATA, "episode 1, frame 3, timestamp", "off the 1/fps grid"],
    );
    // Within the mapping's tolerance, the same jitter reads.
    let loose = LerobotMapping {
        tolerance_s: 0.02,
        ..LerobotMapping::default()
    };
    assert!(LerobotReader::new(loose).read(&dir, None).is_ok());
}

#[test]
fn episode_indices_that_disagree_with_the_metadata_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_image", tmp.path());
    edit_parquet(&dir.join(DATA), |b| {
        let mut e: Vec<i64> = (0..b.num_rows() as i64).map(|i| i / 10).collect();
        e[29] = 7;
        with_column(b, "episode_index", Arc::new(Int64Array::from(e)))
    });
    assert_refused(&dir, &[DATA, "episode 7", "meta/episodes does not list it"]);
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v21_video", tmp.path());
    let episodes = dir.join("meta/episodes.jsonl");
    let text = std::fs::read_to_string(&episodes).unwrap();
    std::fs::write(
        &episodes,
        text.replacen("\"length\": 10", "\"length\": 11", 1),
    )
    .unwrap();
    // info.json agrees with the listing: the rows are what disagree.
    edit_info(&dir, |v| v["total_frames"] = 31.into());
    assert_refused(
        &dir,
        &[
            "episode_000000.parquet",
            "episode 0",
            "11 frames",
            "10 rows",
        ],
    );
}

#[test]
fn a_mapping_that_names_a_missing_feature_is_refused() {
    let mapping = LerobotMapping {
        eye_in_hand: Some("observation.images.front".into()),
        ..LerobotMapping::default()
    };
    let err = LerobotReader::new(mapping)
        .read(&fixture("v3_video"), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("meta/info.json") && err.contains("observation.images.front"),
        "{err}"
    );
}

/// `dir`'s video of `VIDEO` re-encoded by FFmpeg with `args` (lossless x264).
fn reencode(dir: &Path, args: &[&str]) {
    let video = dir.join(VIDEO);
    let tmp = video.with_extension("tmp.mp4");
    let status = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-i"])
        .arg(&video)
        .args(args)
        .args(["-c:v", "libx264", "-qp", "0", "-pix_fmt", "yuv420p"])
        .arg(&tmp)
        .status()
        .unwrap();
    assert!(status.success());
    std::fs::rename(&tmp, &video).unwrap();
}

#[test]
fn a_frame_shape_or_rate_that_the_stream_contradicts_is_refused_with_both_values() {
    let tmp = tempfile::tempdir().unwrap();
    for (shape, stream) in [([32, 32, 3], "64x64"), ([16, 256, 3], "64x64")] {
        let dir = copy_of("v3_video", &tmp.path().join(format!("{}", shape[1])));
        edit_info(&dir, |v| {
            v["features"]["observation.images.image"]["shape"] = serde_json::json!(shape)
        });
        let declared = format!("{}x{} (height x width)", shape[0], shape[1]);
        assert_refused(
            &dir,
            &[
                VIDEO,
                "episode 0, observation.images.image",
                &declared,
                stream,
            ],
        );
    }
    // Re-timed to 40 fps, info.json still saying 20.
    let dir = copy_of("v3_video", &tmp.path().join("retimed"));
    reencode(&dir, &["-r", "40"]);
    assert_refused(
        &dir,
        &[VIDEO, "observation.images.image", "20 fps", "40 fps"],
    );
    // Another pixel format than the stream's.
    let dir = copy_of("v3_video", &tmp.path().join("pix"));
    edit_info(&dir, |v| {
        v["features"]["observation.images.image"]["info"]["video.pix_fmt"] = "yuv444p".into()
    });
    assert_refused(
        &dir,
        &[VIDEO, "pixel format yuv444p", "the video stream is yuv420p"],
    );
}

#[test]
fn an_image_whose_header_contradicts_info_json_is_refused_unread() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_image", tmp.path());
    edit_info(&dir, |v| {
        v["features"]["observation.images.image"]["shape"] = serde_json::json!([32, 32, 3])
    });
    assert_refused(
        &dir,
        &[DATA, "episode 0, frame 0", "the image is 64x64", "32x32"],
    );
}

#[test]
fn an_episode_listed_twice_is_refused_naming_both_rows() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_image", tmp.path());
    let episodes = dir.join("meta/episodes/chunk-000/file-000.parquet");
    edit_parquet(&episodes, |b| {
        deltalake::arrow::compute::concat_batches(&b.schema(), [&b, &b.slice(1, 1)]).unwrap()
    });
    edit_info(&dir, |v| {
        v["total_episodes"] = 4.into();
        v["total_frames"] = 40.into();
    });
    assert_refused(
        &dir,
        &[
            "meta/episodes",
            "episode_index 1",
            "listed twice",
            "row 1",
            "row 3",
        ],
    );
}

#[test]
fn totals_that_the_metadata_contradicts_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_image", tmp.path());
    let episodes = dir.join("meta/episodes/chunk-000/file-000.parquet");
    edit_parquet(&episodes, |b| b.slice(0, 2));
    assert_refused(
        &dir,
        &[
            "meta/info.json",
            "total_episodes",
            "says 3 episodes",
            "lists 2",
        ],
    );
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v21_video", tmp.path());
    let jsonl = dir.join("meta/episodes.jsonl");
    let text = std::fs::read_to_string(&jsonl).unwrap();
    let kept: Vec<&str> = text.lines().take(2).collect();
    std::fs::write(&jsonl, kept.join("\n") + "\n").unwrap();
    assert_refused(&dir, &["total_episodes", "says 3 episodes", "lists 2"]);
}

#[test]
fn templates_that_leave_the_dataset_or_pad_past_a_file_name_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    for (template, says) in [
        ("../elsewhere/stolen.parquet", "climbs with `..`"),
        ("/etc/stolen.parquet", "is absolute"),
        ("data/file-{file_index:0100000d}.parquet", "100000 digits"),
    ] {
        let dir = copy_of("v3_image", &tmp.path().join(says.replace(' ', "_")));
        edit_info(&dir, |v| v["data_path"] = template.into());
        assert_refused(&dir, &["meta/info.json", "data_path", says]);
        let err = LerobotReader::default()
            .source_files(&dir)
            .unwrap_err()
            .to_string();
        assert!(err.contains(says), "the identity refuses it too: {err}");
    }
}

#[test]
fn sizes_no_dataset_has_are_refused_by_field_not_allocated() {
    let tmp = tempfile::tempdir().unwrap();
    for shape in [
        serde_json::json!([100000, 100000, 3]),
        serde_json::json!([4_611_686_018_427_387_904u64, 1, 3]),
    ] {
        let dir = copy_of("v3_video", &tmp.path().join(shape[0].to_string()));
        edit_info(&dir, |v| {
            v["features"]["observation.images.image"]["shape"] = shape.clone()
        });
        assert_refused(
            &dir,
            &[
                "meta/info.json",
                "features.observation.images.image.shape",
                "each side must be",
            ],
        );
    }
}

#[test]
fn nan_timestamps_are_refused_as_nan() {
    let tmp = tempfile::tempdir().unwrap();
    for name in ["v3_image", "v3_video"] {
        let dir = copy_of(name, tmp.path());
        edit_parquet(&dir.join(DATA), |b| {
            let mut t: Vec<f32> = (0..b.num_rows()).map(|i| (i % 10) as f32 / 20.0).collect();
            t[12] = f32::NAN;
            with_column(b, "timestamp", Arc::new(Float32Array::from(t)))
        });
        assert_refused(
            &dir,
            &[DATA, "episode 1, frame 2, timestamp", "NaN is not a time"],
        );
    }
}

#[test]
fn the_identity_covers_the_files_the_reader_reads_and_nothing_beside_them() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_of("v3_video", tmp.path());
    let reader = LerobotReader::default();
    let files = reader.source_files(&dir).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|f| f.strip_prefix(&dir).unwrap().display().to_string())
        .collect();
    assert!(names.contains(&DATA.to_string()) && names.contains(&VIDEO.to_string()));
    assert!(names.contains(&"meta/info.json".to_string()), "{names:?}");
    // A note, a store and a FIFO beside the data are not the dataset's.
    std::fs::write(dir.join("README.md"), "# notes").unwrap();
    std::fs::create_dir_all(dir.join("raidstore-data/tables")).unwrap();
    std::fs::write(dir.join("raidstore-data/tables/x.json"), "{}").unwrap();
    let fifo = dir.join("meta/pipe");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    assert_eq!(reader.source_files(&dir).unwrap(), files);
    // A FIFO where the metadata names a file is refused by name, never opened.
    std::fs::remove_file(dir.join(DATA)).unwrap();
    assert!(std::process::Command::new("mkfifo")
        .arg(dir.join(DATA))
        .status()
        .unwrap()
        .success());
    let err = reader.source_files(&dir).unwrap_err().to_string();
    assert!(
        err.contains(DATA) && err.contains("not a regular file"),
        "{err}"
    );
}

#[tokio::test]
async fn a_dataset_ingests_once_and_a_damaged_one_leaves_the_store_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let store = Store::open(tmp.path().join("store").to_str().unwrap()).unwrap();
    let reader: Arc<dyn SourceReader> = Arc::new(LerobotReader::default());
    let opts = IngestOptions::default();
    let good = copy_of("v3_video", tmp.path());
    let report = ingest_paths(&store, reader.clone(), std::slice::from_ref(&good), &opts)
        .await
        .unwrap();
    assert!(
        matches!(
            report.files[0].1,
            FileOutcome::Ingested {
                episodes: 3,
                steps: 30,
                ..
            }
        ),
        "{:?}",
        report.files
    );
    let again = ingest_paths(&store, reader.clone(), std::slice::from_ref(&good), &opts)
        .await
        .unwrap();
    assert!(matches!(
        again.files[0].1,
        FileOutcome::AlreadyIngested { .. }
    ));
    let before = versions(&store).await;
    let bad = copy_of("v3_image", tmp.path());
    std::fs::remove_file(bad.join(DATA)).unwrap();
    // The parent folder holds both: each dataset is a source of its own.
    let report = ingest_paths(&store, reader, &[tmp.path().to_path_buf()], &opts)
        .await
        .unwrap();
    assert_eq!(report.files.len(), 2, "{:?}", report.files);
    assert_eq!(report.failed(), 1);
    assert_eq!(
        versions(&store).await,
        before,
        "the failed dataset left a trace"
    );
}

/// Every table's name, version and rows.
async fn versions(store: &Store) -> Vec<(String, Option<u64>, u64)> {
    let tables = store.table_info().await.unwrap();
    tables
        .into_iter()
        .map(|t| (t.name, t.version, t.rows))
        .collect()
}

/// The LeRobot reader as an earlier release had it: a dataset known by every file
/// under its folder.
struct EveryFileReader(LerobotReader);

impl SourceReader for EveryFileReader {
    fn format(&self) -> &'static str {
        self.0.format()
    }
    fn extensions(&self) -> &'static [&'static str] {
        self.0.extensions()
    }
    fn layout(&self) -> raid_ingest::SourceLayout {
        self.0.layout()
    }
    fn read_into(
        &self,
        path: &Path,
        dataset: Option<&str>,
        sink: &mut dyn raid_ingest::StepSink,
    ) -> Result<raid_ingest::SourceMeta, raid_ingest::IngestError> {
        self.0.read_into(path, dataset, sink)
    }
}

#[tokio::test]
async fn a_dataset_a_store_knows_by_its_earlier_identity_is_not_taken_for_changed() {
    let tmp = tempfile::tempdir().unwrap();
    let store = Store::open(tmp.path().join("store").to_str().unwrap()).unwrap();
    let dir = copy_of("v3_image", tmp.path());
    std::fs::write(dir.join("README.md"), "# notes").unwrap();
    let paths = [dir.clone()];
    let opts = IngestOptions::default();
    let old: Arc<dyn SourceReader> = Arc::new(EveryFileReader(LerobotReader::default()));
    let first = ingest_paths(&store, old, &paths, &opts).await.unwrap();
    assert!(matches!(first.files[0].1, FileOutcome::Ingested { .. }));
    let before = versions(&store).await;
    let reader: Arc<dyn SourceReader> = Arc::new(LerobotReader::default());
    let again = ingest_paths(&store, reader.clone(), &paths, &opts)
        .await
        .unwrap();
    assert!(
        matches!(again.files[0].1, FileOutcome::AlreadyIngested { .. }),
        "{:?}",
        again.files
    );
    assert_eq!(versions(&store).await, before);
    // Changed for real since: refused as changed, not added beside the old one.
    edit_info(&dir, |v| v["robot_type"] = "franka".into());
    let changed = ingest_paths(&store, reader, &paths, &opts).await.unwrap();
    let FileOutcome::Failed(e) = &changed.files[0].1 else {
        panic!("{:?}", changed.files)
    };
    assert!(
        e.to_string().contains("changed since it was ingested"),
        "{e}"
    );
    assert_eq!(versions(&store).await, before);
}
