//! Keeps the update's large temporaries in the heap.
//!
//! Every candle op allocates its output; a TD3 update allocates a few dozen 256 KiB - 1 MiB buffers.
//! glibc serves such sizes with `mmap` and trims freed heap tops back to the OS, so each update paid
//! for fresh zeroed pages (page faults were ~6% of a profile). Raising the mmap and trim thresholds
//! makes freed buffers reusable. Process-wide and idempotent; a no-op off glibc.

/// Tunes glibc malloc for the learner's allocation pattern (called by [`crate::Learner::new`]).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            extern "C" {
                fn mallopt(param: i32, value: i32) -> i32;
            }
            const M_TRIM_THRESHOLD: i32 = -1;
            const M_MMAP_THRESHOLD: i32 = -3;
            // SAFETY: mallopt only changes allocator tunables; both values are within glibc's limits
            // (the mmap threshold maximum is 32 MiB on 64-bit targets).
            unsafe {
                mallopt(M_MMAP_THRESHOLD, 32 << 20);
                mallopt(M_TRIM_THRESHOLD, 1 << 30);
            }
        });
    }
}
