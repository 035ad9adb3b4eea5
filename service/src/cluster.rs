//! Distributed SQL on an Apache DataFusion Ballista cluster: the scheduler and
//! executor processes (`raidstore cluster scheduler|executor`, one binary for every
//! role), and a session whose queries the cluster runs (`sql --cluster`,
//! `serve --cluster`).
//!
//! Ballista ships plans to executors with DataFusion's codec, which knows Parquet
//! listings but not deltalake's scan, so the cluster session serves each table as a
//! listing of exactly the Parquet files of the Delta version it pins
//! ([`Store::register_listings`], which refuses tables whose files are not their
//! rows as they are). Scheduler and executors reach an `s3://` store with the AWS
//! environment variables every raidstore process reads.

use crate::error::{FieldError, ServeStep, ServiceError};
use ballista::prelude::SessionContextExt;
use ballista_core::object_store::{
    runtime_env_with_s3_support, session_config_with_s3_support, session_state_with_s3_support,
};
use ballista_core::registry::BallistaFunctionRegistry;
use ballista_executor::executor_process::{start_executor_process, ExecutorProcessConfig};
use ballista_scheduler::cluster::BallistaCluster;
use ballista_scheduler::config::SchedulerConfig;
use ballista_scheduler::scheduler_process::{create_scheduler, start_grpc_service_with_listener};
use datafusion_proto::protobuf::{LogicalPlanNode, PhysicalPlanNode};
use raid_store::datafusion::execution::session_state::SessionStateBuilder;
use raid_store::datafusion::prelude::SessionContext;
use raid_store::session::{session_config, QueryLimits};
use raid_store::{SessionOptions, Store};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

/// The URL scheme of a Ballista scheduler (`df://HOST:PORT`).
pub const CLUSTER_SCHEME: &str = "df";

/// Where a scheduler listens and how executors and clients reach it.
#[derive(Debug, Clone)]
pub struct SchedulerOptions {
    /// Address to bind (port 0: any free port, printed once bound).
    pub bind: SocketAddr,
    /// Host name the scheduler tells others to use for it.
    pub external_host: String,
}

/// An executor: the scheduler it serves and the ports it serves on.
#[derive(Debug, Clone)]
pub struct ExecutorOptions {
    /// The scheduler's host.
    pub scheduler_host: String,
    /// The scheduler's port.
    pub scheduler_port: u16,
    /// Address to bind.
    pub bind_host: String,
    /// Host name the executor tells the scheduler to use for it (default: `bind_host`).
    pub external_host: Option<String>,
    /// Arrow Flight port (shuffle data).
    pub port: u16,
    /// gRPC port (tasks).
    pub grpc_port: u16,
    /// Tasks run at once (default: the cores).
    pub concurrent_tasks: Option<usize>,
    /// Folder for shuffle files (default: a temporary folder).
    pub work_dir: Option<PathBuf>,
}

/// Runs a Ballista scheduler until the process ends; `bound` is called with the
/// address it listens on once it does.
pub async fn run_scheduler(
    opts: SchedulerOptions,
    bound: impl FnOnce(SocketAddr),
) -> Result<(), ServiceError> {
    let cluster_err =
        |e: ballista_core::error::BallistaError| ServiceError::serve(ServeStep::Serving, e);
    // Bound first: the scheduler tells executors its port, so port 0 must be resolved.
    let listener = tokio::net::TcpListener::bind(opts.bind)
        .await
        .map_err(|e| ServiceError::serve(ServeStep::Bind(opts.bind.to_string()), e))?;
    let addr = listener
        .local_addr()
        .map_err(|e| ServiceError::serve(ServeStep::Serving, e))?;
    let config = SchedulerConfig {
        bind_host: addr.ip().to_string(),
        bind_port: addr.port(),
        external_host: opts.external_host,
        ..Default::default()
    }
    .with_override_config_producer(Arc::new(session_config_with_s3_support))
    .with_override_session_builder(Arc::new(session_state_with_s3_support));
    config.validate().map_err(cluster_err)?;
    let cluster = BallistaCluster::new_from_config(&config)
        .await
        .map_err(cluster_err)?;
    let scheduler =
        create_scheduler::<LogicalPlanNode, PhysicalPlanNode>(cluster, Arc::new(config))
            .await
            .map_err(cluster_err)?;
    bound(addr);
    start_grpc_service_with_listener(listener, scheduler)
        .await
        .map_err(cluster_err)
}

/// Runs a Ballista executor until it is told to stop (SIGINT or SIGTERM).
pub async fn run_executor(opts: ExecutorOptions) -> Result<(), ServiceError> {
    let defaults = ExecutorProcessConfig::default();
    let config = ExecutorProcessConfig {
        bind_host: opts.bind_host.clone(),
        external_host: Some(opts.external_host.unwrap_or(opts.bind_host)),
        port: opts.port,
        grpc_port: opts.grpc_port,
        scheduler_host: opts.scheduler_host,
        scheduler_port: opts.scheduler_port,
        vcores: opts.concurrent_tasks.unwrap_or(defaults.vcores),
        work_dir: opts.work_dir.map(|d| d.display().to_string()),
        print_thread_info: false,
        override_config_producer: Some(Arc::new(session_config_with_s3_support)),
        override_runtime_producer: Some(Arc::new(runtime_env_with_s3_support)),
        override_function_registry: Some(Arc::new(every_function())),
        ..defaults
    };
    start_executor_process(Arc::new(config))
        .await
        .map_err(|e| ServiceError::serve(ServeStep::Serving, e))
}

/// Every function a raidstore session plans with. Ballista's default executor
/// registry lacks DataFusion's nested functions (`action[1]` is `array_element`),
/// and an executor that cannot decode a task rejects it.
fn every_function() -> BallistaFunctionRegistry {
    BallistaFunctionRegistry::from(&SessionStateBuilder::new().with_default_features().build())
}

/// Checks that `url` names a Ballista scheduler: `df://HOST:PORT`.
pub fn check_cluster_url(url: &str) -> Result<(), ServiceError> {
    let bad = |why: &str| {
        ServiceError::from(FieldError::new(
            format!("--cluster `{url}`"),
            format!("{why} (expected df://HOST:PORT)"),
        ))
    };
    let parsed = url::Url::parse(url).map_err(|e| bad(&e.to_string()))?;
    if parsed.scheme() != CLUSTER_SCHEME {
        return Err(bad(&format!("scheme `{}`", parsed.scheme())));
    }
    if parsed.host_str().is_none_or(str::is_empty) {
        return Err(bad("no host"));
    }
    if parsed.port().is_none() {
        return Err(bad("no port"));
    }
    Ok(())
}

/// A session whose queries the Ballista scheduler at `url` runs, over the store's
/// tables at their current versions (returned) as Parquet listings, with the views
/// of [`Store::session`]; never the catalogs, whatever `opts.catalog` says.
pub async fn cluster_session(
    store: &Store,
    url: &str,
    opts: SessionOptions,
    limits: QueryLimits,
) -> Result<(SessionContext, BTreeMap<String, Option<u64>>), ServiceError> {
    check_cluster_url(url)?;
    let state = SessionStateBuilder::new()
        .with_config(session_config(&opts, limits))
        .with_default_features()
        .build();
    let ctx = SessionContext::remote_with_state(url, state)
        .await
        .map_err(|e| ServiceError::serve(ServeStep::Cluster(url.to_string()), e))?;
    let versions = store.register_listings(&ctx, &opts).await?;
    Ok((ctx, versions))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cluster_url_is_df_host_port() {
        assert!(check_cluster_url("df://localhost:50050").is_ok());
        assert!(check_cluster_url("df://10.0.0.3:1").is_ok());
        for bad in [
            "http://localhost:50050",
            "df://localhost",
            "localhost:50050",
            "df://:5",
        ] {
            assert!(check_cluster_url(bad).is_err(), "{bad}");
        }
    }
}
