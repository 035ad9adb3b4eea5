//! The physical Arrow types a table's Parquet files are written with.
//!
//! Delta has one list type (`array<…>`), which delta-rs reads back as Arrow
//! `List`. A batch built with `FixedSizeList` would be written as it is, so one
//! table could hold files of both types, and readers that check each file against
//! the Delta schema (Polars) refuse such a table. Every batch is therefore brought
//! to the physical types the Delta schema declares before it is written.

use deltalake::arrow::array::{Array, ArrayRef, FixedSizeListArray, ListArray, RecordBatch};
use deltalake::arrow::buffer::OffsetBuffer;
use deltalake::arrow::datatypes::{DataType, Field, FieldRef, Schema};
use deltalake::arrow::error::ArrowError;
use std::sync::Arc;

/// Name of a list's item field as delta-rs declares it when reading a Delta schema.
const LIST_ITEM: &str = "element";

/// `batch` with every fixed-size list (at any depth of lists) written as a list.
pub fn declared(batch: RecordBatch) -> Result<RecordBatch, ArrowError> {
    if !batch
        .schema()
        .fields()
        .iter()
        .any(|f| has_fixed(f.data_type()))
    {
        return Ok(batch);
    }
    let mut fields = Vec::with_capacity(batch.num_columns());
    let mut columns = Vec::with_capacity(batch.num_columns());
    for (field, column) in batch.schema().fields().iter().zip(batch.columns()) {
        let column = to_list(column)?;
        fields.push(
            field
                .as_ref()
                .clone()
                .with_data_type(column.data_type().clone()),
        );
        columns.push(column);
    }
    let schema = Schema::new_with_metadata(fields, batch.schema().metadata().clone());
    RecordBatch::try_new(Arc::new(schema), columns)
}

fn has_fixed(t: &DataType) -> bool {
    match t {
        DataType::FixedSizeList(_, _) => true,
        DataType::List(item) | DataType::LargeList(item) => has_fixed(item.data_type()),
        _ => false,
    }
}

/// A column with its fixed-size lists converted to lists (other columns as they are).
fn to_list(column: &ArrayRef) -> Result<ArrayRef, ArrowError> {
    match column.data_type() {
        DataType::FixedSizeList(_, _) => {
            let fixed = column
                .as_any()
                .downcast_ref::<FixedSizeListArray>()
                .expect("FixedSizeList type is a FixedSizeListArray");
            let size = fixed.value_length() as usize;
            let values = to_list(fixed.values())?;
            let item = item_field(fixed.data_type(), values.data_type());
            let offsets = OffsetBuffer::from_lengths(std::iter::repeat_n(size, fixed.len()));
            let list = ListArray::try_new(item, offsets, values, fixed.nulls().cloned())?;
            Ok(Arc::new(list))
        }
        DataType::List(_) => {
            let list = column
                .as_any()
                .downcast_ref::<ListArray>()
                .expect("List type is a ListArray");
            if !has_fixed(list.data_type()) {
                return Ok(column.clone());
            }
            let values = to_list(list.values())?;
            let item = item_field(list.data_type(), values.data_type());
            let rebuilt =
                ListArray::try_new(item, list.offsets().clone(), values, list.nulls().cloned())?;
            Ok(Arc::new(rebuilt))
        }
        _ => Ok(column.clone()),
    }
}

/// The item field of a converted list: the old item's nullability, the new type.
fn item_field(old: &DataType, values: &DataType) -> FieldRef {
    let nullable = match old {
        DataType::FixedSizeList(f, _) | DataType::List(f) => f.is_nullable(),
        _ => true,
    };
    Arc::new(Field::new(LIST_ITEM, values.clone(), nullable))
}

#[cfg(test)]
mod tests {
    use super::*;
    use deltalake::arrow::array::{Float32Array, Int64Array};

    fn fixed(values: Vec<f32>, size: i32, nulls: Option<Vec<bool>>) -> ArrayRef {
        let item = Arc::new(Field::new("item", DataType::Float32, true));
        Arc::new(
            FixedSizeListArray::try_new(
                item,
                size,
                Arc::new(Float32Array::from(values)),
                nulls.map(Into::into),
            )
            .unwrap(),
        )
    }

    #[test]
    fn fixed_size_lists_become_lists_with_the_same_values_and_nulls() {
        let col = fixed(
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            2,
            Some(vec![true, false, true]),
        );
        let schema = Schema::new(vec![
            Field::new("id", DataType::Int64, false),
            Field::new("v", col.data_type().clone(), true),
        ]);
        let batch = RecordBatch::try_new(
            Arc::new(schema),
            vec![Arc::new(Int64Array::from(vec![1, 2, 3])), col],
        )
        .unwrap();
        let out = declared(batch).unwrap();
        let list = out
            .column(1)
            .as_any()
            .downcast_ref::<ListArray>()
            .expect("a list");
        assert!(matches!(
            out.schema().field(1).data_type(),
            DataType::List(_)
        ));
        assert_eq!(list.len(), 3);
        assert!(list.is_null(1));
        let third = list.value(2);
        let third = third.as_any().downcast_ref::<Float32Array>().unwrap();
        assert_eq!(third.values().to_vec(), vec![5.0, 6.0]);
        assert_eq!(out.column(0).len(), 3);
    }

    #[test]
    fn batches_without_fixed_size_lists_are_unchanged() {
        let schema = Schema::new(vec![Field::new("id", DataType::Int64, false)]);
        let batch =
            RecordBatch::try_new(Arc::new(schema), vec![Arc::new(Int64Array::from(vec![7]))])
                .unwrap();
        assert_eq!(declared(batch.clone()).unwrap(), batch);
    }
}
