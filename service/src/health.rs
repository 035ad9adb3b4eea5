//! What `healthz` reports: that the endpoint is up, whether a rebuild is running,
//! and how the last scheduled rebuild ended.

use chrono::{DateTime, SecondsFormat, Utc};
use serde::Serialize;
use std::sync::Mutex;

/// How one scheduled rebuild ended.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RebuildOutcome {
    /// The occurrence it ran for (RFC 3339).
    pub scheduled_for: String,
    /// When it ended (RFC 3339).
    pub finished_at: String,
    /// Whether it succeeded.
    pub ok: bool,
    /// Its report's id, when it succeeded.
    pub rebuild_id: Option<String>,
    /// Its one-line summary, or why it failed.
    pub message: String,
}

/// The endpoint's state as `healthz` returns it (JSON).
#[derive(Debug, Clone, Serialize, Default)]
pub struct HealthReport {
    /// Always `"serving"` while the endpoint answers.
    pub status: &'static str,
    /// When the endpoint started (RFC 3339).
    pub started_at: String,
    /// The rebuild schedule, if any.
    pub schedule: Option<String>,
    /// Whether a scheduled rebuild is running now.
    pub rebuild_running: bool,
    /// How the last scheduled rebuild of this process ended.
    pub last_rebuild: Option<RebuildOutcome>,
    /// Occurrences skipped because a rebuild was still running.
    pub skipped: u64,
}

/// Shared, updated by the scheduler, read by `healthz`.
#[derive(Debug)]
pub struct Health(Mutex<HealthReport>);

impl Health {
    /// A fresh endpoint's health, with its schedule.
    pub fn new(schedule: Option<String>) -> Health {
        Health(Mutex::new(HealthReport {
            status: "serving",
            started_at: rfc3339(Utc::now()),
            schedule,
            ..Default::default()
        }))
    }
    /// Notes that a scheduled rebuild started.
    pub fn started(&self) {
        self.lock().rebuild_running = true;
    }
    /// Notes a skipped occurrence.
    pub fn skipped(&self) {
        self.lock().skipped += 1;
    }
    /// Notes how a rebuild ended.
    pub fn finished(&self, outcome: RebuildOutcome) {
        let mut h = self.lock();
        h.rebuild_running = false;
        h.last_rebuild = Some(outcome);
    }
    /// The report now.
    pub fn report(&self) -> HealthReport {
        self.lock().clone()
    }
    fn lock(&self) -> std::sync::MutexGuard<'_, HealthReport> {
        // The report is plain data: a panic elsewhere leaves it usable.
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// `t` as RFC 3339 with milliseconds, `Z` for UTC.
pub fn rfc3339(t: DateTime<Utc>) -> String {
    t.to_rfc3339_opts(SecondsFormat::Millis, true)
}
