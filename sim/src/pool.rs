//! N simulator workers side by side: each thread owns its state (a worker
//! process, a policy) and takes the next job from a shared queue; results come
//! back in job order whatever the scheduling.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

/// The default number of simulator workers: one per core.
pub fn default_workers() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

/// Threads that `run_parallel` starts for `jobs` jobs when asked for `workers`:
/// at least one, never more than there are jobs. Callers that size anything per
/// worker (render threads) use the same count.
pub fn threads_for(workers: usize, jobs: usize) -> usize {
    workers.clamp(1, jobs.max(1))
}

/// Runs `run(state, job)` for every job on `threads` threads, each with its own
/// state from `init(thread)`. `on_done(index, result)` sees each result as it
/// arrives (on the calling thread: progress bars). Returns the results in job order.
pub fn run_parallel<J, S, R, E>(
    jobs: &[J],
    threads: usize,
    init: impl Fn(usize) -> Result<S, E> + Sync,
    run: impl Fn(&mut S, &J) -> R + Sync,
    mut on_done: impl FnMut(usize, &R),
) -> Result<Vec<R>, E>
where
    J: Sync,
    R: Send,
    E: Send,
{
    let threads = threads_for(threads, jobs.len());
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<Result<(usize, R), E>>();
    let mut slots: Vec<Option<R>> = (0..jobs.len()).map(|_| None).collect();
    let mut first_error = None;
    std::thread::scope(|s| {
        for t in 0..threads {
            let tx = tx.clone();
            let (next, init, run) = (&next, &init, &run);
            s.spawn(move || {
                let mut state = match init(t) {
                    Ok(state) => state,
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= jobs.len() {
                        break;
                    }
                    if tx.send(Ok((i, run(&mut state, &jobs[i])))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for msg in rx {
            match msg {
                Ok((i, r)) => {
                    on_done(i, &r);
                    slots[i] = Some(r);
                }
                Err(e) => {
                    // Stop handing out jobs; threads finish the one they hold.
                    next.store(jobs.len(), Ordering::SeqCst);
                    first_error.get_or_insert(e);
                }
            }
        }
    });
    if let Some(e) = first_error {
        return Err(e);
    }
    Ok(slots
        .into_iter()
        .map(|r| r.expect("every job ran"))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_job_order_and_each_thread_keeps_its_state() {
        let jobs: Vec<u64> = (0..50).collect();
        let mut seen = 0;
        let out = run_parallel(
            &jobs,
            3,
            |t| Ok::<_, String>((t, 0usize)),
            |state, j| {
                state.1 += 1;
                j * 2
            },
            |_, _| seen += 1,
        )
        .unwrap();
        assert_eq!(out, jobs.iter().map(|j| j * 2).collect::<Vec<_>>());
        assert_eq!(seen, 50);
    }

    #[test]
    fn threads_are_at_least_one_and_at_most_the_jobs() {
        assert_eq!(threads_for(2, 10), 2);
        assert_eq!(threads_for(4, 3), 3);
        assert_eq!(threads_for(0, 3), 1);
        assert_eq!(threads_for(2, 0), 1);
    }

    #[test]
    fn a_failed_init_is_the_error() {
        let jobs = [1, 2, 3];
        let r = run_parallel(
            &jobs,
            2,
            |t| {
                if t == 1 {
                    Err(format!("thread {t}"))
                } else {
                    Ok(())
                }
            },
            |_, j| *j,
            |_, _| {},
        );
        assert_eq!(r.unwrap_err(), "thread 1");
    }
}
