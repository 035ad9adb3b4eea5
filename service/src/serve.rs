//! `raidstore serve`: the Flight SQL endpoint, the in-process rebuild scheduler,
//! and their shutdown together.

use crate::auth::BearerToken;
use crate::config::LoadedConfig;
use crate::error::{ServeStep, ServiceError};
use crate::flight::SqlEndpoint;
use crate::health::{rfc3339, Health, RebuildOutcome};
use crate::rebuild::{rebuild, summary, RebuildOptions};
use crate::schedule::{run_schedule, Clock, Schedule, ScheduleEvent};
use arrow_flight::flight_service_server::FlightServiceServer;
use chrono::{DateTime, Utc};
use raid_store::session::{ByteSize, QueryLimits, SharedMemory};
use raid_store::Store;
use std::future::Future;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::TcpIncoming;

/// Largest message the endpoint sends or accepts (a batch of frames can be large).
const MAX_MESSAGE_BYTES: usize = 256 << 20;

/// The scheduled rebuilds of a served store.
pub struct ScheduledRebuild {
    /// When they run.
    pub schedule: Schedule,
    /// The pipeline they run.
    pub config: LoadedConfig,
    /// The clock the schedule reads (the system's outside tests).
    pub clock: Arc<dyn Clock>,
    /// Also send every scheduler event here (tests wait on them).
    pub events: Option<mpsc::UnboundedSender<ScheduleEvent>>,
}

/// How `serve` runs.
pub struct ServeOptions {
    /// Refuse calls without this bearer token (`None`: no authentication).
    pub token: Option<BearerToken>,
    /// Bounds on each query.
    pub limits: QueryLimits,
    /// Memory all running queries may hold together (`None`: only each query's own
    /// bound applies).
    pub total_memory: Option<ByteSize>,
    /// Scheduled rebuilds, if any.
    pub rebuilds: Option<ScheduledRebuild>,
    /// A Ballista scheduler (df://HOST:PORT) that runs the queries (`None`: in process).
    pub cluster: Option<String>,
}

/// Serves `store` on `listener` until `shutdown` resolves. Then the scheduler stops,
/// a running rebuild is abandoned within 100 ms (its commits so
/// far are whole; its lease is released) and awaited, and only then does the
/// endpoint stop, after the calls in flight have been answered.
///
/// The schedule starts when `serve` is called, not when its future is first polled
/// (a caller that spawns it and then moves the clock sees every occurrence after
/// the call), so the scheduler is started here and the endpoint in the future.
/// Call it within a Tokio runtime.
pub fn serve(
    store: Store,
    listener: TcpListener,
    opts: ServeOptions,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> impl Future<Output = Result<(), ServiceError>> + Send + 'static {
    let health = Arc::new(Health::new(
        opts.rebuilds.as_ref().map(|r| r.schedule.to_string()),
    ));
    let (stop_tx, stop_rx) = watch::channel(false);
    let cancel = Arc::new(AtomicBool::new(false));
    let scheduler = opts.rebuilds.map(|r| {
        let job = rebuild_job(
            store.clone(),
            Arc::new(r.config),
            health.clone(),
            cancel.clone(),
        );
        let (tx, rx) = mpsc::unbounded_channel();
        tokio::spawn(follow_events(rx, health.clone(), r.events));
        tokio::spawn(run_schedule(r.schedule, r.clock, job, Some(tx), stop_rx))
    });
    let stopping = async move {
        shutdown.await;
        tracing::info!("shutting down: stopping the scheduler");
        // A rebuild that is running is abandoned, every commit of it whole.
        cancel.store(true, std::sync::atomic::Ordering::SeqCst);
        stop_tx.send_replace(true);
        if let Some(s) = scheduler {
            if let Ok(Some(running)) = s.await {
                tracing::info!("waiting for the running rebuild to stop");
                let _ = running.await;
            }
        }
        tracing::info!("no rebuild running; the endpoint stops after the calls in flight");
    };
    let endpoint = SqlEndpoint::new(store, opts.limits, health, opts.cluster)
        .with_shared_memory(opts.total_memory.map(SharedMemory::new));
    let token = opts.token;
    serve_endpoint(endpoint, token, listener, stopping)
}

/// Serves `endpoint` on `listener` (calls checked against `token`) until `stopping`
/// has resolved and the calls in flight are answered.
async fn serve_endpoint(
    endpoint: SqlEndpoint,
    token: Option<BearerToken>,
    listener: TcpListener,
    stopping: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServiceError> {
    let server = FlightServiceServer::new(endpoint)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let service = InterceptedService::new(server, move |req: tonic::Request<()>| {
        if let Some(t) = &token {
            t.check(&req)?;
        }
        Ok(req)
    });
    // A listener of our own gets none of the builder's socket options: without
    // TCP_NODELAY, Nagle's algorithm and the client's delayed ACK held each small
    // Flight response back ~40 ms (an ADBC `SELECT 1` took 50 ms).
    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    tonic::transport::Server::builder()
        .add_service(service)
        .serve_with_incoming_shutdown(incoming, stopping)
        .await
        .map_err(|e| ServiceError::serve(ServeStep::Serving, e))
}

/// The scheduler's job: one rebuild, its outcome recorded for `healthz`.
fn rebuild_job(
    store: Store,
    config: Arc<LoadedConfig>,
    health: Arc<Health>,
    cancel: Arc<AtomicBool>,
) -> impl Fn(DateTime<Utc>) -> futures::future::BoxFuture<'static, Result<(), ServiceError>>
       + Send
       + Sync
       + 'static {
    move |at| {
        let (store, config, health, cancel) = (
            store.clone(),
            config.clone(),
            health.clone(),
            cancel.clone(),
        );
        Box::pin(async move {
            health.started();
            let opts = RebuildOptions {
                cancel: Some(cancel),
                ..Default::default()
            };
            let result = rebuild(&store, &config, &opts).await;
            let outcome = RebuildOutcome {
                scheduled_for: rfc3339(at),
                finished_at: rfc3339(Utc::now()),
                ok: result.is_ok(),
                rebuild_id: result.as_ref().ok().map(|r| r.id.clone()),
                message: match &result {
                    Ok(r) => summary(r),
                    Err(e) => e.to_string(),
                },
            };
            health.finished(outcome);
            result.map(|_| ())
        })
    }
}

/// Counts skipped occurrences into `health` (the scheduler logs them itself) and
/// passes every event on to `forward`.
async fn follow_events(
    mut rx: mpsc::UnboundedReceiver<ScheduleEvent>,
    health: Arc<Health>,
    forward: Option<mpsc::UnboundedSender<ScheduleEvent>>,
) {
    while let Some(e) = rx.recv().await {
        if matches!(e, ScheduleEvent::Skipped { .. }) {
            health.skipped();
        }
        if let Some(f) = &forward {
            let _ = f.send(e);
        }
    }
}

/// Resolves at SIGTERM or SIGINT (Ctrl-C).
pub async fn terminated() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = term.recv() => {}
                    _ = ctrl_c => {}
                }
            }
            Err(_) => {
                let _ = ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lease::{head, Lease};
    use crate::rebuild::REBUILD_LEASE;
    use crate::schedule::ManualClock;
    use chrono::TimeZone;
    use raid_ingest::synth::{write_dataset, SynthOptions};

    fn utc(d: u32, h: u32) -> DateTime<Utc> {
        Utc.with_ymd_and_hms(2026, 12, d, h, 0, 0).unwrap()
    }

    async fn next(rx: &mut mpsc::UnboundedReceiver<ScheduleEvent>) -> ScheduleEvent {
        tokio::time::timeout(std::time::Duration::from_secs(300), rx.recv())
            .await
            .expect("a scheduler event within 5 min")
            .expect("the scheduler is running")
    }

    fn finished_ok(e: &ScheduleEvent, at: DateTime<Utc>) -> bool {
        *e == ScheduleEvent::Finished { at, error: None }
    }

    /// Real rebuilds on an injected clock: two occurrences run two rebuilds; one
    /// that comes while a rebuild waits on the lease (held here, so the rebuild is
    /// still running when the clock moves on) is skipped; a shutdown during a
    /// rebuild (here, while it waits on the lease) abandons it with nothing
    /// written and the lease released.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn scheduled_rebuilds_run_skip_and_stop_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("store").display().to_string()).unwrap();
        let incoming = dir.path().join("incoming");
        let synth = SynthOptions {
            out: incoming.clone(),
            tasks: 2,
            demos: 2,
            min_steps: 6,
            max_steps: 8,
            image_size: 16,
            seed: 3,
            ..Default::default()
        };
        write_dataset(&synth).unwrap();
        let config = dir.path().join("pipeline.toml");
        let toml = format!(
            "[[source]]\nformat = \"libero\"\npaths = [\"{}/*.hdf5\"]\n\n\
             [[encoder]]\nencoder = \"builtin\"\n\n\
             [[bank]]\nname = \"b\"\ndataset = \"synthetic_libero\"\nval_fraction = 0.5\n\n\
             [lease]\nwait_seconds = 600\n",
            incoming.display()
        );
        std::fs::write(&config, toml).unwrap();
        let clock = ManualClock::new(utc(16, 0));
        let (events, mut rx) = mpsc::unbounded_channel();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let opts = ServeOptions {
            token: None,
            limits: QueryLimits::default(),
            total_memory: None,
            rebuilds: Some(ScheduledRebuild {
                schedule: Schedule::parse("0 3 * * *", "Europe/Berlin").unwrap(),
                config: crate::PipelineConfig::load(&config).unwrap(),
                clock: Arc::new(clock.clone()),
                events: Some(events),
            }),
            cluster: None,
        };
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let server = tokio::spawn(serve(store.clone(), listener, opts, async {
            let _ = stopped.await;
        }));
        let ttl = chrono::Duration::hours(1);
        let records = || async { store.rebuild_records().await.unwrap().len() };

        // 03:00 Berlin on the 16th is 02:00 UTC. The rebuild waits on the held lease.
        let held = Lease::acquire(&store, REBUILD_LEASE, "test", ttl, Utc::now())
            .await
            .unwrap();
        clock.set(utc(16, 2));
        assert_eq!(
            next(&mut rx).await,
            ScheduleEvent::Started { at: utc(16, 2) }
        );
        clock.set(utc(17, 2));
        assert_eq!(
            next(&mut rx).await,
            ScheduleEvent::Skipped {
                at: utc(17, 2),
                running: utc(16, 2)
            }
        );
        held.release(Utc::now()).await.unwrap();
        assert!(finished_ok(&next(&mut rx).await, utc(16, 2)));
        assert_eq!(records().await, 1);
        let episodes = store.table_info().await.unwrap();

        clock.set(utc(18, 2));
        assert_eq!(
            next(&mut rx).await,
            ScheduleEvent::Started { at: utc(18, 2) }
        );
        assert!(finished_ok(&next(&mut rx).await, utc(18, 2)));
        assert_eq!(records().await, 2, "a second rebuild (with nothing new)");

        // Shut down while a rebuild runs (waiting on the lease again).
        let held = Lease::acquire(&store, REBUILD_LEASE, "test", ttl, Utc::now())
            .await
            .unwrap();
        clock.set(utc(19, 2));
        assert_eq!(
            next(&mut rx).await,
            ScheduleEvent::Started { at: utc(19, 2) }
        );
        stop.send(()).unwrap();
        held.release(Utc::now()).await.unwrap();
        let ScheduleEvent::Finished { error: Some(e), .. } = next(&mut rx).await else {
            panic!("the rebuild during shutdown should stop early")
        };
        assert!(e.contains("cancelled"), "{e}");
        server.await.unwrap().unwrap();
        assert_eq!(records().await, 2, "the cancelled rebuild wrote no report");
        assert_eq!(
            store.table_info().await.unwrap(),
            episodes,
            "nor any commit"
        );
        let lease = head(&store, REBUILD_LEASE).await.unwrap().unwrap();
        assert!(lease.released, "the cancelled rebuild released its lease");
    }
}
