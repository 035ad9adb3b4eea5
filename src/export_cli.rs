//! Flags and wiring of `raidstore export ...`.

use crate::outln;
use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use raid_interop::{export_lerobot, ExportOptions, Selection, Split, VideoCodec};
use raid_store::Store;
use std::path::PathBuf;

/// `raidstore export`.
#[derive(Subcommand)]
pub enum ExportCommand {
    /// Write a LeRobot v3.0 dataset (what lerobot's `LeRobotDataset(repo_id, root=OUT)`
    /// loads) from a dataset's episodes or a pinned bank snapshot's split.
    Lerobot(LerobotArgs),
}

/// `raidstore export lerobot`.
#[derive(Args)]
pub struct LerobotArgs {
    /// Dataset whose episodes are exported (in demo order).
    #[arg(long, conflicts_with = "bank")]
    dataset: Option<String>,
    /// SQL condition over `episodes` narrowing --dataset, e.g. "task_index < 5".
    #[arg(long, requires = "dataset")]
    episodes: Option<String>,
    /// A bank snapshot (NAME, NAME@TAG or NAME@ID-PREFIX) whose episodes are exported;
    /// info.json records its id and split.
    #[arg(long)]
    bank: Option<String>,
    /// Which of the bank's splits: train (the episodes it serves), val or all.
    #[arg(long, requires = "bank", default_value = "train")]
    split: Split,
    /// The dataset folder to create (must not exist, or be empty).
    #[arg(long)]
    out: PathBuf,
    /// Frames as av1 (libsvtav1, lerobot's default) or h264 (libx264) video, or
    /// none (PNG images in the data files).
    #[arg(long, default_value = "av1")]
    video: VideoCodec,
    /// Video quality: the encoder's constant rate factor, lower keeps more: av1 takes
    /// 1-63, h264 0-51 (0 lossless). 20 keeps every frame of the LIBERO fixture above
    /// 35 dB PSNR; lerobot's own 30 takes 0.7x the bytes, 32-34 dB on the worst frame.
    #[arg(long, default_value_t = raid_interop::DEFAULT_CRF, value_parser = clap::value_parser!(u8).range(0..=63))]
    crf: u8,
    /// Also write the feature columns (`feat_<encoder>_<camera>`).
    #[arg(long)]
    with_features: bool,
    /// `info.json`'s robot_type (default: null).
    #[arg(long)]
    robot_type: Option<String>,
}

/// Runs `raidstore export ...`.
pub async fn export(store: &Store, cmd: ExportCommand) -> Result<()> {
    match cmd {
        ExportCommand::Lerobot(a) => lerobot(store, a).await,
    }
}

/// `export lerobot`.
async fn lerobot(store: &Store, a: LerobotArgs) -> Result<()> {
    let selection = match (a.dataset, a.bank) {
        (Some(dataset), None) => Selection::Dataset {
            dataset,
            episodes: a.episodes,
        },
        (None, Some(reference)) => Selection::Bank {
            reference,
            split: a.split,
        },
        _ => bail!("name the episodes: --dataset D [--episodes SQL] or --bank REF [--split S]"),
    };
    let opts = ExportOptions {
        video: a.video,
        with_features: a.with_features,
        robot_type: a.robot_type,
        crf: a.crf,
        ..ExportOptions::new(a.out)
    };
    let report = export_lerobot(store, selection, &opts).await?;
    outln!("{}", report.summary())?;
    Ok(())
}
