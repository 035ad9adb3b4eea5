//! What both binaries do around a command: logging to standard error, a quiet
//! panic hook for a panic delta-rs catches, and one way to end (an error printed in
//! one line and status 1; a reader that left the pipe early is no failure).

use crate::{note, out};
use anyhow::{Context, Result};

/// Sets the process up, runs `command`, and exits as described above.
pub fn main(command: impl FnOnce() -> Result<()>) {
    init_logging();
    quiet_caught_upload_panics();
    bound_upload_memory();
    let result = command().and_then(|()| out::flush().context("writing output"));
    if let Err(e) = result {
        if is_broken_pipe(&e) {
            return;
        }
        tracing::debug!("{e:?}");
        note!("error: {e:#}");
        std::process::exit(1);
    }
}

/// Bytes of closed data files whose upload may be in flight at once, unless
/// `DELTARS_MAX_IN_FLIGHT_UPLOAD_BYTES` says otherwise: two files of
/// [`raid_store::tables::TARGET_FILE_BYTES`].
const UPLOAD_BYTES_IN_FLIGHT: u64 = 2 * raid_store::tables::TARGET_FILE_BYTES;

/// delta-rs lets closed data files wait for their upload in memory up to a quarter
/// of the machine's RAM (at least 4 files, at most 32), so ingesting one 2 GB MCAP log
/// held 1.4-1.5 GB resident; two files in flight keep it at 0.7 GB and are as fast
/// (8.0 s against 8.2-9.6 s), since a store takes a file as fast as it is encoded.
/// delta-rs reads the setting only from the environment, so it is set here, before
/// any other thread exists.
fn bound_upload_memory() {
    const VAR: &str = "DELTARS_MAX_IN_FLIGHT_UPLOAD_BYTES";
    if std::env::var_os(VAR).is_none() {
        std::env::set_var(VAR, UPLOAD_BYTES_IN_FLIGHT.to_string());
    }
}

/// Runs `future` to completion on a new multi-threaded runtime.
pub fn block_on<T>(future: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    rt.block_on(future)
}

/// Logs to standard error. The Delta kernel logs each error it returns (with a
/// backtrace under RUST_BACKTRACE), and delta-rs's writer warns beside the error it
/// returns when it cannot abort a failed upload (a read-only store): the error,
/// printed in one line, says it all unless RAIDSTORE_LOG asks for more. delta-rs
/// logs every lost commit race as an error; the store retries it (and says so at
/// info level), and only a race it cannot win reaches the user, as its error.
fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("RAIDSTORE_LOG").unwrap_or_else(|_| {
                "warn,raid_service=info,buoyant_kernel=off,deltalake_core::datafile::writer=error,\
                 deltalake_core::kernel::transaction=off"
                    .into()
            }),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// After a failed upload delta-rs aborts it under `catch_unwind`, because
/// object_store panics when the upload had already shut down; the default hook
/// would print that caught panic (and its backtrace) before the real error.
fn quiet_caught_upload_panics() {
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let in_object_store = info.location().is_some_and(|l| {
            l.file().contains("object_store") && l.file().ends_with("buffered.rs")
        });
        let message = info.payload().downcast_ref::<&str>();
        if in_object_store && message == Some(&"Already shut down") {
            tracing::debug!("{info}");
        } else {
            default_hook(info)
        }
    }));
}

/// Whether `e` is a write to a pipe whose reader has gone (`raidstore sql … | head`,
/// `raidstore bank show fx | head -1`): the reader leaving early ends the pipeline,
/// it is not a failure of this command.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            || c.downcast_ref::<raid_store::StoreError>()
                .is_some_and(raid_store::StoreError::is_broken_pipe)
    })
}
