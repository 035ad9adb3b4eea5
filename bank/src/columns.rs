//! The Arrow columns of a bank's payload and segments, built from and read back into
//! plain vectors: fixed-size lists of f32, text, int64 and booleans.

use crate::error::BankError;
use deltalake::arrow::array::{Array, ArrayRef, AsArray, FixedSizeListArray, Float32Array};
use deltalake::arrow::datatypes::{DataType, Field, Float32Type, Int64Type};
use deltalake::arrow::record_batch::RecordBatch;
use std::sync::Arc;

/// The error for column `name` not holding `expected` values.
fn not_a(name: &str, expected: String) -> BankError {
    BankError::PayloadColumnType {
        column: name.to_string(),
        expected,
    }
}

/// `values` as a fixed-size list column of `width` f32.
pub(crate) fn fsl(values: &[f32], width: usize) -> Result<ArrayRef, BankError> {
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    Ok(Arc::new(FixedSizeListArray::try_new(
        item,
        width as i32,
        Arc::new(Float32Array::from(values.to_vec())),
        None,
    )?))
}

/// The values of fixed-size list column `name` of `width` f32.
pub(crate) fn fsl_values(
    batch: &RecordBatch,
    name: &str,
    width: usize,
) -> Result<Vec<f32>, BankError> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| BankError::NoPayloadColumn {
            column: name.to_string(),
        })?;
    let list = col
        .as_fixed_size_list_opt()
        .filter(|l| l.value_length() as usize == width)
        .ok_or_else(|| not_a(name, format!("a list of {width} f32")))?;
    let start = if list.is_empty() {
        0
    } else {
        list.value_offset(0) as usize
    };
    let v = list
        .values()
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| not_a(name, "f32".into()))?;
    Ok(v.values()[start..start + list.len() * width].to_vec())
}

/// The values of text column `name`.
pub(crate) fn string_values(batch: &RecordBatch, name: &str) -> Result<Vec<String>, BankError> {
    let a = batch
        .column_by_name(name)
        .and_then(|a| a.as_string_opt::<i32>())
        .ok_or_else(|| not_a(name, "text".into()))?;
    Ok(a.iter()
        .map(|v| v.unwrap_or_default().to_string())
        .collect())
}

/// The values of int64 column `name`.
pub(crate) fn i64_values(batch: &RecordBatch, name: &str) -> Result<Vec<i64>, BankError> {
    let a = batch
        .column_by_name(name)
        .and_then(|a| a.as_primitive_opt::<Int64Type>())
        .ok_or_else(|| not_a(name, "int64".into()))?;
    Ok(a.values().to_vec())
}

/// The values of boolean column `name` (a null is false).
pub(crate) fn bool_values(batch: &RecordBatch, name: &str) -> Result<Vec<bool>, BankError> {
    let a = batch
        .column_by_name(name)
        .and_then(|a| a.as_boolean_opt())
        .ok_or_else(|| not_a(name, "boolean".into()))?;
    Ok(a.iter().map(|v| v.unwrap_or(false)).collect())
}
