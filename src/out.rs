//! What the subcommands print. `println!` panics when standard output is a pipe
//! whose reader has gone (`raidstore bank show fx | head -1`); everything printed
//! goes through [`write`] instead, which returns the I/O error, and `main` ends
//! quietly with status 0 on a broken pipe. Notes on standard error never fail a
//! command (nor panic when it is that closed pipe too, `2>&1 | head`).

use std::fmt;
use std::io::{self, Write};

/// Writes `args` to standard output.
pub fn write(args: fmt::Arguments<'_>) -> io::Result<()> {
    io::stdout().lock().write_fmt(args)
}

/// Flushes standard output, so that a write the buffer held back fails here, as
/// an error, and not silently at exit.
pub fn flush() -> io::Result<()> {
    io::stdout().lock().flush()
}

/// Writes `args` and a newline to standard error, ignoring a failure.
pub fn write_note(args: fmt::Arguments<'_>) {
    let _ = writeln!(io::stderr().lock(), "{args}");
}

/// `println!` that returns the I/O error instead of panicking.
#[macro_export]
macro_rules! outln {
    () => {
        $crate::out::write(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::out::write(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `print!` that returns the I/O error instead of panicking.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::out::write(format_args!($($arg)*))
    };
}

/// `eprintln!` that never panics (a note that cannot be written is dropped).
#[macro_export]
macro_rules! note {
    ($($arg:tt)*) => {
        $crate::out::write_note(format_args!($($arg)*))
    };
}
