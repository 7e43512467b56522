//! How many threads one network pass may use (candle's matrix products and the learner's
//! im2col unfolding, both through rayon).
//!
//! The default is one. Our batches are small (64 samples, a 256-wide head), so splitting
//! a product across cores costs more in hand-offs and spinning than it saves
//! (docs/results/learner.md has the measurement). The weights come out the same. The
//! work that has parallelism to spare already runs it one level up:
//! evaluation episodes, annotation and collection attempts run on worker threads of
//! their own.
//!
//! candle reads its thread count from `RAYON_NUM_THREADS`, and only from there, so
//! [`apply`] sets that variable. It must run before any thread starts, as the first
//! thing `main` does. A user's own `RAYON_NUM_THREADS` wins over the default, but not
//! over an explicit `--compute-threads`.

/// The variable candle and rayon read their thread count from.
pub const ENV: &str = "RAYON_NUM_THREADS";

/// The thread count to use: the flag when given, else a valid `RAYON_NUM_THREADS`, else 1.
pub fn chosen(flag: Option<usize>, env: Option<&str>) -> usize {
    flag.filter(|n| *n > 0).or_else(|| env.and_then(|v| v.trim().parse().ok()).filter(|n: &usize| *n > 0)).unwrap_or(1)
}

/// Sets the thread count for every network pass of this process and its children, and
/// returns it.
///
/// # Safety
/// Call it before the process starts any thread (it writes the environment, which
/// another thread might be reading).
pub unsafe fn apply(flag: Option<usize>) -> usize {
    let n = chosen(flag, std::env::var(ENV).ok().as_deref());
    // SAFETY: the caller guarantees no other thread exists yet.
    unsafe { std::env::set_var(ENV, n.to_string()) };
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flag_wins_then_the_environment_then_one() {
        assert_eq!(chosen(Some(4), Some("2")), 4);
        assert_eq!(chosen(None, Some("2")), 2);
        assert_eq!(chosen(None, Some(" 3 ")), 3);
        assert_eq!(chosen(None, None), 1);
        // Nonsense and zero fall through rather than disabling the pool.
        assert_eq!(chosen(None, Some("many")), 1);
        assert_eq!(chosen(None, Some("0")), 1);
        assert_eq!(chosen(Some(0), Some("2")), 2);
    }
}
