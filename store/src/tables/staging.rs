//! Data files written into a table and not committed yet ([`StagedFiles`]): no
//! reader sees them until a commit lists them. Written by a [`TableFileWriter`],
//! which streams record batches into Parquet files with raidstore's settings.

use crate::error::StoreError;
use crate::location::Store;
use crate::physical;
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::kernel::Add;
use deltalake::parquet::basic::Compression;
use deltalake::parquet::file::properties::{EnabledStatistics, WriterProperties};
use deltalake::parquet::schema::types::ColumnPath;
use deltalake::writer::{DeltaWriter, RecordBatchWriter};
use raid_schemas::columns::{features as f, steps as s};
use raid_schemas::layout;

/// Data files written into one table and not committed yet: no reader sees them
/// until a commit lists them ([`Store::commit_staged_units`]), and
/// [`Store::discard_staged`] removes them.
#[derive(Debug, Clone, Default)]
pub struct StagedFiles {
    /// The files' add actions, as a commit lists them.
    pub(super) adds: Vec<Add>,
    /// The schema they were written with (`None`: no rows were written).
    pub(super) schema: Option<SchemaRef>,
}

impl StagedFiles {
    /// Bytes of the written files.
    pub fn bytes(&self) -> u64 {
        self.adds.iter().map(|a| a.size.max(0) as u64).sum()
    }

    /// Adds the files of `other` (written with the same schema).
    pub fn extend(&mut self, other: StagedFiles) {
        self.adds.extend(other.adds);
        self.schema = self.schema.take().or(other.schema);
    }
}

/// Writes record batches into new data files of one table, encoding and streaming
/// them to storage as they come (a file is rolled at [`TARGET_FILE_BYTES`]), so a
/// long source never sits in memory whole. Nothing is committed, and a table that
/// does not exist yet is not created: `finish` hands the files over as
/// [`StagedFiles`].
pub struct TableFileWriter {
    store: Store,
    name: String,
    writer: Option<(RecordBatchWriter, SchemaRef)>,
}

/// Size at which a data file being written is closed and the next one begun.
pub const TARGET_FILE_BYTES: u64 = 64 << 20;

impl TableFileWriter {
    /// Encodes `batch` into the open file.
    pub async fn write(&mut self, batch: RecordBatch) -> Result<(), StoreError> {
        let err = |e| StoreError::delta(&self.name, e);
        let batch = physical::declared(batch).map_err(|e| err(e.into()))?;
        let (writer, _) = match &mut self.writer {
            Some(w) => w,
            None => {
                let w = self
                    .store
                    .data_file_writer(&self.name, batch.schema())
                    .await?;
                self.writer.insert((w, batch.schema()))
            }
        };
        writer.write(batch).await.map_err(err)
    }

    /// Closes the open file; every file written, uncommitted.
    pub async fn finish(self) -> Result<StagedFiles, StoreError> {
        let Some((mut writer, schema)) = self.writer else {
            return Ok(StagedFiles::default());
        };
        let adds = writer
            .flush()
            .await
            .map_err(|e| StoreError::delta(&self.name, e))?;
        Ok(StagedFiles {
            adds,
            schema: Some(schema),
        })
    }
}

/// Columns that hold raw frames or feature vectors: no dictionary, no min/max
/// statistics (megabytes of useless stats otherwise), and no data-skipping stats in
/// the Delta log.
const FRAME_COLUMNS: &[&str] = &[s::AGENTVIEW_RGB, s::EYE_IN_HAND_RGB, f::FEAT];

/// Largest row group a writer buffers before writing it out: 1024 steps of large
/// frames would otherwise hold gigabytes in memory.
const MAX_ROW_GROUP_BYTES: usize = 32 << 20;

fn writer_properties() -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_max_row_group_row_count(Some(1024))
        .set_max_row_group_bytes(Some(MAX_ROW_GROUP_BYTES));
    for c in FRAME_COLUMNS {
        let path = ColumnPath::from(*c);
        b = b
            .set_column_dictionary_enabled(path.clone(), false)
            .set_column_statistics_enabled(path, EnabledStatistics::None);
    }
    b.build()
}

impl Store {
    /// Writes each unit's rows into uncommitted data files of table `name`.
    pub(super) async fn stage_units(
        &self,
        name: &str,
        units: Vec<Vec<RecordBatch>>,
    ) -> Result<Vec<StagedFiles>, StoreError> {
        let mut staged = Vec::with_capacity(units.len());
        for unit in units {
            let mut writer = self.table_file_writer(name);
            for batch in unit {
                writer.write(batch).await?;
            }
            staged.push(writer.finish().await?);
        }
        Ok(staged)
    }

    /// A writer of new, uncommitted data files of table `name` (which need not
    /// exist yet).
    pub fn table_file_writer(&self, name: &str) -> TableFileWriter {
        TableFileWriter {
            store: self.clone(),
            name: name.to_string(),
            writer: None,
        }
    }

    /// The delta-rs writer behind a [`TableFileWriter`]: with the table's own
    /// statistics settings when it exists, else for its location with `schema`.
    async fn data_file_writer(
        &self,
        name: &str,
        schema: SchemaRef,
    ) -> Result<RecordBatchWriter, StoreError> {
        let err = |e| StoreError::delta(name, e);
        // The writer needs only the table's schema and settings, which no commit of
        // raidstore changes: a kept handle serves as it is, without a log read.
        let kept = self
            .tables
            .lock()
            .expect("table cache lock")
            .get(name)
            .cloned();
        let table = match kept {
            Some(t) => Some(t),
            None => self.current_table(name).await?,
        };
        let writer = match table {
            Some(table) => RecordBatchWriter::for_table(&table).map_err(err)?,
            None => RecordBatchWriter::try_new(
                self.url_of(&layout::table_path(name)),
                schema,
                None,
                Some(self.storage_options().clone()),
            )
            .map_err(err)?,
        };
        Ok(writer
            .with_writer_properties(writer_properties())
            .with_target_file_size(TARGET_FILE_BYTES))
    }

    /// Removes staged files that will never be committed.
    pub async fn discard_staged(&self, name: &str, files: StagedFiles) {
        for add in files.adds {
            let rel = format!("{}/{}", layout::table_path(name), add.path);
            if let Err(e) = self.delete_object(&rel).await {
                tracing::warn!("table `{name}`: cannot remove uncommitted file {rel}: {e}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;
    use std::sync::Arc;

    #[tokio::test]
    async fn fixed_size_lists_are_stored_as_the_lists_the_schema_declares() {
        use deltalake::arrow::array::{Array, FixedSizeListArray, Float32Array};
        use deltalake::arrow::datatypes::{DataType, Field, Schema};
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("with space").to_str().unwrap()).unwrap();
        let item = Arc::new(Field::new("item", DataType::Float32, true));
        let v = FixedSizeListArray::try_new(
            item,
            2,
            Arc::new(Float32Array::from(vec![1.0, 2.0])),
            None,
        )
        .unwrap();
        let schema = Schema::new(vec![Field::new("v", v.data_type().clone(), true)]);
        let batch = RecordBatch::try_new(Arc::new(schema), vec![Arc::new(v)]).unwrap();
        store
            .append("t", vec![batch], HashMap::new())
            .await
            .unwrap();
        let table = store.load_table("t").await.unwrap().unwrap();
        let files: Vec<String> = table.get_file_uris().unwrap().collect();
        assert_eq!(files.len(), 1);
        let path = files[0].trim_start_matches("file://");
        let reader =
            deltalake::parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
                std::fs::File::open(path).unwrap(),
            )
            .unwrap();
        let field = reader.schema().field(0).clone();
        assert!(matches!(field.data_type(), DataType::List(_)), "{field:?}");
    }
}
