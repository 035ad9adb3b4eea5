//! Query results cut into Flight messages of bounded size, each carrying only the
//! bytes its own rows reference.
//!
//! A zero-copy slice of a view array (`BinaryView` frames, `Utf8View` text) keeps
//! every data buffer of the batch it came from, and the IPC writer sends them all:
//! each slice of 320 frames at 128 px carried the whole 30 MB. Arrow Flight's own
//! splitting also counts only a view array's 16-byte views, so a batch of frames
//! went out as one 31 MB message, over the 16 MiB that gRPC clients (ADBC) accept
//! by default. Here the rows are measured as they will be sent, grouped into
//! pieces of at most [`MAX_MESSAGE_DATA`], and each piece is compacted before it
//! is encoded.

use raid_store::deltalake::arrow::array::{
    Array, ArrayRef, AsArray, FixedSizeListArray, GenericByteViewArray, GenericListArray,
    OffsetSizeTrait, StructArray,
};
use raid_store::deltalake::arrow::buffer::{Buffer, OffsetBuffer, ScalarBuffer};
use raid_store::deltalake::arrow::datatypes::{ByteViewType, DataType, FieldRef};
use raid_store::deltalake::arrow::error::ArrowError;
use raid_store::deltalake::arrow::record_batch::{RecordBatch, RecordBatchOptions};
use std::collections::hash_map::{Entry, HashMap};
use std::sync::Arc;

/// Most bytes of buffers one Flight message carries (a row larger than this goes
/// alone): a quarter of the 16 MiB gRPC clients accept by default, so the IPC
/// framing and padding never matter.
pub const MAX_MESSAGE_DATA: usize = 4 << 20;

/// `batch` as pieces of consecutive rows, each referencing at most `max` bytes of
/// buffers (or one row), compacted one at a time as the iterator is driven.
pub fn pieces(
    batch: RecordBatch,
    max: usize,
) -> impl Iterator<Item = Result<RecordBatch, ArrowError>> + Send {
    let ranges = if batch.num_rows() == 0 {
        vec![(0, 0)]
    } else {
        row_ranges(&row_sizes(&batch), max)
    };
    ranges
        .into_iter()
        .map(move |(offset, len)| compact(&batch.slice(offset, len)))
}

/// Consecutive `(offset, len)` ranges of rows whose sizes add up to at most `max`,
/// a row larger than `max` alone in its range.
fn row_ranges(sizes: &RowSizes, max: usize) -> Vec<(usize, usize)> {
    let mut ranges = Vec::new();
    let (mut start, mut bytes) = (0, 0usize);
    for row in 0..sizes.rows {
        let size = sizes.of(row);
        if row > start && bytes.saturating_add(size) > max {
            ranges.push((start, row - start));
            (start, bytes) = (row, 0);
        }
        bytes = bytes.saturating_add(size);
    }
    if sizes.rows > start {
        ranges.push((start, sizes.rows - start));
    }
    ranges
}

/// What each row of a batch costs in a message once compacted: a part every row
/// pays, plus a part of its own where rows differ (strings, frames, lists).
struct RowSizes {
    rows: usize,
    each: usize,
    own: Option<Vec<usize>>,
}

impl RowSizes {
    /// The size of `row`.
    fn of(&self, row: usize) -> usize {
        self.each + self.own.as_ref().map_or(0, |own| own[row])
    }

    /// Adds the sizes of another column of the same rows.
    fn add(&mut self, other: RowSizes) {
        self.each += other.each;
        self.own = match (self.own.take(), other.own) {
            (Some(mut mine), Some(theirs)) => {
                mine.iter_mut().zip(theirs).for_each(|(m, t)| *m += t);
                Some(mine)
            }
            (mine, theirs) => mine.or(theirs),
        };
    }
}

/// The sizes of the rows of `batch`, all columns together.
fn row_sizes(batch: &RecordBatch) -> RowSizes {
    let mut sizes = RowSizes {
        rows: batch.num_rows(),
        each: 0,
        own: None,
    };
    for column in batch.columns() {
        sizes.add(array_row_sizes(column.as_ref()));
    }
    sizes
}

/// The sizes of the rows of `array` as the IPC writer sends them after
/// [`compact`]: views and their out-of-line values, offsets and the values between
/// them, a list's share of its child, fixed widths.
fn array_row_sizes(array: &dyn Array) -> RowSizes {
    let rows = array.len();
    let uniform = |each| RowSizes {
        rows,
        each,
        own: None,
    };
    let own = |each, own: Vec<usize>| RowSizes {
        rows,
        each,
        own: Some(own),
    };
    match array.data_type() {
        DataType::BinaryView | DataType::Utf8View => own(16, out_of_line_lengths(array)),
        DataType::Binary => own(4, offset_gaps(array.as_binary::<i32>().value_offsets())),
        DataType::LargeBinary => own(8, offset_gaps(array.as_binary::<i64>().value_offsets())),
        DataType::Utf8 => own(4, offset_gaps(array.as_string::<i32>().value_offsets())),
        DataType::LargeUtf8 => own(8, offset_gaps(array.as_string::<i64>().value_offsets())),
        DataType::List(_) => list_row_sizes(array.as_list::<i32>()),
        DataType::LargeList(_) => list_row_sizes(array.as_list::<i64>()),
        DataType::FixedSizeList(_, n) => {
            let list = array.as_fixed_size_list();
            let n = usize::try_from(*n).unwrap_or(0);
            let child = array_row_sizes(list.values().as_ref());
            let offsets: Vec<usize> = (0..=rows).map(|r| r * n).collect();
            grouped(rows, 0, &child, &offsets)
        }
        DataType::Struct(_) => {
            let mut sizes = uniform(0);
            for child in array.as_struct().columns() {
                sizes.add(array_row_sizes(child.as_ref()));
            }
            sizes
        }
        DataType::Null => uniform(0),
        DataType::Boolean => uniform(1),
        t => match t.primitive_width() {
            Some(width) => uniform(width),
            // Types the store never serves (maps, unions, run-ends): an even share.
            None => uniform(array.get_array_memory_size().div_ceil(rows.max(1))),
        },
    }
}

/// The out-of-line bytes of each value of a view array (values of up to 12 bytes
/// live inside their view).
fn out_of_line_lengths(array: &dyn Array) -> Vec<usize> {
    let views = match array.data_type() {
        DataType::Utf8View => array.as_string_view().views(),
        _ => array.as_binary_view().views(),
    };
    views
        .iter()
        .map(|v| match *v as u32 as usize {
            len if len > 12 => len,
            _ => 0,
        })
        .collect()
}

/// The length between each pair of consecutive offsets.
fn offset_gaps<O: OffsetSizeTrait>(offsets: &[O]) -> Vec<usize> {
    offsets
        .windows(2)
        .map(|w| (w[1] - w[0]).as_usize())
        .collect()
}

/// The sizes of a list's rows: its offset, plus the sizes of the child values
/// between its offsets.
fn list_row_sizes<O: OffsetSizeTrait>(list: &GenericListArray<O>) -> RowSizes {
    let offsets = list.value_offsets();
    let first = offsets.first().map_or(0, |o| o.as_usize());
    let last = offsets.last().map_or(0, |o| o.as_usize());
    let child = array_row_sizes(list.values().slice(first, last - first).as_ref());
    let rebased: Vec<usize> = offsets.iter().map(|o| o.as_usize() - first).collect();
    grouped(list.len(), std::mem::size_of::<O>(), &child, &rebased)
}

/// Row sizes of a parent whose row `r` holds child rows `offsets[r]..offsets[r+1]`
/// and costs `own` bytes itself.
fn grouped(rows: usize, own: usize, child: &RowSizes, offsets: &[usize]) -> RowSizes {
    let sizes = offsets
        .windows(2)
        .map(|w| {
            let shared = (w[1] - w[0]) * child.each;
            let varying: usize = child.own.as_ref().map_or(0, |c| c[w[0]..w[1]].iter().sum());
            own + shared + varying
        })
        .collect();
    RowSizes {
        rows,
        each: 0,
        own: Some(sizes),
    }
}

/// `batch` holding only the bytes its rows reference: its view arrays (at any
/// depth of lists and structs) copied into buffers of their own. Arrays without
/// views are left as they are: the IPC writer already sends only the sliced part
/// of those.
pub fn compact(batch: &RecordBatch) -> Result<RecordBatch, ArrowError> {
    let columns = batch
        .columns()
        .iter()
        .map(compact_array)
        .collect::<Result<Vec<_>, _>>()?;
    let opts = RecordBatchOptions::new().with_row_count(Some(batch.num_rows()));
    RecordBatch::try_new_with_options(batch.schema(), columns, &opts)
}

/// `array` with its view arrays compacted (see [`compact`]).
fn compact_array(array: &ArrayRef) -> Result<ArrayRef, ArrowError> {
    if !has_views(array.data_type()) {
        return Ok(array.clone());
    }
    Ok(match array.data_type() {
        DataType::BinaryView => Arc::new(compact_views(array.as_binary_view())?),
        DataType::Utf8View => Arc::new(compact_views(array.as_string_view())?),
        DataType::List(field) => compact_list(array.as_list::<i32>(), field)?,
        DataType::LargeList(field) => compact_list(array.as_list::<i64>(), field)?,
        DataType::FixedSizeList(field, n) => {
            let list = array.as_fixed_size_list();
            Arc::new(FixedSizeListArray::try_new(
                field.clone(),
                *n,
                compact_array(list.values())?,
                list.nulls().cloned(),
            )?)
        }
        DataType::Struct(fields) => {
            let s = array.as_struct();
            let columns = s
                .columns()
                .iter()
                .map(compact_array)
                .collect::<Result<Vec<_>, _>>()?;
            Arc::new(StructArray::try_new(
                fields.clone(),
                columns,
                s.nulls().cloned(),
            )?)
        }
        // Views inside maps or unions, which the store never serves: sent as they are.
        _ => array.clone(),
    })
}

/// A view array holding only the bytes its views reference, each distinct region
/// once: views that point at the same bytes (a value a join repeats) go on
/// pointing at one copy. Arrow's `gc` would copy the value once per view.
fn compact_views<T: ByteViewType + ?Sized>(
    array: &GenericByteViewArray<T>,
) -> Result<GenericByteViewArray<T>, ArrowError> {
    let lengths = array.views().iter().map(|v| *v as u32 as usize);
    let referenced: usize = lengths.filter(|len| *len > 12).sum();
    if referenced > i32::MAX as usize {
        return Ok(array.gc()); // more than one buffer may address: gc splits them
    }
    let buffers = array.data_buffers();
    let mut data = Vec::new();
    let mut placed: HashMap<(u32, u32, u32), u128> = HashMap::new();
    let mut views = Vec::with_capacity(array.len());
    for (i, &view) in array.views().iter().enumerate() {
        let len = view as u32;
        if array.is_null(i) {
            views.push(0);
            continue;
        }
        if len <= 12 {
            views.push(view);
            continue;
        }
        // A view: length and prefix in the low 64 bits, then buffer index, offset.
        let (buffer, offset) = ((view >> 64) as u32, (view >> 96) as u32);
        let at = match placed.entry((buffer, offset, len)) {
            Entry::Occupied(e) => *e.get(),
            Entry::Vacant(e) => {
                let (start, end) = (offset as usize, offset as usize + len as usize);
                let bytes = buffers
                    .get(buffer as usize)
                    .and_then(|b| b.get(start..end))
                    .ok_or_else(|| {
                        ArrowError::InvalidArgumentError(format!(
                            "a view points past its buffers (buffer {buffer}, {start}..{end})"
                        ))
                    })?;
                let at = data.len() as u128;
                data.extend_from_slice(bytes);
                *e.insert(at)
            }
        };
        // Same length and prefix; buffer 0 (bits 64..96 clear), offset `at`.
        views.push((view & u128::from(u64::MAX)) | (at << 96));
    }
    let buffers = match data.is_empty() {
        true => vec![],
        false => vec![Buffer::from_vec(data)],
    };
    GenericByteViewArray::try_new(ScalarBuffer::from(views), buffers, array.nulls().cloned())
}

/// A list holding only the child values between its own offsets, compacted.
fn compact_list<O: OffsetSizeTrait>(
    list: &GenericListArray<O>,
    field: &FieldRef,
) -> Result<ArrayRef, ArrowError> {
    let offsets = list.value_offsets();
    let first = offsets.first().copied().unwrap_or_default();
    let last = offsets.last().copied().unwrap_or_default();
    let values = list
        .values()
        .slice(first.as_usize(), (last - first).as_usize());
    let rebased: ScalarBuffer<O> = offsets.iter().map(|o| *o - first).collect();
    Ok(Arc::new(GenericListArray::<O>::try_new(
        field.clone(),
        OffsetBuffer::new(rebased),
        compact_array(&values)?,
        list.nulls().cloned(),
    )?))
}

/// Whether values of type `t` live in view arrays anywhere inside it.
fn has_views(t: &DataType) -> bool {
    match t {
        DataType::BinaryView | DataType::Utf8View => true,
        DataType::List(f)
        | DataType::LargeList(f)
        | DataType::ListView(f)
        | DataType::LargeListView(f)
        | DataType::FixedSizeList(f, _)
        | DataType::Map(f, _) => has_views(f.data_type()),
        DataType::Struct(fields) => fields.iter().any(|f| has_views(f.data_type())),
        DataType::Union(fields, _) => fields.iter().any(|(_, f)| has_views(f.data_type())),
        DataType::Dictionary(_, v) => has_views(v),
        DataType::RunEndEncoded(_, v) => has_views(v.data_type()),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use raid_store::deltalake::arrow::array::{ListBuilder, StringViewBuilder};

    #[test]
    fn rows_are_grouped_up_to_the_bound_and_a_large_row_goes_alone() {
        let sizes = RowSizes {
            rows: 6,
            each: 1,
            own: Some(vec![2, 2, 2, 20, 0, 0]),
        };
        assert_eq!(row_ranges(&sizes, 6), vec![(0, 2), (2, 1), (3, 1), (4, 2)]);
    }

    #[test]
    fn a_slice_of_a_list_of_views_keeps_only_its_own_values() {
        let mut b = ListBuilder::new(StringViewBuilder::new());
        for row in 0..4 {
            for item in 0..2 {
                b.values()
                    .append_value(format!("{row}{item}{}", "x".repeat(100)));
            }
            b.append(true);
        }
        let list: ArrayRef = Arc::new(b.finish());
        let batch = RecordBatch::try_from_iter([("l", list)]).unwrap();
        let slice = batch.slice(1, 2);
        let compacted = compact(&slice).unwrap();
        assert_eq!(compacted, slice, "the same rows");
        let values = compacted.column(0).as_list::<i32>().values().clone();
        assert_eq!(values.len(), 4, "only the slice's four strings");
        let data: usize = values
            .as_string_view()
            .data_buffers()
            .iter()
            .map(|b| b.len())
            .sum();
        assert_eq!(data, 4 * 102);
        let sizes = row_sizes(&slice);
        assert_eq!(
            (sizes.of(0), sizes.of(1)),
            (4 + 2 * (16 + 102), 4 + 2 * (16 + 102))
        );
    }

    #[test]
    fn a_value_repeated_by_a_join_is_sent_once() {
        use raid_store::deltalake::arrow::array::{BinaryViewArray, UInt32Array};
        use raid_store::deltalake::arrow::compute::take;
        let frames = BinaryViewArray::from_iter_values([vec![7u8; 1000], vec![8u8; 1000]]);
        let indices = UInt32Array::from(vec![0, 1, 0, 1, 0, 1]);
        let repeated: ArrayRef = take(&frames, &indices, None).unwrap();
        let batch = RecordBatch::try_from_iter([("f", repeated)]).unwrap();
        let compacted = compact(&batch.slice(1, 4)).unwrap();
        assert_eq!(compacted, batch.slice(1, 4));
        let data: usize = compacted
            .column(0)
            .as_binary_view()
            .data_buffers()
            .iter()
            .map(|b| b.len())
            .sum();
        assert_eq!(data, 2000, "each frame once");
    }
}
