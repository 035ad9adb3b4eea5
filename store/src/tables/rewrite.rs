//! Replacing rows in the commit that appends their successors: the data files that
//! hold rows a [`Replaced`] names are removed, and their other rows written anew.

use super::staging::StagedFiles;
use crate::error::StoreError;
use crate::location::Store;
use crate::sql::sql_in_list;
use deltalake::arrow::array::{AsArray, BooleanArray};
use deltalake::arrow::compute::{cast, filter_record_batch};
use deltalake::arrow::datatypes::DataType;
use deltalake::arrow::error::ArrowError;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::kernel::{Action, LogicalFileView, Remove};
use deltalake::parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use deltalake::protocol::{DeltaOperation, SaveMode};
use deltalake::{DeltaTable, DeltaTableError};
use object_store::ObjectStoreExt as _;
use serde_json::Value;

/// The rows of a table that one unit of an append replaces, removed in the very
/// commit that adds the unit's rows: those whose string `column` holds one of
/// `values` (none, when `values` is empty).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Replaced {
    /// The string column that names the rows.
    pub column: String,
    /// Its values in the rows replaced.
    pub values: Vec<String>,
}

impl Store {
    /// The files of `table` that hold rows `replaced` names, and what replaces them:
    /// their other rows, written into new files. Nothing when no row matches.
    pub(super) async fn rewrite_without(
        &self,
        name: &str,
        table: &DeltaTable,
        replaced: &[&Replaced],
    ) -> Result<Rewrite, StoreError> {
        let mut rewrite = Rewrite::default();
        let replaced: Vec<&Replaced> = replaced
            .iter()
            .copied()
            .filter(|r| !r.values.is_empty())
            .collect();
        if replaced.is_empty() {
            return Ok(rewrite);
        }
        let err = |e| StoreError::delta(name, e);
        let mut writer = self.table_file_writer(name);
        let files: Vec<LogicalFileView> = table
            .snapshot()
            .map_err(err)?
            .log_data()
            .into_iter()
            .collect();
        for file in files.iter().filter(|f| may_hold(f, &replaced)) {
            if file.deletion_vector_descriptor().is_some() {
                let why = format!(
                    "{}: has a deletion vector, which raidstore does not rewrite",
                    file.path()
                );
                return Err(err(DeltaTableError::Generic(why)));
            }
            let batches = read_data_file(table, file).await.map_err(err)?;
            let mut kept = Vec::with_capacity(batches.len());
            let mut hit = false;
            for batch in batches {
                let keep = keep_mask(&batch, &replaced).map_err(|e| err(e.into()))?;
                hit |= keep.true_count() < batch.num_rows();
                kept.push(filter_record_batch(&batch, &keep).map_err(|e| err(e.into()))?);
            }
            if hit {
                rewrite.removes.push(file.remove_action(true));
                for batch in kept.into_iter().filter(|b| b.num_rows() > 0) {
                    writer.write(batch).await?;
                }
            }
        }
        rewrite.kept = writer.finish().await?;
        if !rewrite.removes.is_empty() {
            rewrite.predicates = replaced
                .iter()
                .map(|r| sql_in_list(&r.column, &r.values))
                .collect();
        }
        Ok(rewrite)
    }
}

/// The files an append removes in its commit, and the files of their rows it keeps.
#[derive(Default)]
pub(super) struct Rewrite {
    /// The removals of the files that held replaced rows.
    pub(super) removes: Vec<Remove>,
    /// The files of their other rows, written anew.
    pub(super) kept: StagedFiles,
    /// What the removed rows match, one predicate per replaced set.
    pub(super) predicates: Vec<String>,
}

impl Rewrite {
    /// The actions the commit adds for it: the kept rows' files, the removals.
    pub(super) fn actions(&self) -> impl Iterator<Item = Action> + '_ {
        let adds = self.kept.adds.iter().cloned().map(Action::Add);
        adds.chain(self.removes.iter().cloned().map(Action::Remove))
    }

    /// The commit's operation: an append, or a write that replaces the rows its
    /// predicate matches (Delta's `replaceWhere`).
    pub(super) fn operation(&self) -> DeltaOperation {
        if self.removes.is_empty() {
            return DeltaOperation::Write {
                mode: SaveMode::Append,
                partition_by: None,
                predicate: None,
            };
        }
        DeltaOperation::Write {
            mode: SaveMode::Overwrite,
            partition_by: None,
            predicate: Some(self.predicates.join(" OR ")),
        }
    }
}

/// Whether `file` may hold a row `replaced` names: its statistics' range of the
/// column covers one of the values (a file without statistics may).
fn may_hold(file: &LogicalFileView, replaced: &[&Replaced]) -> bool {
    let Some(stats) = file
        .stats()
        .and_then(|s| serde_json::from_str::<Value>(&s).ok())
    else {
        return true;
    };
    replaced.iter().any(|r| {
        let bound = |side: &str| stats[side][r.column.as_str()].as_str().map(str::to_string);
        match (bound("minValues"), bound("maxValues")) {
            (Some(lo), Some(hi)) => r.values.iter().any(|v| lo <= *v && *v <= hi),
            _ => true,
        }
    })
}

/// Every row of one data file of `table` (a file of raidstore's, so without
/// deletion vectors).
async fn read_data_file(
    table: &DeltaTable,
    file: &LogicalFileView,
) -> Result<Vec<RecordBatch>, DeltaTableError> {
    let objects = table.log_store().object_store(None);
    let bytes = objects
        .get(&file.object_store_path())
        .await?
        .bytes()
        .await?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(bytes)?.build()?;
    Ok(reader.collect::<Result<Vec<_>, _>>()?)
}

/// Which rows of `batch` to keep: those whose column of every `replaced` holds
/// none of its values.
fn keep_mask(batch: &RecordBatch, replaced: &[&Replaced]) -> Result<BooleanArray, ArrowError> {
    let mut keep = vec![true; batch.num_rows()];
    for r in replaced {
        let column = batch.column_by_name(&r.column).ok_or_else(|| {
            ArrowError::SchemaError(format!("no column `{}` to replace rows by", r.column))
        })?;
        let column = cast(column, &DataType::Utf8)?;
        let values: std::collections::HashSet<&str> = r.values.iter().map(String::as_str).collect();
        for (k, v) in keep.iter_mut().zip(column.as_string::<i32>().iter()) {
            *k &= !v.is_some_and(|v| values.contains(v));
        }
    }
    Ok(BooleanArray::from(keep))
}
