//! The one worker pool of the batch jobs (demonstration attempts, monitored rollouts,
//! evaluation episodes): jobs taken in turn from a shared counter by scoped threads, each
//! thread with its own state (a policy, say), results back in job order so that nothing
//! a report says depends on the thread count.

use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Result, anyhow};

/// Runs `job(&mut state, i)` for every `i` in `0..count` on up to `threads` threads, each
/// thread's `state` made once by `init`; returns the results in the order of `i`. The
/// first error (of `init` or a job) stops its thread and is returned; `what` names the
/// jobs in the error of a thread that panicked.
pub fn map_in_order<S, T, I, J>(count: usize, threads: usize, what: &str, init: I, job: J) -> Result<Vec<T>>
where
    T: Send,
    I: Fn() -> Result<S> + Sync,
    J: Fn(&mut S, usize) -> Result<T> + Sync,
{
    let next = AtomicUsize::new(0);
    let per_thread: Vec<Result<Vec<(usize, T)>>> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads.max(1).min(count.max(1)))
            .map(|_| {
                s.spawn(|| -> Result<Vec<(usize, T)>> {
                    let mut state = init()?;
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= count {
                            return Ok(done);
                        }
                        done.push((i, job(&mut state, i)?));
                    }
                })
            })
            .collect();
        workers.into_iter().map(|w| w.join().unwrap_or_else(|_| Err(anyhow!("a {what} worker panicked")))).collect()
    });
    let mut all = Vec::with_capacity(count);
    for r in per_thread {
        all.extend(r?);
    }
    all.sort_by_key(|(i, _)| *i);
    Ok(all.into_iter().map(|(_, t)| t).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_job_order_whatever_the_thread_count() {
        for threads in [1, 2, 7] {
            let out = map_in_order(
                50,
                threads,
                "test",
                || Ok(0usize),
                |seen, i| {
                    *seen += 1;
                    Ok(i * i)
                },
            )
            .unwrap();
            assert_eq!(out, (0..50).map(|i| i * i).collect::<Vec<_>>());
        }
    }

    #[test]
    fn an_error_of_a_job_or_of_a_thread_state_is_returned() {
        let e = map_in_order(10, 3, "test", || Ok(()), |_, i| if i == 4 { Err(anyhow!("job 4")) } else { Ok(i) });
        assert_eq!(e.unwrap_err().to_string(), "job 4");
        let e = map_in_order(10, 3, "test", || -> Result<()> { Err(anyhow!("no policy")) }, |_, i| Ok(i));
        assert_eq!(e.unwrap_err().to_string(), "no policy");
    }
}
