//! Subnormal floats flushed to zero on the learner's compute threads.
//!
//! As training goes on, Adam's moments of weights whose gradients have all but vanished decay
//! into the subnormal range (below 1.2e-38): a hopper checkpoint at 200k env steps held 37k
//! subnormal moments (10-17% of the actor's). x86 handles every arithmetic operation with a
//! subnormal operand or result in microcode, about a hundred times slower, so a learner that made
//! 159 updates/s early in a run made 106 at its end (BENCHMARKS.md, "Subnormals"). Flush-to-zero
//! and denormals-are-zero (the MXCSR bits PyTorch's `set_flush_denormal(True)` sets) make those
//! values 0 instead, which changes nothing the networks compute above 1e-38.

/// MXCSR's flush-to-zero (bit 15) and denormals-are-zero (bit 6).
#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);

/// Set by the bench's `--keep-denormals` (to measure what flushing is worth): nothing flushes.
static KEEP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// From now on [`flush_denormals`] does nothing in this process; the calling thread's bits are
/// cleared (threads start with them clear).
pub fn keep_denormals() {
    KEEP.store(true, std::sync::atomic::Ordering::Relaxed);
    clear_bits();
}

/// Sets flush-to-zero and denormals-are-zero for the calling thread (MXCSR is per thread); cheap
/// enough to call before every update. A no-op off x86-64 and after [`keep_denormals`].
#[inline]
pub fn flush_denormals() {
    if KEEP.load(std::sync::atomic::Ordering::Relaxed) {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    // SAFETY: only the FTZ and DAZ bits change; rounding mode and exception masks, which the
    // compiler relies on, stay as they are.
    #[allow(deprecated)]
    unsafe {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        let csr = _mm_getcsr();
        if csr & FTZ_DAZ != FTZ_DAZ {
            _mm_setcsr(csr | FTZ_DAZ);
        }
    }
}

fn clear_bits() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: as in `flush_denormals`.
    #[allow(deprecated)]
    unsafe {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        _mm_setcsr(_mm_getcsr() & !FTZ_DAZ);
    }
}

/// Whether the calling thread flushes subnormals.
pub fn flushing() -> bool {
    #[cfg(target_arch = "x86_64")]
    #[allow(deprecated)]
    {
        // SAFETY: reading MXCSR has no effect.
        unsafe { std::arch::x86_64::_mm_getcsr() & FTZ_DAZ == FTZ_DAZ }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn subnormal_results_and_operands_become_zero_only_when_flushing() {
        // Run on a fresh thread: MXCSR is per thread, and the test harness reuses threads.
        std::thread::spawn(|| {
            // Every operand through `black_box`, so each product is computed at run time, after
            // the MXCSR change (the compiler assumes the default float environment and would
            // otherwise reuse an earlier product).
            let tiny = || std::hint::black_box(f32::MIN_POSITIVE);
            let half = || std::hint::black_box(0.5f32);
            clear_bits();
            assert!(!flushing());
            let sub = tiny() * half();
            assert!(sub > 0.0 && sub < f32::MIN_POSITIVE, "a subnormal result without flushing");
            flush_denormals();
            assert!(flushing());
            assert_eq!(tiny() * half(), 0.0, "FTZ: a subnormal result is 0");
            assert_eq!(
                std::hint::black_box(sub) * std::hint::black_box(2.0f32),
                0.0,
                "DAZ: a subnormal operand reads as 0"
            );
            assert_eq!(
                tiny() * std::hint::black_box(2.0f32),
                2.0 * f32::MIN_POSITIVE,
                "normal values are untouched"
            );
        })
        .join()
        .unwrap();
    }
}
