//! The table format of query results: an aligned text table, in time linear in
//! what it prints; frames shown as their size, long values cut.

use crate::error::StoreError;
use deltalake::arrow::array::{Array, AsArray};
use deltalake::arrow::datatypes::DataType;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::arrow::util::display::{ArrayFormatter, FormatOptions};
use std::fmt;
use std::io::Write;

/// Most characters a cell of the table format shows; longer values end in `…`.
pub const TABLE_CELL_MAX: usize = 60;

/// The table format, in time linear in what it prints: each cell is formatted only
/// up to [`TABLE_CELL_MAX`] characters, then the columns are padded to their widths.
pub(super) fn write_table(batches: &[RecordBatch], out: &mut dyn Write) -> Result<(), StoreError> {
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    let Some(schema) = batches.first().map(|b| b.schema()) else {
        writeln!(out, "(0 rows)").map_err(StoreError::Write)?;
        return Ok(());
    };
    let header: Vec<String> = schema
        .fields()
        .iter()
        .map(|f| cell(|w| fmt::Write::write_str(w, f.name())))
        .collect();
    let mut body: Vec<Vec<String>> = Vec::with_capacity(rows);
    for b in batches {
        let columns = b
            .columns()
            .iter()
            .map(|c| ArrayFormatter::try_new(c.as_ref(), &FormatOptions::default()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(StoreError::Output)?;
        for i in 0..b.num_rows() {
            body.push(
                b.columns()
                    .iter()
                    .zip(&columns)
                    .map(|(col, fmt)| table_cell(col.as_ref(), fmt, i))
                    .collect(),
            );
        }
    }
    let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
    for row in &body {
        for (w, c) in widths.iter_mut().zip(row) {
            *w = (*w).max(c.chars().count());
        }
    }
    let rule = widths
        .iter()
        .fold(String::from("+"), |s, w| s + &"-".repeat(w + 2) + "+")
        + "\n";
    let mut text = rule.clone();
    push_row(&mut text, &header, &widths);
    text.push_str(&rule);
    for row in &body {
        push_row(&mut text, row, &widths);
    }
    if !body.is_empty() {
        text.push_str(&rule);
    }
    text.push_str(&format!(
        "({rows} row{})\n",
        if rows == 1 { "" } else { "s" }
    ));
    out.write_all(text.as_bytes()).map_err(StoreError::Write)
}

/// One line of the table: `| a | b |`, each cell padded to its column's width.
fn push_row(text: &mut String, cells: &[String], widths: &[usize]) {
    text.push('|');
    for (c, w) in cells.iter().zip(widths) {
        text.push(' ');
        text.push_str(c);
        text.extend(std::iter::repeat_n(' ', w - c.chars().count() + 1));
        text.push('|');
    }
    text.push('\n');
}

/// A cell of the table format: empty for null, binary as its size, anything else
/// as text of at most [`TABLE_CELL_MAX`] characters.
fn table_cell(col: &dyn Array, formatter: &ArrayFormatter, i: usize) -> String {
    if col.is_null(i) {
        String::new()
    } else if is_binary(col.data_type()) {
        format!("<{} bytes>", binary_len(col, i))
    } else {
        cell(|w| fmt::Write::write_fmt(w, format_args!("{}", formatter.value(i))))
    }
}

/// What `write` writes, control characters escaped so a row stays one line, cut to
/// [`TABLE_CELL_MAX`] characters. Formatting stops once the cut is certain, so a
/// megabyte value costs no more than a short one.
fn cell(write: impl FnOnce(&mut BoundedText) -> fmt::Result) -> String {
    let mut text = BoundedText::default();
    // An error here is the bound being reached: what is written so far is the cell.
    let _ = write(&mut text);
    text.finish()
}

/// A `fmt::Write` that refuses more than one character past [`TABLE_CELL_MAX`].
#[derive(Default)]
struct BoundedText {
    text: String,
    chars: usize,
}

impl fmt::Write for BoundedText {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for c in s.chars() {
            if self.chars > TABLE_CELL_MAX {
                return Err(fmt::Error);
            }
            if c.is_control() {
                for e in c.escape_default() {
                    self.text.push(e);
                    self.chars += 1;
                }
            } else {
                self.text.push(c);
                self.chars += 1;
            }
        }
        Ok(())
    }
}

impl BoundedText {
    fn finish(mut self) -> String {
        if self.chars > TABLE_CELL_MAX {
            let cut = self
                .text
                .char_indices()
                .nth(TABLE_CELL_MAX - 1)
                .map_or(self.text.len(), |(i, _)| i);
            self.text.truncate(cut);
            self.text.push('…');
        }
        self.text
    }
}

/// Whether `t` holds bytes (frames), shown by size or as hex, never as text.
pub(super) fn is_binary(t: &DataType) -> bool {
    matches!(
        t,
        DataType::Binary | DataType::LargeBinary | DataType::BinaryView
    )
}

/// Bytes of the value at row `i` of binary column `col`.
fn binary_len(col: &dyn Array, i: usize) -> usize {
    match col.data_type() {
        DataType::Binary => col.as_binary::<i32>().value(i).len(),
        DataType::LargeBinary => col.as_binary::<i64>().value(i).len(),
        DataType::BinaryView => col.as_binary_view().value(i).len(),
        _ => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::output::format::tests::batch;
    use crate::output::{write_batches, OutputFormat};
    use deltalake::arrow::array::StringArray;
    use deltalake::arrow::datatypes::{Field, Schema};
    use std::sync::Arc;

    #[test]
    fn table_shows_frame_sizes_not_bytes() {
        let mut out = Vec::new();
        write_batches(&[batch()], OutputFormat::Table, &mut out).unwrap();
        let s = String::from_utf8(out).unwrap();
        assert!(
            s.contains("<3 bytes>") && s.contains("<10 bytes>") && s.contains("(2 rows)"),
            "{s}"
        );
    }

    fn text_batch(values: Vec<Option<String>>) -> RecordBatch {
        let schema = Arc::new(Schema::new(vec![Field::new("s", DataType::Utf8, true)]));
        RecordBatch::try_new(schema, vec![Arc::new(StringArray::from(values))]).unwrap()
    }

    fn table(batches: &[RecordBatch]) -> String {
        let mut out = Vec::new();
        write_batches(batches, OutputFormat::Table, &mut out).unwrap();
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn table_keeps_short_text_and_cuts_long_text() {
        let s = table(&[text_batch(vec![
            Some("abc".into()),
            Some("x".repeat(TABLE_CELL_MAX)),
            Some("y".repeat(TABLE_CELL_MAX + 1)),
        ])]);
        assert!(s.contains("| abc "), "{s}");
        assert!(
            s.contains(&format!("| {} |", "x".repeat(TABLE_CELL_MAX))),
            "{s}"
        );
        let cut = format!("| {}… |", "y".repeat(TABLE_CELL_MAX - 1));
        assert!(s.contains(&cut), "{s}");
        assert!(s.ends_with("(3 rows)\n"), "{s}");
    }

    #[test]
    fn table_output_of_a_megabyte_cell_is_bounded_by_the_cell_limit() {
        // Cost linear in what is printed: the megabyte is never formatted in full, and
        // what is printed does not grow with it.
        // A view array, as the store's strings are.
        let big = "é".repeat(1 << 20);
        let schema = Arc::new(Schema::new(vec![Field::new("s", DataType::Utf8View, true)]));
        let values = deltalake::arrow::array::StringViewArray::from(vec![Some(big), None]);
        let s = table(&[RecordBatch::try_new(schema, vec![Arc::new(values)]).unwrap()]);
        let line = s.lines().nth(3).unwrap();
        assert_eq!(line.chars().count(), TABLE_CELL_MAX + 4, "{line}");
        assert!(line.ends_with("… |"), "{line}");
        assert!(s.len() < 10 * TABLE_CELL_MAX * 4, "{} bytes", s.len());
    }

    #[test]
    fn table_keeps_each_row_on_one_line() {
        let s = table(&[text_batch(vec![Some("a\nb\tc".into())])]);
        assert!(s.contains("| a\\nb\\tc |"), "{s}");
        assert_eq!(s.lines().count(), 6, "{s}");
    }

    #[test]
    fn table_cuts_long_lists_too() {
        use deltalake::arrow::array::{Float64Builder, ListBuilder};
        let mut b = ListBuilder::new(Float64Builder::new());
        b.values().append_slice(&vec![1.5; 100_000]);
        b.append(true);
        let list = b.finish();
        let schema = Arc::new(Schema::new(vec![Field::new(
            "v",
            list.data_type().clone(),
            true,
        )]));
        let batch = RecordBatch::try_new(schema, vec![Arc::new(list)]).unwrap();
        let s = table(&[batch]);
        assert!(s.contains("[1.5, 1.5,") && s.contains("… |"), "{s}");
        assert!(s.len() < 1000, "{s}");
    }

    #[test]
    fn table_of_no_rows_shows_the_columns() {
        let s = table(&[RecordBatch::new_empty(batch().schema())]);
        assert!(
            s.contains("| n | img |") && s.ends_with("(0 rows)\n"),
            "{s}"
        );
    }
}
