//! Batched f32 matmul `[G, M, K] x [G, K, N]` with an AVX-512 microkernel, as a candle custom op.
//!
//! Candle's CPU matmul (the `gemm` crate on stable Rust) runs AVX2 kernels only; on an AVX-512 machine
//! that leaves half the FMA width unused, and the TD3 update is matmul-bound (about 80% of a profile).
//! This kernel covers the learner's shapes: any operand strides (so `x^T dz` and `dz W^T` need no
//! copy), a stride-0 batch (one input shared by both critics), N >= 16. Other shapes, and machines
//! without AVX-512, use candle's matmul. Threads: candle's persistent barrier pool (sized by
//! `CANDLE_NUM_THREADS` / `RAYON_NUM_THREADS`), splitting the 32-column panels of the output. Its
//! workers spin between calls (low latency on dedicated cores; on oversubscribed cores prefer one
//! thread). rayon's pool measured slower here: 174 against 208 updates/s on two threads.
// AVX-512 intrinsics are stable since Rust 1.89, the workspace's MSRV.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};

/// `a.matmul(b)` for rank-3 operands, on the AVX-512 kernel where it applies.
pub fn matmul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let n = b.dims().last().copied().unwrap_or(0);
    if avx512_available() && !CANDLE_ONLY.get() && a.rank() == 3 && b.rank() == 3 && n >= 16 {
        a.apply_op2_no_bwd(b, &Avx512Matmul)
    } else {
        a.matmul(b)
    }
}

thread_local! {
    /// Set by [`use_candle_matmul`]: this thread's matmuls take candle's path.
    static CANDLE_ONLY: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Routes this thread's later matmuls to candle's kernels, the path of CPUs without AVX-512, so
/// that tests cover it on every machine (the choice is made on the calling thread, before the
/// kernel's pool is involved).
pub fn use_candle_matmul(candle_only: bool) {
    CANDLE_ONLY.set(candle_only);
}

/// Whether this CPU runs the AVX-512 kernel.
pub fn avx512_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVAILABLE.get_or_init(|| std::arch::is_x86_feature_detected!("avx512f"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Output columns per panel: two 16-lane registers.
const NR: usize = 32;
/// Output rows per microkernel call.
const MR: usize = 6;

/// A strided matrix view: element `(i, j)` of group `g` is `data[off + g*sg + i*sr + j*sc]`.
#[derive(Clone, Copy)]
struct View<'a> {
    data: &'a [f32],
    off: usize,
    sg: usize,
    sr: usize,
    sc: usize,
}

impl<'a> View<'a> {
    fn of(s: &'a CpuStorage, l: &Layout) -> Result<Self> {
        let st = l.stride();
        Ok(Self { data: s.as_slice::<f32>()?, off: l.start_offset(), sg: st[0], sr: st[1], sc: st[2] })
    }
}

struct Avx512Matmul;

/// The output buffer, written by several threads at disjoint columns.
struct OutPtr(*mut f32);
// SAFETY: every thread writes a disjoint set of output panels; the buffer outlives the parallel call.
unsafe impl Sync for OutPtr {}
unsafe impl Send for OutPtr {}

impl OutPtr {
    /// Through a method, so closures capture the whole (Sync) wrapper rather than the raw field.
    fn get(&self) -> *mut f32 {
        self.0
    }
}

impl CustomOp2 for Avx512Matmul {
    fn name(&self) -> &'static str {
        "avx512-matmul"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (g, m, k) = l1.shape().dims3()?;
        let (g2, k2, n) = l2.shape().dims3()?;
        if g != g2 || k != k2 {
            return Err(candle_core::Error::Msg(format!(
                "avx512-matmul: shapes {:?} x {:?} do not chain",
                l1.dims(),
                l2.dims()
            )));
        }
        if g == 0 || m == 0 || k == 0 || n == 0 {
            return Ok((CpuStorage::F32(vec![0f32; g * m * n]), Shape::from((g, m, n))));
        }
        // Every element is written exactly once by the panels below, so the buffer starts uninitialised.
        let mut out: Vec<f32> = Vec::with_capacity(g * m * n);
        let (a, b) = (View::of(s1, l1)?, View::of(s2, l2)?);
        // Bounds: the furthest element each view touches must lie inside its storage.
        for (v, (rows, cols)) in [(a, (m, k)), (b, (k, n))] {
            let last = v.off + (g - 1) * v.sg + (rows - 1) * v.sr + (cols - 1) * v.sc;
            if last >= v.data.len() {
                return Err(candle_core::Error::Msg("avx512-matmul: operand view out of bounds".into()));
            }
        }
        {
            let panels = n.div_ceil(NR);
            let items = g * panels;
            let out_ptr = OutPtr(out.spare_capacity_mut().as_mut_ptr().cast::<f32>());
            let work = |range: std::ops::Range<usize>| {
                let mut packed = vec![0f32; k * NR];
                for item in range {
                    let (gi, p) = (item / panels, item % panels);
                    // SAFETY: the kernel is only reached when avx512f was detected; panel `p` of group
                    // `gi` is written by this thread only.
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        panel(a, b, gi, p, (m, k, n), &mut packed, out_ptr.get().add(gi * m * n))
                    };
                    #[cfg(not(target_arch = "x86_64"))]
                    let _ = (gi, p, &mut packed, &out_ptr);
                }
            };
            // Small products are not worth waking a second thread for.
            let threads =
                if g * m * n * k < 1 << 20 { 1 } else { candle_core::utils::get_num_threads().min(items) };
            if threads <= 1 {
                work(0..items);
            } else {
                let pool = candle_core::utils::barrier_pool();
                let chunk = items.div_ceil(pool.n_workers() + 1);
                pool.execute(|tid| {
                    // MXCSR is per thread: the pool's workers flush subnormals like the caller.
                    crate::denormals::flush_denormals();
                    let start = tid * chunk;
                    if start < items {
                        work(start..items.min(start + chunk));
                    }
                });
            }
        }
        // SAFETY: the panels of every group cover all `g * m * n` outputs (rows 0..m, columns 0..n).
        unsafe { out.set_len(g * m * n) };
        Ok((CpuStorage::F32(out), Shape::from((g, m, n))))
    }
}

/// Computes output columns `32p .. 32p + 32` of group `gi`: packs that panel of `b`, then runs the
/// microkernel over every block of six rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn panel(
    a: View<'_>,
    b: View<'_>,
    gi: usize,
    p: usize,
    (m, k, n): (usize, usize, usize),
    packed: &mut [f32],
    out: *mut f32,
) {
    let j0 = p * NR;
    let cols = NR.min(n - j0);
    let b_base = b.off + gi * b.sg + j0 * b.sc;
    for kk in 0..k {
        let row = &mut packed[kk * NR..(kk + 1) * NR];
        let src = b_base + kk * b.sr;
        if b.sc == 1 {
            row[..cols].copy_from_slice(&b.data[src..src + cols]);
            row[cols..].fill(0.0);
        } else {
            for (jj, v) in row.iter_mut().enumerate() {
                *v = if jj < cols { b.data[src + jj * b.sc] } else { 0.0 };
            }
        }
    }
    let a_base = a.off + gi * a.sg;
    let mut i0 = 0;
    while i0 < m {
        let rows = MR.min(m - i0);
        let a_ptr = a.data.as_ptr().add(a_base + i0 * a.sr);
        let c_ptr = out.add(i0 * n + j0);
        match rows {
            6 => micro::<6>(a_ptr, a.sr, a.sc, packed.as_ptr(), k, c_ptr, n, cols),
            5 => micro::<5>(a_ptr, a.sr, a.sc, packed.as_ptr(), k, c_ptr, n, cols),
            4 => micro::<4>(a_ptr, a.sr, a.sc, packed.as_ptr(), k, c_ptr, n, cols),
            3 => micro::<3>(a_ptr, a.sr, a.sc, packed.as_ptr(), k, c_ptr, n, cols),
            2 => micro::<2>(a_ptr, a.sr, a.sc, packed.as_ptr(), k, c_ptr, n, cols),
            _ => micro::<1>(a_ptr, a.sr, a.sc, packed.as_ptr(), k, c_ptr, n, cols),
        }
        i0 += rows;
    }
}

/// `C[R x cols] = A[R x k] * Bp[k x 32]`: R rows of A broadcast against two registers of the packed
/// panel per step; 2R accumulators stay in registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn micro<const R: usize>(
    a: *const f32,
    a_sr: usize,
    a_sc: usize,
    bp: *const f32,
    k: usize,
    c: *mut f32,
    ldc: usize,
    cols: usize,
) {
    use std::arch::x86_64::*;
    let mut acc = [[_mm512_setzero_ps(); 2]; R];
    for kk in 0..k {
        let b0 = _mm512_loadu_ps(bp.add(kk * NR));
        let b1 = _mm512_loadu_ps(bp.add(kk * NR + 16));
        let a_k = a.add(kk * a_sc);
        for (r, acc_r) in acc.iter_mut().enumerate() {
            let av = _mm512_set1_ps(*a_k.add(r * a_sr));
            acc_r[0] = _mm512_fmadd_ps(av, b0, acc_r[0]);
            acc_r[1] = _mm512_fmadd_ps(av, b1, acc_r[1]);
        }
    }
    let lo: __mmask16 = if cols >= 16 { 0xffff } else { ((1u32 << cols) - 1) as __mmask16 };
    let hi: __mmask16 = if cols >= 32 {
        0xffff
    } else if cols > 16 {
        ((1u32 << (cols - 16)) - 1) as __mmask16
    } else {
        0
    };
    for (r, acc_r) in acc.iter().enumerate() {
        let row = c.add(r * ldc);
        _mm512_mask_storeu_ps(row, lo, acc_r[0]);
        if hi != 0 {
            _mm512_mask_storeu_ps(row.add(16), hi, acc_r[1]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn close(a: &Tensor, b: &Tensor) {
        let (x, y) = (
            a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            b.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        );
        assert_eq!(a.dims(), b.dims());
        for (i, (p, q)) in x.iter().zip(&y).enumerate() {
            assert!((p - q).abs() <= 1e-4 * (1.0 + q.abs()), "element {i}: {p} vs {q}");
        }
    }

    /// The learner trained on candle's matmul (the path of CPUs without AVX-512) and on the
    /// kernel where this CPU has it: the same seed and data give the same policy, up to float
    /// reassociation. On a CPU without AVX-512 both runs take candle's path.
    #[test]
    fn the_learner_trains_alike_on_candles_matmul_and_on_the_kernel() {
        use crate::{Learner, LearnerConfig};
        let replay = crate::bench::random_replay(2000, 11, 3, 7).unwrap();
        let cfg = LearnerConfig { seed: 3, batch_size: 64, ..LearnerConfig::default() };
        let train = |candle_only: bool| {
            use_candle_matmul(candle_only);
            let mut learner = Learner::new(&cfg, 11, 3).unwrap();
            for _ in 0..30 {
                learner.update(&replay).unwrap();
            }
            use_candle_matmul(false);
            let obs: Vec<f32> = (0..11).map(|i| (i as f32 * 0.37).sin()).collect();
            learner.act(&obs).unwrap()
        };
        let (kernel, candle) = (train(false), train(true));
        for (k, c) in kernel.iter().zip(&candle) {
            assert!(k.is_finite() && (k - c).abs() <= 1e-3 * (1.0 + c.abs()), "{kernel:?} vs {candle:?}");
        }
        // Training moved the policy: the comparison is not between two untrained networks.
        let untrained = Learner::new(&cfg, 11, 3).unwrap();
        let obs: Vec<f32> = (0..11).map(|i| (i as f32 * 0.37).sin()).collect();
        let start = untrained.act(&obs).unwrap();
        assert!(start.iter().zip(&candle).any(|(s, c)| (s - c).abs() > 1e-3), "{start:?} vs {candle:?}");
    }

    #[test]
    fn matches_candle_on_every_layout_the_learner_uses() {
        let d = &Device::Cpu;
        for &(g, m, k, n) in &[(2, 7, 5, 37), (1, 13, 1, 16), (2, 256, 18, 256), (1, 64, 33, 70)] {
            let a = Tensor::randn(0f32, 1., (g, m, k), d).unwrap();
            let b = Tensor::randn(0f32, 1., (g, k, n), d).unwrap();
            close(&matmul(&a, &b).unwrap(), &a.matmul(&b).unwrap());
            // Transposed views (x^T dz and dz W^T).
            let at = Tensor::randn(0f32, 1., (g, k, m), d).unwrap().t().unwrap();
            close(&matmul(&at, &b).unwrap(), &at.matmul(&b).unwrap());
            let bt = Tensor::randn(0f32, 1., (g, n, k), d).unwrap().t().unwrap();
            close(&matmul(&a, &bt).unwrap(), &a.matmul(&bt).unwrap());
            // A stride-0 batch (one input for both critics), and a narrowed group.
            let shared = Tensor::randn(0f32, 1., (1, m, k), d).unwrap().broadcast_as((g, m, k)).unwrap();
            close(&matmul(&shared, &b).unwrap(), &shared.matmul(&b).unwrap());
            let one = b.narrow(0, g - 1, 1).unwrap();
            let a1 = a.narrow(0, 0, 1).unwrap();
            close(&matmul(&a1, &one).unwrap(), &a1.matmul(&one).unwrap());
        }
    }
}
