//! Flags and wiring of `raidstore rebuild`.

use crate::out::outln;
use anyhow::{bail, Context, Result};
use clap::Args;
use raid_service::{rebuild, summary, PipelineConfig, RebuildOptions};
use raid_store::Store;
use std::path::PathBuf;

/// `raidstore rebuild`.
#[derive(Args)]
pub struct RebuildArgs {
    /// The pipeline file (TOML): sources, encoders, banks, tags, lease.
    #[arg(long)]
    config: PathBuf,
    /// Lease owner name (default: host:pid:nonce).
    #[arg(long)]
    owner: Option<String>,
    /// The rebuild's clock, RFC 3339 (default: now): the dated tag's date and the
    /// lease's times. For backfilling a missed night, and for tests.
    #[arg(long)]
    as_of: Option<String>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `raidstore rebuild`: one incremental pass, under the store's rebuild lease.
pub async fn rebuild_cmd(store: &Store, a: RebuildArgs) -> Result<()> {
    let config = PipelineConfig::load(&a.config)?;
    let now = a
        .as_of
        .as_deref()
        .map(|t| {
            chrono::DateTime::parse_from_rfc3339(t)
                .map(|t| t.with_timezone(&chrono::Utc))
                .with_context(|| {
                    format!("--as-of `{t}`: expected RFC 3339, e.g. 2026-12-16T03:00:00Z")
                })
        })
        .transpose()?;
    let opts = RebuildOptions {
        owner: a.owner,
        now,
        progress: !a.json,
    };
    let record = rebuild(store, &config, &opts).await?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&record)?)?;
    } else {
        outln!("{}", summary(&record))?;
    }
    if !record.files_failed.is_empty() {
        bail!(
            "{} of {} source files failed; nothing of them was written",
            record.files_failed.len(),
            record.files_seen
        );
    }
    Ok(())
}
