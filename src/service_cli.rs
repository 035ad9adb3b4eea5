//! Flags and wiring of `raidstore rebuild` and `raidstore serve`.

use crate::limits_cli::QueryLimitArgs;
use crate::{note, outln};
use anyhow::{bail, Context, Result};
use clap::Args;
use raid_service::auth::BearerToken;
use raid_service::{
    rebuild, serve, summary, terminated, PipelineConfig, RebuildOptions, Schedule,
    ScheduledRebuild, ServeOptions, SystemClock,
};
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
        cancel: None,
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

/// `raidstore serve`.
#[derive(Args)]
pub struct ServeArgs {
    /// Address to serve Flight SQL on (loopback by default; port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:50051")]
    addr: std::net::SocketAddr,
    /// A pipeline file to rebuild on the schedule (default schedule `0 3 * * *`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// When to rebuild: a cron expression (5 fields, or 6 with seconds first).
    #[arg(long, requires = "config")]
    schedule: Option<String>,
    /// Time zone the schedule is read in (an IANA name).
    #[arg(long, default_value = "UTC")]
    timezone: String,
    /// Require `authorization: Bearer <token>` on every call, the token being this
    /// file's first line.
    #[arg(long)]
    token_file: Option<PathBuf>,
    #[command(flatten)]
    limits: QueryLimitArgs,
    /// Most memory all running queries may hold together (default: no bound beyond
    /// each query's own); the query whose reservation would pass it fails with
    /// RESOURCE_EXHAUSTED.
    #[arg(long)]
    total_memory: Option<raid_store::session::ByteSize>,
    /// Run the queries on a Ballista cluster (df://HOST:PORT: its scheduler) over the
    /// Parquet files of each table's current version; the catalogs are not served there.
    #[arg(long, value_name = "df://HOST:PORT")]
    cluster: Option<String>,
}

/// Schedule used when `--config` is given without `--schedule`: nightly at 03:00.
const DEFAULT_SCHEDULE: &str = "0 3 * * *";

/// Runs `raidstore serve` until SIGTERM or Ctrl-C.
pub async fn serve_cmd(store: &Store, a: ServeArgs) -> Result<()> {
    let token = a
        .token_file
        .as_deref()
        .map(BearerToken::from_file)
        .transpose()?;
    let rebuilds = match &a.config {
        Some(path) => Some(ScheduledRebuild {
            schedule: Schedule::parse(
                a.schedule.as_deref().unwrap_or(DEFAULT_SCHEDULE),
                &a.timezone,
            )?,
            config: PipelineConfig::load(path)?,
            clock: std::sync::Arc::new(SystemClock),
            events: None,
        }),
        None => None,
    };
    let listener = tokio::net::TcpListener::bind(a.addr)
        .await
        .with_context(|| format!("binding {}", a.addr))?;
    let addr = listener.local_addr().context("reading the bound address")?;
    outln!("serving Flight SQL on grpc://{addr}")?;
    if let Some(url) = &a.cluster {
        raid_service::cluster::check_cluster_url(url)?;
        outln!("queries run on the Ballista cluster {url}")?;
    }
    if let Some(r) = &rebuilds {
        outln!("rebuilding {} on {}", r.config.path.display(), r.schedule)?;
    }
    if token.is_none() && !addr.ip().is_loopback() {
        note!("warning: serving {addr} without --token-file: anyone who can reach it can read the store");
    }
    crate::out::flush().context("writing output")?;
    let opts = ServeOptions {
        token,
        limits: a.limits.limits(),
        total_memory: a.total_memory,
        rebuilds,
        cluster: a.cluster,
    };
    serve(store.clone(), listener, opts, terminated()).await?;
    outln!("stopped")?;
    Ok(())
}
