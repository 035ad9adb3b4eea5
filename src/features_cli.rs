//! Flags and wiring of `raidstore features`, `raidstore stats` and `raidstore encoders`.

use crate::shard_cli::ShardArgs;
use crate::{note, out, outln};
use anyhow::{Context, Result};
use clap::Args;
use raid_features::registry::{self, list, load_encoder};
use raid_features::{featurise, Device, FeatureOptions};
use raid_stats::{dataset_stats, fill_missing};
use raid_store::session::DEFAULT_CAMERA;
use raid_store::Store;

/// `raidstore features`.
#[derive(Args)]
pub struct FeaturesArgs {
    /// `builtin` (default), an encoder spec file (.json/.toml), or a registered name or id.
    #[arg(long, default_value = "builtin")]
    encoder: String,
    /// Name to register an encoder spec under (default: the spec's `name`, else its file stem).
    #[arg(long)]
    name: Option<String>,
    /// Camera whose frames are encoded: agentview or eye_in_hand.
    #[arg(long, default_value = DEFAULT_CAMERA)]
    camera: String,
    /// Frames per inference batch.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Frames per Delta commit: a crash loses at most this many.
    #[arg(long, default_value_t = 4096)]
    commit_every: usize,
    /// Encode at most this many new frames, then stop (a later run continues).
    #[arg(long)]
    limit: Option<usize>,
    /// Where inference runs: cpu or cuda (needs onnxruntime-gpu).
    #[arg(long, default_value = "cpu")]
    device: Device,
    #[command(flatten)]
    shard: ShardArgs,
}

/// `raidstore stats`.
#[derive(Args)]
pub struct StatsArgs {
    /// Dataset whose episodes are merged (default: every dataset).
    #[arg(long)]
    dataset: Option<String>,
    /// SQL condition over `episodes` selecting the episodes, e.g. "task_index < 5".
    #[arg(long)]
    episodes: Option<String>,
    /// Print JSON instead of tables.
    #[arg(long)]
    json: bool,
}

/// Runs `raidstore features`.
pub async fn features(store: &Store, a: FeaturesArgs) -> Result<()> {
    let (encoder, spec) = load_encoder(store, &a.encoder, a.name.as_deref(), &a.camera, a.device)
        .await
        .with_context(|| format!("loading encoder `{}`", a.encoder))?;
    let opts = FeatureOptions {
        batch: a.batch,
        commit_every: a.commit_every,
        limit: a.limit,
        progress: true,
        shard: a.shard.resolve()?,
    };
    let report = featurise(store, encoder, spec.as_ref(), &opts).await?;
    if !opts.shard.is_whole() {
        out!("shard {}: ", opts.shard)?;
    }
    outln!("{}", report.summary())?;
    Ok(())
}

/// Runs `raidstore stats`: fills statistics of episodes that lack them, then
/// prints the merged statistics of the selection.
pub async fn stats(store: &Store, a: StatsArgs) -> Result<()> {
    let added = fill_missing(store).await?;
    if added > 0 {
        note!("computed statistics of {added} episode(s)");
    }
    let report = dataset_stats(store, a.dataset.as_deref(), a.episodes.as_deref()).await?;
    let text = if a.json {
        format!("{}\n", serde_json::to_string_pretty(&report)?)
    } else {
        report.to_string()
    };
    out!("{text}")?;
    Ok(())
}

/// Runs `raidstore encoders`: the registered encoders.
pub async fn encoders(store: &Store) -> Result<()> {
    outln!(
        "{:<22} {:<12} {:<6} {:>5} {:<12}",
        "id",
        "name",
        "kind",
        "dim",
        "camera"
    )?;
    for e in list(store).await? {
        let i = e.info;
        outln!(
            "{:<22} {:<12} {:<6} {:>5} {:<12}",
            i.id,
            i.name,
            i.kind,
            i.dim,
            i.camera
        )?;
    }
    Ok(())
}

/// The encoder id `transitions` should carry features of: the one named, else the
/// only registered encoder for the camera, else none.
pub async fn session_encoder(
    store: &Store,
    arg: Option<&str>,
    camera: &str,
) -> Result<Option<String>> {
    Ok(registry::session_encoder(store, arg, camera).await?)
}
