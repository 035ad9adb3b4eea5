//! The data files: one row per frame, columns as lerobot 0.4.4's writer makes them
//! (image structs `{bytes, path}` when there is no video, numeric features as
//! fixed-size lists of float32, `timestamp` float32, then the int64 indices), one
//! row group per episode, a new file once one holds [`DATA_FILES_SIZE_IN_MB`].

use super::json::Ordered;
use super::layout::{FileSlot, Layout, DATA_FILES_SIZE_IN_MB};
use super::read::EpisodeData;
use crate::error::InteropError;
use deltalake::arrow::array::{
    ArrayRef, BinaryArray, FixedSizeListArray, Float32Array, Int64Array, StringArray, StructArray,
};
use deltalake::arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::parquet::arrow::ArrowWriter;
use deltalake::parquet::basic::Compression;
use deltalake::parquet::file::properties::WriterProperties;
use serde_json::json;
use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The fields of an image struct: the PNG's bytes and its file name.
fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

/// FixedSizeList<float32, dim>, its items named `element` as pyarrow names them.
fn vector_type(dim: usize) -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("element", DataType::Float32, true)),
        dim as i32,
    )
}

/// The data files' schema, with the `huggingface` metadata `datasets` writes.
pub fn data_schema(layout: &Layout) -> SchemaRef {
    let mut fields = Vec::new();
    let mut hf = Ordered::default();
    if !layout.has_video() {
        for c in &layout.cameras {
            fields.push(Field::new(&c.key, DataType::Struct(image_fields()), true));
            hf.push(&c.key, json!({"_type": "Image"}));
        }
    }
    for v in layout.vectors() {
        fields.push(Field::new(&v.key, vector_type(v.dim), true));
        hf.push(
            &v.key,
            json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": v.dim, "_type": "List"}),
        );
    }
    fields.push(Field::new("timestamp", DataType::Float32, true));
    hf.push("timestamp", json!({"dtype": "float32", "_type": "Value"}));
    for k in ["frame_index", "episode_index", "index", "task_index"] {
        fields.push(Field::new(k, DataType::Int64, true));
        hf.push(k, json!({"dtype": "int64", "_type": "Value"}));
    }
    let mut info = Ordered::default();
    info.push_object("features", hf);
    let mut meta = Ordered::default();
    meta.push_object("info", info);
    let text = serde_json::to_string(&meta).expect("JSON");
    Arc::new(Schema::new(fields).with_metadata(HashMap::from([("huggingface".to_string(), text)])))
}

/// The rows of one episode.
pub struct EpisodeRows<'a> {
    /// The episode's data.
    pub data: &'a EpisodeData,
    /// Its PNG frames per camera (no video only).
    pub pngs: Vec<Vec<Vec<u8>>>,
    /// Its LeRobot episode index.
    pub episode_index: i64,
    /// Its task index.
    pub task_index: i64,
    /// The dataset-wide index of its first frame.
    pub first_index: i64,
}

/// The record batch of an episode's rows, in `schema`'s columns.
pub fn episode_batch(
    schema: &SchemaRef,
    layout: &Layout,
    rows: &EpisodeRows,
) -> Result<RecordBatch, InteropError> {
    let (d, n) = (rows.data, rows.data.n);
    let mut cols: Vec<ArrayRef> = Vec::new();
    for frames in &rows.pngs {
        let names: Vec<String> = (0..n).map(|i| format!("frame-{i:06}.png")).collect();
        let bytes = BinaryArray::from_iter_values(frames.iter());
        cols.push(Arc::new(StructArray::new(
            image_fields(),
            vec![Arc::new(bytes), Arc::new(StringArray::from(names))],
            None,
        )));
    }
    let mut vectors: Vec<&[f32]> = vec![&d.state, &d.action];
    vectors.extend(d.features.iter().map(Vec::as_slice));
    for (spec, values) in layout.vectors().iter().zip(vectors) {
        let item = Arc::new(Field::new("element", DataType::Float32, true));
        let arr = FixedSizeListArray::try_new(
            item,
            spec.dim as i32,
            Arc::new(Float32Array::from(values.to_vec())),
            None,
        )
        .map_err(|e| {
            InteropError::arrow(format!("{} of episode {}", spec.key, d.meta.episode_id), e)
        })?;
        cols.push(Arc::new(arr));
    }
    let fps = layout.fps as f64;
    cols.push(Arc::new(Float32Array::from_iter_values(
        (0..n).map(|i| (i as f64 / fps) as f32),
    )));
    cols.push(Arc::new(Int64Array::from_iter_values(0..n as i64)));
    cols.push(Arc::new(Int64Array::from(vec![rows.episode_index; n])));
    cols.push(Arc::new(Int64Array::from_iter_values(
        (0..n as i64).map(|i| rows.first_index + i),
    )));
    cols.push(Arc::new(Int64Array::from(vec![rows.task_index; n])));
    RecordBatch::try_new(schema.clone(), cols)
        .map_err(|e| InteropError::arrow(format!("data rows of episode {}", d.meta.episode_id), e))
}

/// The data files being written.
pub struct DataWriter {
    root: PathBuf,
    schema: SchemaRef,
    slot: FileSlot,
    open: Option<(PathBuf, ArrowWriter<File>)>,
    limit: usize,
}

impl DataWriter {
    /// Data files under `root` with `schema`.
    pub fn new(root: &Path, schema: SchemaRef) -> DataWriter {
        DataWriter {
            root: root.to_path_buf(),
            schema,
            slot: FileSlot::default(),
            open: None,
            limit: (DATA_FILES_SIZE_IN_MB * 1024 * 1024) as usize,
        }
    }

    /// Writes one episode's `batch` as a row group, into the current file or, when
    /// that one is full, a new one; returns the file's slot.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<FileSlot, InteropError> {
        if let Some((_, w)) = &self.open {
            if w.bytes_written() >= self.limit {
                self.close()?;
                self.slot = self.slot.next();
            }
        }
        if self.open.is_none() {
            let path = self.slot.data_path(&self.root);
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(|e| InteropError::io(dir, e))?;
            }
            let file = File::create(&path).map_err(|e| InteropError::io(&path, e))?;
            let props = WriterProperties::builder()
                .set_compression(Compression::SNAPPY)
                .build();
            let w = ArrowWriter::try_new(file, self.schema.clone(), Some(props))
                .map_err(|e| InteropError::parquet(&path, e))?;
            self.open = Some((path, w));
        }
        let (path, w) = self.open.as_mut().expect("opened above");
        w.write(batch)
            .map_err(|e| InteropError::parquet(&*path, e))?;
        w.flush().map_err(|e| InteropError::parquet(&*path, e))?;
        Ok(self.slot)
    }

    /// Closes the current file.
    fn close(&mut self) -> Result<(), InteropError> {
        if let Some((path, w)) = self.open.take() {
            w.close().map_err(|e| InteropError::parquet(&path, e))?;
        }
        Ok(())
    }

    /// Closes the last file.
    pub fn finish(mut self) -> Result<(), InteropError> {
        self.close()
    }
}

/// Writes `batch` as the whole Parquet file `path` (the metadata files).
pub fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<(), InteropError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| InteropError::io(dir, e))?;
    }
    let file = File::create(path).map_err(|e| InteropError::io(path, e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut w = ArrowWriter::try_new(file, batch.schema(), Some(props))
        .map_err(|e| InteropError::parquet(path, e))?;
    w.write(batch).map_err(|e| InteropError::parquet(path, e))?;
    w.close().map_err(|e| InteropError::parquet(path, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lerobot::options::VideoCodec;
    use crate::lerobot::read::Frames;
    use crate::lerobot::select::EpisodeMeta;

    fn episode(n: usize) -> EpisodeData {
        EpisodeData {
            meta: EpisodeMeta {
                episode_id: "e".into(),
                language: "t".into(),
                fps: 10.0,
                n_steps: n as i64,
                image_convention: "upright".into(),
                task_index: Some(0),
                source_uri: "f".into(),
                demo_key: "demo_0".into(),
                init_states: serde_json::Value::Null,
            },
            n,
            action: (0..n * 7).map(|v| v as f32).collect(),
            state: (0..n * 8).map(|v| -(v as f32)).collect(),
            cameras: vec![Frames {
                column: "agentview_rgb",
                height: 2,
                width: 2,
                pixels: vec![7; n * 12],
            }],
            features: Vec::new(),
        }
    }

    fn layout(video: VideoCodec) -> Layout {
        Layout {
            fps: 10,
            video,
            cameras: vec![crate::lerobot::layout::CameraSpec {
                key: "observation.images.image".into(),
                column: "agentview_rgb",
                height: 2,
                width: 2,
            }],
            features: Vec::new(),
            image_convention: "upright".into(),
        }
    }

    #[test]
    fn rows_hold_images_vectors_and_indices_and_files_rotate_when_full() {
        let (layout, ep) = (layout(VideoCodec::None), episode(3));
        let schema = data_schema(&layout);
        let png = super::super::png::encode(&ep.cameras[0].pixels[..12], 2, 2).unwrap();
        let rows = EpisodeRows {
            data: &ep,
            pngs: vec![vec![png.clone(); 3]],
            episode_index: 4,
            task_index: 1,
            first_index: 30,
        };
        let batch = episode_batch(&schema, &layout, &rows).unwrap();
        let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!(
            names,
            [
                "observation.images.image",
                "observation.state",
                "action",
                "timestamp",
                "frame_index",
                "episode_index",
                "index",
                "task_index"
            ]
        );
        use deltalake::arrow::array::{Array, AsArray};
        use deltalake::arrow::datatypes::{Float32Type, Int64Type};
        let index = batch.column(6).as_primitive::<Int64Type>();
        assert_eq!(index.values(), &[30, 31, 32]);
        let ts = batch.column(3).as_primitive::<Float32Type>();
        assert_eq!(ts.values(), &[0.0, 0.1, 0.2]);
        let img = batch.column(0).as_struct();
        assert_eq!(
            img.column(1).as_string::<i32>().value(2),
            "frame-000002.png"
        );
        assert_eq!(img.column(0).as_binary::<i32>().value(0), png.as_slice());
        let action = batch.column(2).as_fixed_size_list();
        assert_eq!(action.value(1).as_primitive::<Float32Type>().value(0), 7.0);
        assert_eq!(action.len(), 3);
        // A full file is closed and the next episode starts the next one.
        let dir = tempfile::tempdir().unwrap();
        let mut w = DataWriter::new(dir.path(), schema);
        w.limit = 1;
        assert_eq!(w.write(&batch).unwrap(), FileSlot { chunk: 0, file: 0 });
        assert_eq!(w.write(&batch).unwrap(), FileSlot { chunk: 0, file: 1 });
        w.finish().unwrap();
        for f in 0..2 {
            let path = FileSlot { chunk: 0, file: f }.data_path(dir.path());
            let file = std::fs::File::open(&path).unwrap();
            let r =
                deltalake::parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
                    file,
                )
                .unwrap();
            assert_eq!(
                r.metadata().file_metadata().num_rows(),
                3,
                "{}",
                path.display()
            );
        }
    }
}
