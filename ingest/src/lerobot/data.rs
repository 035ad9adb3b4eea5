//! The frames of a LeRobot data file (`data/chunk-*/file-*.parquet`): per row its
//! `episode_index`, `frame_index`, `timestamp`, and the numeric features as rows of
//! f32; image features as the PNG/JPEG bytes of their `{bytes, path}` structs.

use crate::error::IngestError;
use deltalake::arrow::array::{Array, ArrayRef, AsArray, RecordBatch};
use deltalake::arrow::compute::cast;
use deltalake::arrow::datatypes::{DataType, Field, Float32Type};
use raid_store::columns::i64s;
use std::sync::Arc;

/// The rows of one data batch, column by column.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    /// `episode_index` of each row.
    pub episode_index: Vec<i64>,
    /// `frame_index` of each row (its place in its episode).
    pub frame_index: Vec<i64>,
    /// `timestamp` of each row, in seconds from its episode's start.
    pub timestamp: Vec<f64>,
}

/// The index columns of `batch` (of `file`).
pub fn frames(file: &str, batch: &RecordBatch) -> Result<Frames, IngestError> {
    let int = |name: &str| {
        i64s(batch, name)
            .map(|a| a.values().to_vec())
            .map_err(|e| IngestError::invalid(file, name, e.to_string()))
    };
    let timestamp = column(file, batch, "timestamp")?;
    let timestamp = cast(&timestamp, &DataType::Float64)
        .map_err(|e| IngestError::invalid(file, "timestamp", format!("not a number: {e}")))?;
    Ok(Frames {
        episode_index: int("episode_index")?,
        frame_index: int("frame_index")?,
        timestamp: timestamp
            .as_primitive::<deltalake::arrow::datatypes::Float64Type>()
            .values()
            .to_vec(),
    })
}

impl Frames {
    /// Checks that every row's `timestamp` is its `frame_index / fps`, within
    /// `tolerance_s` (lerobot's own check when it loads); the first row off the grid
    /// is named by its episode and frame.
    pub fn check_grid(&self, file: &str, fps: f64, tolerance_s: f64) -> Result<(), IngestError> {
        let rows = self
            .episode_index
            .iter()
            .zip(&self.frame_index)
            .zip(&self.timestamp);
        for ((episode, frame), t) in rows {
            if !t.is_finite() {
                return Err(IngestError::invalid(
                    file,
                    format!("episode {episode}, frame {frame}, timestamp"),
                    format!("{t} is not a time"),
                ));
            }
            let expected = *frame as f64 / fps;
            if (t - expected).abs() > tolerance_s {
                return Err(IngestError::invalid(
                    file,
                    format!("episode {episode}, frame {frame}, timestamp"),
                    format!("{t:.6} s is off the 1/fps grid ({expected:.6} s at {fps} fps, tolerance {tolerance_s} s)"),
                ));
            }
        }
        Ok(())
    }
}

/// Numeric feature `key` of `batch` as `width` f32 per row, row after row. Lists,
/// fixed-size lists and (for width 1) plain numbers are read, of any float or int type.
pub fn vectors(
    file: &str,
    batch: &RecordBatch,
    key: &str,
    width: usize,
) -> Result<Vec<f32>, IngestError> {
    let col = column(file, batch, key)?;
    let bad = |message: String| IngestError::invalid(file, key, message);
    let target = DataType::List(Arc::new(Field::new("item", DataType::Float32, true)));
    let list = match col.data_type() {
        DataType::List(_) | DataType::LargeList(_) | DataType::FixedSizeList(_, _) => {
            cast(&col, &target).map_err(|e| bad(format!("not a list of numbers: {e}")))?
        }
        _ if width == 1 => {
            let values =
                cast(&col, &DataType::Float32).map_err(|e| bad(format!("not a number: {e}")))?;
            return Ok(values.as_primitive::<Float32Type>().values().to_vec());
        }
        other => return Err(bad(format!("is {other}, not a list of {width} numbers"))),
    };
    let list = list.as_list::<i32>();
    let mut out = Vec::with_capacity(list.len() * width);
    for i in 0..list.len() {
        let row = list.value(i);
        if row.len() != width || list.is_null(i) || row.null_count() > 0 {
            return Err(bad(format!(
                "row {i} has {} values, {width} expected",
                row.len()
            )));
        }
        out.extend_from_slice(row.as_primitive::<Float32Type>().values());
    }
    Ok(out)
}

/// Image feature `key` of `batch`: each row's encoded bytes (PNG or JPEG).
pub fn images(file: &str, batch: &RecordBatch, key: &str) -> Result<Vec<Vec<u8>>, IngestError> {
    let col = column(file, batch, key)?;
    let bad = |message: String| IngestError::invalid(file, key, message);
    let structs = col
        .as_struct_opt()
        .ok_or_else(|| bad("not a {bytes, path} struct".into()))?;
    let bytes = structs
        .column_by_name("bytes")
        .ok_or_else(|| bad("the struct has no `bytes`".into()))?;
    let bytes =
        cast(bytes, &DataType::Binary).map_err(|e| bad(format!("`bytes` is not binary: {e}")))?;
    let bytes = bytes.as_binary::<i32>();
    (0..bytes.len())
        .map(|i| match bytes.is_null(i) {
            true => Err(bad(format!(
                "row {i} has no bytes (a frame only by path is not read)"
            ))),
            false => Ok(bytes.value(i).to_vec()),
        })
        .collect()
}

/// `e` located in `episode` (the column readers name only the column).
pub fn in_episode(e: IngestError, episode: i64) -> IngestError {
    match e {
        IngestError::Invalid {
            file,
            location,
            message,
        } if !location.starts_with("episode ") => IngestError::Invalid {
            file,
            location: format!("episode {episode}, {location}"),
            message,
        },
        other => other,
    }
}

/// Column `name` of `batch`, or the error that it is absent from `file`.
fn column(file: &str, batch: &RecordBatch, name: &str) -> Result<ArrayRef, IngestError> {
    batch.column_by_name(name).cloned().ok_or_else(|| {
        IngestError::invalid(
            file,
            name,
            "a feature of info.json that the data file lacks",
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use deltalake::arrow::array::{
        BinaryArray, FixedSizeListArray, Float32Array, Int64Array, StringArray, StructArray,
    };

    /// Two rows as lerobot 0.4.4 writes them: a fixed-size-list action, an image struct.
    fn batch() -> RecordBatch {
        let action = FixedSizeListArray::try_new(
            Arc::new(Field::new("element", DataType::Float32, true)),
            2,
            Arc::new(Float32Array::from(vec![1.0, 2.0, 3.0, 4.0])),
            None,
        )
        .unwrap();
        let image = StructArray::from(vec![
            (
                Arc::new(Field::new("bytes", DataType::Binary, true)),
                Arc::new(BinaryArray::from(vec![&b"png0"[..], &b"png1"[..]])) as ArrayRef,
            ),
            (
                Arc::new(Field::new("path", DataType::Utf8, true)),
                Arc::new(StringArray::from(vec!["a.png", "b.png"])) as ArrayRef,
            ),
        ]);
        RecordBatch::try_from_iter(vec![
            ("action", Arc::new(action) as ArrayRef),
            ("image", Arc::new(image) as ArrayRef),
            (
                "timestamp",
                Arc::new(Float32Array::from(vec![0.0, 0.05])) as ArrayRef,
            ),
            (
                "frame_index",
                Arc::new(Int64Array::from(vec![0, 1])) as ArrayRef,
            ),
            (
                "episode_index",
                Arc::new(Int64Array::from(vec![3, 3])) as ArrayRef,
            ),
        ])
        .unwrap()
    }

    #[test]
    fn rows_vectors_and_images_are_read() {
        let b = batch();
        let f = frames("d.parquet", &b).unwrap();
        assert_eq!((f.episode_index, f.frame_index), (vec![3, 3], vec![0, 1]));
        assert!((f.timestamp[1] - 0.05).abs() < 1e-7);
        assert_eq!(
            vectors("d.parquet", &b, "action", 2).unwrap(),
            vec![1.0, 2.0, 3.0, 4.0]
        );
        assert_eq!(images("d.parquet", &b, "image").unwrap()[1], b"png1");
    }

    #[test]
    fn timestamps_off_the_grid_are_named_by_episode_and_frame() {
        let mut f = frames("d.parquet", &batch()).unwrap();
        f.check_grid("d.parquet", 20.0, 1e-4).unwrap();
        f.timestamp[1] = 0.07;
        let err = f
            .check_grid("d.parquet", 20.0, 1e-4)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with(
                "d.parquet: episode 3, frame 1, timestamp: 0.070000 s is off the 1/fps grid"
            ),
            "{err}"
        );
        f.timestamp[1] = f64::NAN;
        let err = f
            .check_grid("d.parquet", 20.0, 1e-4)
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "d.parquet: episode 3, frame 1, timestamp: NaN is not a time"
        );
    }

    #[test]
    fn a_missing_feature_or_a_wrong_width_is_named() {
        let b = batch();
        let err = vectors("d.parquet", &b, "observation.state", 8)
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "d.parquet: observation.state: a feature of info.json that the data file lacks"
        );
        let err = vectors("d.parquet", &b, "action", 7)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("action: row 0 has 2 values, 7 expected"),
            "{err}"
        );
        let err = images("d.parquet", &b, "action").unwrap_err().to_string();
        assert!(err.contains("not a {bytes, path} struct"), "{err}");
    }
}
