//! The tasks: one per distinct language instruction, numbered in order of first
//! appearance, written as lerobot's `meta/tasks.parquet` (a pandas frame whose
//! index is the task text and whose one column is `task_index`).

use super::data::write_parquet;
use crate::error::InteropError;
use deltalake::arrow::array::{Int64Array, LargeStringArray};
use deltalake::arrow::datatypes::{DataType, Field, Schema};
use deltalake::arrow::record_batch::RecordBatch;
use serde_json::json;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// The column pandas keeps an unnamed index in.
const INDEX_COLUMN: &str = "__index_level_0__";

/// Task texts and their indices.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tasks {
    texts: Vec<String>,
    index: HashMap<String, i64>,
}

impl Tasks {
    /// The index of task `text`, adding it when new.
    pub fn index_of(&mut self, text: &str) -> i64 {
        if let Some(i) = self.index.get(text) {
            return *i;
        }
        let i = self.texts.len() as i64;
        self.texts.push(text.to_string());
        self.index.insert(text.to_string(), i);
        i
    }

    /// The task texts, by index.
    pub fn texts(&self) -> &[String] {
        &self.texts
    }

    /// Writes `meta/tasks.parquet` at `path`, with the `pandas` metadata that makes
    /// `pd.read_parquet` restore the task texts as the index.
    pub fn write(&self, path: &Path) -> Result<(), InteropError> {
        let pandas = json!({
            "index_columns": [INDEX_COLUMN],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                 "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": INDEX_COLUMN, "pandas_type": "unicode",
                 "numpy_type": "object", "metadata": null}
            ],
            "attributes": {},
            "creator": {"library": "raidstore", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.3"
        });
        let schema = Schema::new(vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new(INDEX_COLUMN, DataType::LargeUtf8, true),
        ])
        .with_metadata(HashMap::from([("pandas".to_string(), pandas.to_string())]));
        let batch = RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(Int64Array::from_iter_values(0..self.texts.len() as i64)),
                Arc::new(LargeStringArray::from_iter_values(&self.texts)),
            ],
        )
        .map_err(|e| InteropError::arrow("the tasks", e))?;
        write_parquet(path, &batch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tasks_are_numbered_in_order_of_first_appearance() {
        let mut t = Tasks::default();
        assert_eq!(
            ["b", "a", "b", "c", "a"].map(|x| t.index_of(x)),
            [0, 1, 0, 2, 1]
        );
        assert_eq!(t.texts(), ["b", "a", "c"]);
    }
}
