//! The in-process scheduler of `raidstore serve`: a cron expression in a time zone,
//! a clock that tests can drive, and a loop that starts a job at each occurrence
//! unless the previous one is still running.

use crate::error::{FieldError, ServiceError};
use chrono::{DateTime, Utc};
use chrono_tz::Tz;
use croner::Cron;
use futures::future::BoxFuture;
use std::future::Future;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

/// When jobs run: a cron expression (5 fields, or 6 with seconds first) read in a
/// time zone, so `0 3 * * *` in `Europe/Berlin` is 03:00 Berlin time all year.
#[derive(Debug, Clone)]
pub struct Schedule {
    cron: Cron,
    tz: Tz,
}

impl Schedule {
    /// Parses `expr` and the IANA zone name `tz`; errors name the flag at fault.
    pub fn parse(expr: &str, tz: &str) -> Result<Schedule, ServiceError> {
        let cron =
            Cron::from_str(expr).map_err(|e| FieldError::new(format!("--schedule `{expr}`"), e))?;
        let tz = Tz::from_str(tz).map_err(|e| {
            FieldError::new(
                format!("--timezone `{tz}`"),
                format!("{e} (an IANA name such as Europe/Berlin)"),
            )
        })?;
        let schedule = Schedule { cron, tz };
        if schedule.next_after(Utc::now()).is_none() {
            return Err(
                FieldError::new(format!("--schedule `{expr}`"), "it never fires again").into(),
            );
        }
        Ok(schedule)
    }

    /// The first occurrence strictly after `t`.
    pub fn next_after(&self, t: DateTime<Utc>) -> Option<DateTime<Utc>> {
        self.cron
            .find_next_occurrence(&t.with_timezone(&self.tz), false)
            .ok()
            .map(|n| n.with_timezone(&Utc))
    }
}

impl Schedule {
    /// The last occurrence at or before `t`.
    fn last_until(&self, t: DateTime<Utc>) -> Option<DateTime<Utc>> {
        self.cron
            .find_previous_occurrence(&t.with_timezone(&self.tz), true)
            .ok()
            .map(|n| n.with_timezone(&Utc))
    }
}

impl std::fmt::Display for Schedule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}` in {}", self.cron.as_str(), self.tz)
    }
}

/// What the scheduler reads the time from and waits on.
pub trait Clock: Send + Sync + 'static {
    /// The current time.
    fn now(&self) -> DateTime<Utc>;
    /// Resolves once [`Clock::now`] has reached `t`.
    fn sleep_until(&self, t: DateTime<Utc>) -> BoxFuture<'static, ()>;
}

/// The system clock. Sleeps are cut into at most a minute each and the time read
/// again, so a clock that is stepped (NTP, a suspended VM) is caught up with.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> DateTime<Utc> {
        Utc::now()
    }
    fn sleep_until(&self, t: DateTime<Utc>) -> BoxFuture<'static, ()> {
        Box::pin(async move {
            loop {
                let left = t - Utc::now();
                let Ok(left) = left.to_std() else { return };
                if left.is_zero() {
                    return;
                }
                tokio::time::sleep(left.min(std::time::Duration::from_secs(60))).await;
            }
        })
    }
}

/// A clock that moves only when told: for tests of anything that waits on time.
#[derive(Debug, Clone)]
pub struct ManualClock {
    now: Arc<watch::Sender<DateTime<Utc>>>,
}

impl ManualClock {
    /// A clock standing at `t`.
    pub fn new(t: DateTime<Utc>) -> ManualClock {
        ManualClock {
            now: Arc::new(watch::Sender::new(t)),
        }
    }
    /// Moves the clock to `t`, waking every sleep that has come due.
    pub fn set(&self, t: DateTime<Utc>) {
        self.now.send_replace(t);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> DateTime<Utc> {
        *self.now.borrow()
    }
    fn sleep_until(&self, t: DateTime<Utc>) -> BoxFuture<'static, ()> {
        let mut rx = self.now.subscribe();
        Box::pin(async move {
            // The sender lives as long as the clock; a dropped clock never wakes.
            let _ = rx.wait_for(|now| *now >= t).await;
        })
    }
}

/// What the scheduler did at an occurrence, for its log and for tests.
#[derive(Debug, Clone, PartialEq)]
pub enum ScheduleEvent {
    /// The job started for the occurrence at `at`.
    Started {
        /// The occurrence.
        at: DateTime<Utc>,
    },
    /// The job of occurrence `at` ended; `error` is its failure, if it failed.
    Finished {
        /// The occurrence.
        at: DateTime<Utc>,
        /// Why it failed (`None`: it succeeded).
        error: Option<String>,
    },
    /// The occurrence at `at` was skipped: the job of occurrence `running` had not ended.
    Skipped {
        /// The occurrence.
        at: DateTime<Utc>,
        /// The occurrence whose job was still running.
        running: DateTime<Utc>,
    },
}

/// Runs `job` at each occurrence of `schedule` on `clock` until `stop` turns true.
/// An occurrence that comes while the previous job runs is skipped and logged, never
/// queued; occurrences the clock jumped over fire once, not once each. Every
/// event goes to `tracing` and, when given, to `events`. Returns the job still
/// running at the stop, if any, for the caller to await. The first occurrence is the
/// first after the clock's time when this is called.
pub fn run_schedule<J, F, E>(
    schedule: Schedule,
    clock: Arc<dyn Clock>,
    job: J,
    events: Option<mpsc::UnboundedSender<ScheduleEvent>>,
    mut stop: watch::Receiver<bool>,
) -> impl Future<Output = Option<JoinHandle<()>>> + Send + 'static
where
    J: Fn(DateTime<Utc>) -> F + Send + Sync + 'static,
    F: Future<Output = Result<(), E>> + Send + 'static,
    E: std::fmt::Display + Send + 'static,
{
    // The schedule counts from its creation, not from the first poll of the future.
    let mut after = clock.now();
    async move {
        let log = move |e: ScheduleEvent| {
            match &e {
                ScheduleEvent::Started { at } => tracing::info!(%at, "scheduled rebuild started"),
                ScheduleEvent::Finished { at, error: None } => {
                    tracing::info!(%at, "scheduled rebuild finished")
                }
                ScheduleEvent::Finished {
                    at,
                    error: Some(err),
                } => tracing::warn!(%at, error = %err, "scheduled rebuild failed"),
                ScheduleEvent::Skipped { at, running } => tracing::warn!(
                    %at, %running, "scheduled rebuild skipped: the previous one is still running"
                ),
            }
            if let Some(tx) = &events {
                let _ = tx.send(e);
            }
        };
        let log = Arc::new(log);
        let busy = Arc::new(AtomicBool::new(false));
        let mut running: Option<(DateTime<Utc>, JoinHandle<()>)> = None;
        loop {
            let Some(next) = schedule.next_after(after) else {
                tracing::warn!(%schedule, "the schedule has no further occurrence");
                break;
            };
            tokio::select! {
                _ = clock.sleep_until(next) => {}
                _ = stop.wait_for(|s| *s) => break,
            }
            if *stop.borrow() {
                break;
            }
            // A clock that jumped past several occurrences fires once, for the last.
            let next = schedule
                .last_until(clock.now())
                .map_or(next, |l| l.max(next));
            match &running {
                Some((at, _)) if busy.load(Ordering::SeqCst) => log(ScheduleEvent::Skipped {
                    at: next,
                    running: *at,
                }),
                _ => {
                    busy.store(true, Ordering::SeqCst);
                    log(ScheduleEvent::Started { at: next });
                    let (log, busy, fut) = (log.clone(), busy.clone(), job(next));
                    let handle = tokio::spawn(async move {
                        // The job in a task of its own, so that a panic in it is
                        // an error of this run, not a schedule stuck as busy.
                        let error = match tokio::spawn(fut).await {
                            Ok(result) => result.err().map(|e| e.to_string()),
                            Err(e) => Some(format!("the job panicked: {e}")),
                        };
                        busy.store(false, Ordering::SeqCst);
                        log(ScheduleEvent::Finished { at: next, error });
                    });
                    running = Some((next, handle));
                }
            }
            after = next;
        }
        running.and_then(|(_, h)| (!h.is_finished()).then_some(h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::{TimeZone, Timelike};
    use tokio::sync::Semaphore;

    /// A schedule on a manual clock standing at `t`, running `job`: the clock, the
    /// events, the stop switch and the scheduler's task.
    #[allow(clippy::type_complexity)]
    fn start<J, F>(
        t: DateTime<Utc>,
        expr: &str,
        tz: &str,
        job: J,
    ) -> (
        ManualClock,
        mpsc::UnboundedReceiver<ScheduleEvent>,
        watch::Sender<bool>,
        JoinHandle<Option<JoinHandle<()>>>,
    )
    where
        J: Fn(DateTime<Utc>) -> F + Send + Sync + 'static,
        F: Future<Output = Result<(), String>> + Send + 'static,
    {
        let clock = ManualClock::new(t);
        let (tx, rx) = mpsc::unbounded_channel();
        let (stop_tx, stop) = watch::channel(false);
        let schedule = Schedule::parse(expr, tz).unwrap();
        let sched = tokio::spawn(run_schedule(
            schedule,
            Arc::new(clock.clone()),
            job,
            Some(tx),
            stop,
        ));
        (clock, rx, stop_tx, sched)
    }

    fn utc(y: i32, mo: u32, d: u32, h: u32, mi: u32) -> DateTime<Utc> {
        Utc.with_ymd_and_hms(y, mo, d, h, mi, 0).unwrap()
    }

    #[test]
    fn occurrences_follow_the_time_zone_across_daylight_saving() {
        let s = Schedule::parse("0 3 * * *", "Europe/Berlin").unwrap();
        // 03:00 Berlin is 02:00 UTC in winter and 01:00 UTC in summer.
        assert_eq!(
            s.next_after(utc(2026, 12, 16, 0, 0)),
            Some(utc(2026, 12, 16, 2, 0))
        );
        assert_eq!(
            s.next_after(utc(2026, 12, 16, 2, 0)),
            Some(utc(2026, 12, 17, 2, 0))
        );
        assert_eq!(
            s.next_after(utc(2026, 7, 1, 0, 0)),
            Some(utc(2026, 7, 1, 1, 0))
        );
    }

    #[test]
    fn bad_flags_are_named() {
        let e = Schedule::parse("0 3 * *", "UTC").unwrap_err().to_string();
        assert!(e.contains("--schedule"), "{e}");
        let e = Schedule::parse("0 3 * * *", "Mars/Olympus")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--timezone") && e.contains("Mars/Olympus"),
            "{e}"
        );
    }

    /// Two occurrences run two jobs; the one in between, while the first job is
    /// held, is skipped and logged; nothing waits on the real clock.
    #[tokio::test]
    async fn an_occurrence_during_a_running_job_is_skipped() {
        let gate = Arc::new(Semaphore::new(0));
        let g = gate.clone();
        let job = move |_at| {
            let g = g.clone();
            async move {
                g.acquire().await.expect("open gate").forget();
                Ok(())
            }
        };
        let (clock, mut rx, stop_tx, sched) =
            start(utc(2026, 12, 16, 0, 0), "0 3 * * *", "Europe/Berlin", job);
        let day1 = utc(2026, 12, 16, 2, 0);
        let day2 = utc(2026, 12, 17, 2, 0);
        let day3 = utc(2026, 12, 18, 2, 0);
        clock.set(day1);
        assert_eq!(rx.recv().await, Some(ScheduleEvent::Started { at: day1 }));
        clock.set(day2);
        assert_eq!(
            rx.recv().await,
            Some(ScheduleEvent::Skipped {
                at: day2,
                running: day1
            })
        );
        gate.add_permits(1);
        assert_eq!(
            rx.recv().await,
            Some(ScheduleEvent::Finished {
                at: day1,
                error: None
            })
        );
        clock.set(day3);
        assert_eq!(rx.recv().await, Some(ScheduleEvent::Started { at: day3 }));
        gate.add_permits(1);
        assert_eq!(
            rx.recv().await,
            Some(ScheduleEvent::Finished {
                at: day3,
                error: None
            })
        );
        stop_tx.send_replace(true);
        assert!(sched.await.unwrap().is_none(), "no job left running");
    }

    #[tokio::test]
    async fn a_failed_job_is_logged_and_the_schedule_goes_on() {
        let job = |at: DateTime<Utc>| async move { Err(format!("boom at {at}")) };
        let (clock, mut rx, stop_tx, sched) =
            start(utc(2026, 12, 16, 0, 0), "*/10 * * * *", "UTC", job);
        for m in [10, 20] {
            let at = utc(2026, 12, 16, 0, m);
            clock.set(at);
            assert_eq!(rx.recv().await, Some(ScheduleEvent::Started { at }));
            let Some(ScheduleEvent::Finished { error: Some(e), .. }) = rx.recv().await else {
                panic!("expected a failure")
            };
            assert!(e.contains("boom"), "{e}");
        }
        stop_tx.send_replace(true);
        sched.await.unwrap();
    }

    #[tokio::test]
    async fn a_clock_that_jumps_over_occurrences_fires_once_for_the_last() {
        let job = |_at: DateTime<Utc>| async { Ok(()) };
        let (clock, mut rx, stop_tx, sched) =
            start(utc(2026, 12, 16, 0, 0), "*/10 * * * *", "UTC", job);
        clock.set(utc(2026, 12, 16, 0, 35)); // past 00:10, 00:20 and 00:30
        let at = utc(2026, 12, 16, 0, 30);
        assert_eq!(rx.recv().await, Some(ScheduleEvent::Started { at }));
        assert_eq!(
            rx.recv().await,
            Some(ScheduleEvent::Finished { at, error: None })
        );
        clock.set(utc(2026, 12, 16, 0, 40));
        let at = utc(2026, 12, 16, 0, 40);
        assert_eq!(rx.recv().await, Some(ScheduleEvent::Started { at }));
        stop_tx.send_replace(true);
        sched.await.unwrap();
    }

    #[tokio::test]
    async fn a_panicking_job_is_a_failed_run_and_the_next_one_starts() {
        let job = |at: DateTime<Utc>| async move {
            assert!(at.minute() != 10, "a bug in the job");
            Ok(())
        };
        let (clock, mut rx, stop_tx, sched) =
            start(utc(2026, 12, 16, 0, 0), "*/10 * * * *", "UTC", job);
        let first = utc(2026, 12, 16, 0, 10);
        clock.set(first);
        assert_eq!(rx.recv().await, Some(ScheduleEvent::Started { at: first }));
        let Some(ScheduleEvent::Finished { error: Some(e), .. }) = rx.recv().await else {
            panic!("the panic should end the run as failed")
        };
        assert!(e.contains("panicked"), "{e}");
        let second = utc(2026, 12, 16, 0, 20);
        clock.set(second);
        assert_eq!(rx.recv().await, Some(ScheduleEvent::Started { at: second }));
        assert_eq!(
            rx.recv().await,
            Some(ScheduleEvent::Finished {
                at: second,
                error: None
            })
        );
        stop_tx.send_replace(true);
        sched.await.unwrap();
    }
}
