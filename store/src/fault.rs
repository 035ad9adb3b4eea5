//! Fault points for crash and race tests: a process can be made to abort, or to
//! pause, at a named point of a job, so tests can kill a writer between two commits
//! or hold two writers at the same point of their plan.
//!
//! `RAIDSTORE_FAULT=<point>` aborts at `point`; `RAIDSTORE_FAULT_PAUSE=<point>:<ms>`
//! sleeps there for `ms` milliseconds. Neither is set in normal use.
//! `RAIDSTORE_FAULT_ABORT_AFTER_COMMITS=<n>` aborts a writer right after its n-th commit.
//!
//! The hooks are compiled only with the `fault-injection` feature, which the test
//! builds turn on (a dev-dependency of the binary); in every other build each hook
//! is an empty function and the variables are ignored.

/// Environment variable naming the point to abort at.
pub const ABORT_ENV: &str = "RAIDSTORE_FAULT";
/// Environment variable naming a point to pause at, as `<point>:<milliseconds>`.
pub const PAUSE_ENV: &str = "RAIDSTORE_FAULT_PAUSE";

/// Ingest: after a source's steps commit, before its episodes commit.
pub const INGEST_BETWEEN_COMMITS: &str = "ingest.between_commits";
/// Ingest: after the already-ingested check, before a source's first commit.
pub const INGEST_BEFORE_COMMIT: &str = "ingest.before_commit";
/// Features: after the plan of what to encode, before the first commit.
pub const FEATURES_BEFORE_COMMIT: &str = "features.before_commit";
/// Statistics: after the plan of which episodes need statistics, before the commit.
pub const STATS_BEFORE_COMMIT: &str = "stats.before_commit";
/// Bank build: after the payload is written, before the manifest (the commit point).
pub const BANK_AFTER_PAYLOAD: &str = "bank.after_payload";
/// Bank build: after the manifest is written, before the `latest` tag moves.
pub const BANK_AFTER_MANIFEST: &str = "bank.after_manifest";
/// GRPO checkpoint: after a generation's files are written, before the manifest
/// that makes it current (the commit point).
pub const GRPO_BEFORE_MANIFEST: &str = "grpo.before_manifest";

/// Aborts the process if `RAIDSTORE_FAULT` names `point`.
#[cfg(feature = "fault-injection")]
pub fn abort_at(point: &str) {
    if std::env::var(ABORT_ENV).is_ok_and(|v| v == point) {
        eprintln!("{ABORT_ENV}={point}: aborting");
        std::process::abort();
    }
}

/// Sleeps if `RAIDSTORE_FAULT_PAUSE` names `point` (blocking the calling thread).
#[cfg(feature = "fault-injection")]
pub fn pause_at(point: &str) {
    let Ok(v) = std::env::var(PAUSE_ENV) else {
        return;
    };
    let Some((at, ms)) = v.rsplit_once(':') else {
        return;
    };
    if at == point {
        if let Ok(ms) = ms.parse::<u64>() {
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
    }
}

/// Environment variable of the commit-count hook: abort right after this many commits.
pub const ABORT_AFTER_COMMITS_ENV: &str = "RAIDSTORE_FAULT_ABORT_AFTER_COMMITS";

/// Aborts the process if `RAIDSTORE_FAULT_ABORT_AFTER_COMMITS` is `commits`; a writer
/// calls it right after each commit with the number it has made so far.
#[cfg(feature = "fault-injection")]
pub fn abort_after_commits(commits: u64) {
    let limit = std::env::var(ABORT_AFTER_COMMITS_ENV)
        .ok()
        .and_then(|v| v.parse::<u64>().ok());
    if limit == Some(commits) {
        eprintln!("{ABORT_AFTER_COMMITS_ENV}: aborting after commit {commits}");
        std::process::abort();
    }
}

/// Without `fault-injection`: does nothing.
#[cfg(not(feature = "fault-injection"))]
#[inline(always)]
pub fn abort_at(_point: &str) {}

/// Without `fault-injection`: does nothing.
#[cfg(not(feature = "fault-injection"))]
#[inline(always)]
pub fn pause_at(_point: &str) {}

/// Without `fault-injection`: does nothing.
#[cfg(not(feature = "fault-injection"))]
#[inline(always)]
pub fn abort_after_commits(_commits: u64) {}
