//! Flags and wiring of `raidstore cluster scheduler` and `raidstore cluster executor`:
//! a Ballista cluster's roles from the same binary (one container image for all).

use crate::outln;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use raid_service::cluster::{run_executor, run_scheduler, ExecutorOptions, SchedulerOptions};
use std::net::SocketAddr;
use std::path::PathBuf;

/// `raidstore cluster ...`.
#[derive(Subcommand)]
pub enum ClusterCommand {
    /// A Ballista scheduler: plans queries (`sql --cluster df://HOST:PORT`) into
    /// stages and hands their tasks to the executors.
    Scheduler(SchedulerArgs),
    /// A Ballista executor: runs the scheduler's tasks and serves their shuffle data.
    Executor(ExecutorArgs),
}

/// `raidstore cluster scheduler`.
#[derive(Args)]
pub struct SchedulerArgs {
    /// Address to listen on (port 0 picks a free one, printed once bound).
    #[arg(long, default_value = "127.0.0.1:50050")]
    bind: SocketAddr,
    /// Host name executors and clients reach the scheduler by.
    #[arg(long, default_value = "localhost")]
    external_host: String,
}

/// `raidstore cluster executor`.
#[derive(Args)]
pub struct ExecutorArgs {
    /// The scheduler: HOST:PORT.
    #[arg(long, default_value = "localhost:50050")]
    scheduler: String,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    bind_host: String,
    /// Host name the scheduler and other executors reach this one by (default: --bind-host).
    #[arg(long)]
    external_host: Option<String>,
    /// Arrow Flight port (shuffle data).
    #[arg(long, default_value_t = 50051)]
    port: u16,
    /// gRPC port (tasks).
    #[arg(long, default_value_t = 50052)]
    grpc_port: u16,
    /// Tasks run at once (default: the cores).
    #[arg(long)]
    concurrent_tasks: Option<usize>,
    /// Folder for shuffle files (default: a temporary folder).
    #[arg(long)]
    work_dir: Option<PathBuf>,
}

/// Runs `raidstore cluster ...` until the process is stopped.
pub async fn cluster(cmd: ClusterCommand) -> Result<()> {
    match cmd {
        ClusterCommand::Scheduler(a) => {
            let opts = SchedulerOptions {
                bind: a.bind,
                external_host: a.external_host,
            };
            run_scheduler(opts, |addr| {
                let _ = outln!("ballista scheduler listening on df://{addr}");
                let _ = crate::out::flush();
            })
            .await?;
        }
        ClusterCommand::Executor(a) => {
            let (host, port) = a
                .scheduler
                .rsplit_once(':')
                .with_context(|| format!("--scheduler `{}`: expected HOST:PORT", a.scheduler))?;
            let port = port.parse().with_context(|| {
                format!("--scheduler `{}`: the port is not a number", a.scheduler)
            })?;
            outln!(
                "ballista executor on {}:{} (flight) / {} (grpc), scheduler {}",
                a.bind_host,
                a.port,
                a.grpc_port,
                a.scheduler
            )?;
            crate::out::flush().context("writing output")?;
            run_executor(ExecutorOptions {
                scheduler_host: host.to_string(),
                scheduler_port: port,
                bind_host: a.bind_host,
                external_host: a.external_host,
                port: a.port,
                grpc_port: a.grpc_port,
                concurrent_tasks: a.concurrent_tasks,
                work_dir: a.work_dir,
            })
            .await?;
        }
    }
    Ok(())
}
