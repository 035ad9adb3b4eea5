//! Reading query results column by column, whatever physical type DataFusion chose
//! (`Utf8View`, `BinaryView`, `LargeList`...): each column is cast to one type.

use crate::error::StoreError;
use deltalake::arrow::array::{
    Array, ArrayRef, AsArray, BinaryArray, Int64Array, ListArray, StringArray,
};
use deltalake::arrow::compute::cast;
use deltalake::arrow::datatypes::{DataType, Field, Float64Type, Int64Type};
use deltalake::arrow::record_batch::RecordBatch;
use std::sync::Arc;

/// Column `name` of `batch` cast to `ty`.
fn column_as(batch: &RecordBatch, name: &str, ty: &DataType) -> Result<ArrayRef, StoreError> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| StoreError::NoColumn {
            column: name.to_string(),
        })?;
    cast(col, ty).map_err(|error| StoreError::ColumnType {
        column: name.to_string(),
        error: Box::new(error),
    })
}

/// Column `name` as UTF-8 strings.
pub fn strings(batch: &RecordBatch, name: &str) -> Result<StringArray, StoreError> {
    Ok(column_as(batch, name, &DataType::Utf8)?
        .as_string::<i32>()
        .clone())
}

/// Column `name` as i64.
pub fn i64s(batch: &RecordBatch, name: &str) -> Result<Int64Array, StoreError> {
    Ok(column_as(batch, name, &DataType::Int64)?
        .as_primitive::<Int64Type>()
        .clone())
}

/// Column `name` as binary.
pub fn binaries(batch: &RecordBatch, name: &str) -> Result<BinaryArray, StoreError> {
    Ok(column_as(batch, name, &DataType::Binary)?
        .as_binary::<i32>()
        .clone())
}

/// Column `name` as a list of f64 (from any numeric list or fixed-size list).
pub fn f64_lists(batch: &RecordBatch, name: &str) -> Result<ListArray, StoreError> {
    let ty = DataType::List(Arc::new(Field::new("item", DataType::Float64, true)));
    Ok(column_as(batch, name, &ty)?.as_list::<i32>().clone())
}

/// The values of row `i` of a list-of-f64 column (`None` when null).
pub fn f64_row(list: &ListArray, i: usize) -> Option<Vec<f64>> {
    if list.is_null(i) {
        return None;
    }
    let v = list.value(i);
    Some(v.as_primitive::<Float64Type>().values().to_vec())
}

/// Column `name` (any list or fixed-size list of numbers) as a row-major matrix of
/// `width` f32 per row, with a per-row presence mask (null rows are zeros).
/// A present row of another length is an error naming the row.
pub fn f32_matrix(
    batch: &RecordBatch,
    name: &str,
    width: usize,
) -> Result<(Vec<f32>, Vec<bool>), StoreError> {
    let ty = DataType::List(Arc::new(Field::new("item", DataType::Float32, true)));
    let col = column_as(batch, name, &ty)?;
    let list = col.as_list::<i32>();
    let values = list
        .values()
        .as_primitive::<deltalake::arrow::datatypes::Float32Type>();
    let offsets = list.value_offsets();
    let mut out = vec![0f32; list.len() * width];
    let mut present = vec![false; list.len()];
    for i in 0..list.len() {
        if list.is_null(i) {
            continue;
        }
        let (a, b) = (offsets[i] as usize, offsets[i + 1] as usize);
        if b - a != width {
            return Err(StoreError::ColumnWidth {
                column: name.to_string(),
                row: i,
                found: b - a,
                expected: width,
            });
        }
        out[i * width..(i + 1) * width].copy_from_slice(&values.values()[a..b]);
        present[i] = true;
    }
    Ok((out, present))
}
