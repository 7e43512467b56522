//! glibc malloc settings for the batch jobs (training, value models, annotation).
//!
//! A training step allocates batch tensors of a few MiB and frees them again. glibc
//! serves each one above its mmap threshold with a fresh `mmap` and gives it back with
//! `munmap` (or trims the heap top), so every step faults the same pages in again.
//! Keeping those buffers in the heap (the largest mmap threshold glibc accepts, 32 MiB,
//! and no trimming below 2 GiB of free heap top) saves that time with bit-identical
//! weights; the price is memory held after a peak (docs/results/learner.md has both).
//!
//! The process's own `GLIBC_TUNABLES` malloc settings win: when the user set any, this
//! leaves malloc alone.

/// Largest mmap threshold glibc accepts on 64-bit targets (`DEFAULT_MMAP_THRESHOLD_MAX`),
/// bytes: allocations below it come from the heap and are reused.
pub const MMAP_THRESHOLD_BYTES: i32 = 32 * 1024 * 1024;

/// Free memory at the heap top that glibc keeps instead of returning it, bytes.
pub const TRIM_THRESHOLD_BYTES: i32 = i32::MAX;

/// What [`keep_batch_buffers`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MallocTuning {
    /// Both thresholds were set.
    Applied,
    /// `GLIBC_TUNABLES` already names malloc settings; they were left as the user set them.
    UserTunables,
    /// glibc refused a setting (its `mallopt` returned 0).
    Refused,
    /// Not glibc: nothing to tune.
    Unsupported,
}

/// Keeps large batch buffers in the heap for reuse instead of mapping and unmapping
/// them every step. Call once at the start of `main`, before any thread starts.
pub fn keep_batch_buffers() -> MallocTuning {
    if std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("glibc.malloc.")) {
        return MallocTuning::UserTunables;
    }
    apply()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn apply() -> MallocTuning {
    // SAFETY: mallopt only changes the allocator's parameters, under glibc's own lock
    // (the unit test calls it beside other threads). `main` calls it first so that
    // every allocation of the job sees the settings.
    let mmap = unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) };
    let trim = unsafe { libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) };
    if mmap == 1 && trim == 1 { MallocTuning::Applied } else { MallocTuning::Refused }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn apply() -> MallocTuning {
    MallocTuning::Unsupported
}

#[cfg(all(test, target_os = "linux", target_env = "gnu"))]
mod tests {
    use super::*;

    /// Bytes this process holds in mmapped chunks right now.
    fn mmapped_bytes() -> usize {
        // SAFETY: mallinfo2 only reads the allocator's statistics.
        unsafe { libc::mallinfo2() }.hblkhd
    }

    #[test]
    fn after_tuning_an_8_mib_buffer_comes_from_the_heap_not_from_mmap() {
        assert_eq!(apply(), MallocTuning::Applied);
        // glibc's default threshold is 128 KiB, so an 8 MiB buffer would be mapped on its
        // own, unless an earlier free of a mapped chunk had already raised the dynamic
        // threshold past it: the assertion above on mallopt's answer is the check that
        // always bites. Other tests' threads only map chunks of 32 MiB or more now, which
        // would show as a rise of at least that much.
        let before = mmapped_bytes();
        let buffer = std::hint::black_box(vec![1u8; 8 << 20]);
        let during = mmapped_bytes();
        drop(buffer);
        assert!(during < before + (8 << 20), "the 8 MiB buffer was mmapped: {before} -> {during} bytes");
    }
}
