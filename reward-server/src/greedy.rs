//! Greedy coupling (paper eq. 3, PWIL's rewarder) and its lower bound (paper eq. 6), per episode stream.
//!
//! Each expert atom is a hole of capacity `1/N`; each agent atom brings mass `w = 1/T - mass_epsilon`
//! (see [`RewardConfig::mass_epsilon`]). For every agent atom, in arrival order:
//! - greedy cost `e_g`: visit the still-open holes nearest first; a hole whose capacity is at most the
//!   remaining mass is filled and closed, otherwise it takes the rest and the step ends;
//! - lower-bound cost `e_LB = w * min_j d(x, y_j)`: all mass to the nearest atom, capacities ignored
//!   (the paper's eq. 6; [`UpperBound::Nearest`]), or to the nearest atom still open at this step
//!   ([`UpperBound::NearestOpen`]). The greedy step's first hole is that open atom and every later
//!   one is farther, so `e_LB <= e_g` holds for both; the open bound is clamped to `e_g` so that it
//!   holds exactly when capacity runs out (below), not only up to rounding.
//!
//! Distances are summed in numpy's pairwise order, so they are bit-identical to PWIL's
//! `np.linalg.norm`; holes at equal distance go to the lowest atom index, as numpy's `argmin` does.
//!
//! **When capacity runs out.** With PWIL's `mass_epsilon` T atoms use `1 - T * mass_epsilon` of the unit
//! expert capacity, so a horizon-long episode never exhausts it. An episode longer than T (or
//! `mass_epsilon = 0` with rounding) can: once every hole is closed, the mass still to move goes to the
//! nearest atom at the lower-bound price (as if uncapacitated) and [`StreamRewarder::overflow_steps`]
//! counts the step. Costs stay finite and `e_LB <= e_g` still holds; nothing panics.
//!
//! **Speed.** Distances are scanned in f32 over dimension-major atoms (one pass, eight lanes, AVX2+FMA
//! when the CPU has it), then every hole that could be the nearest within the scan's rounding bound is
//! re-measured in f64, so the choice and the cost are those of an f64 computation.

use std::sync::Arc;

use cemd_proto::demos::Scalar;

use crate::expert::{ExpertSet, LANES};
use crate::reward::{reward_of_cost, RewardConfig, UpperBound};
use crate::RewardError;

/// Costs and rewards of one agent step.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepReward {
    /// Greedy coupling cost `e_g` of this step.
    pub greedy_cost: f64,
    /// Lower-bound cost `e_LB` (all mass to the nearest expert atom, or to the nearest open one:
    /// [`RewardConfig::upper_bound`]); always `<= greedy_cost`.
    pub lb_cost: f64,
    /// Greedy reward `alpha * exp(-sigma * e_g)`.
    pub r_g: f64,
    /// Upper-bound reward `alpha * exp(-sigma * e_LB)`; always `>= r_g`.
    pub r_ub: f64,
}

/// The greedy coupling state of one episode stream (one actor's current episode).
#[derive(Debug, Clone)]
pub struct StreamRewarder {
    experts: Arc<ExpertSet>,
    mass: f64,
    alpha: f64,
    sigma: f64,
    upper_bound: UpperBound,
    /// Remaining capacity of each hole.
    capacity: Vec<f64>,
    /// 0 for an open hole, +inf for a closed one or padding; added to scanned distances.
    closed: Vec<f32>,
    open: usize,
    steps: usize,
    overflow_steps: usize,
    use_avx2: bool,
    atom64: Vec<f64>,
    atom32: Vec<f32>,
    dist2: Vec<f32>,
}

impl StreamRewarder {
    /// A fresh stream (all holes full) over `experts`.
    pub fn new(experts: Arc<ExpertSet>, config: &RewardConfig) -> Result<Self, RewardError> {
        let mass = config.agent_mass()?;
        if experts.is_empty() {
            return Err(RewardError::Config("the expert set has no atoms".into()));
        }
        let dim = experts.dim();
        let padded = experts.padded_len();
        let mut stream = Self {
            mass,
            alpha: config.alpha,
            sigma: config.sigma(experts.reward_dim())?,
            upper_bound: config.upper_bound,
            capacity: vec![0.0; experts.len()],
            closed: vec![0.0; padded],
            open: 0,
            steps: 0,
            overflow_steps: 0,
            use_avx2: avx2_available(),
            atom64: vec![0.0; dim],
            atom32: vec![0.0; dim],
            dist2: vec![0.0; padded],
            experts,
        };
        stream.reset();
        Ok(stream)
    }

    /// Starts a new episode: every hole back to capacity `1/N`.
    pub fn reset(&mut self) {
        let n = self.experts.len();
        self.capacity.iter_mut().for_each(|c| *c = 1.0 / n as f64);
        self.closed.iter_mut().enumerate().for_each(|(j, c)| *c = if j < n { 0.0 } else { f32::INFINITY });
        self.open = n;
        self.steps = 0;
        self.overflow_steps = 0;
    }

    /// Scores one raw agent step (observation and action as the environment gives them; f32 or f64).
    pub fn step<T: Scalar>(&mut self, obs: &[T], action: &[T]) -> Result<StepReward, RewardError> {
        let experts = Arc::clone(&self.experts);
        experts.agent_atom(obs, action, &mut self.atom64)?;
        Ok(self.step_standardized())
    }

    /// Scores one agent atom that is already standardised (length `dim`).
    pub fn step_atom(&mut self, atom: &[f64]) -> Result<StepReward, RewardError> {
        if atom.len() != self.experts.dim() {
            return Err(RewardError::Dimension {
                what: "agent atom",
                expected: self.experts.dim(),
                got: atom.len(),
            });
        }
        if atom.iter().any(|v| !v.is_finite()) {
            return Err(RewardError::NonFinite("agent atom".into()));
        }
        self.atom64.copy_from_slice(atom);
        Ok(self.step_standardized())
    }

    /// Agent steps scored since the last reset.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Steps since the last reset that found every hole closed (see the module docs).
    pub fn overflow_steps(&self) -> usize {
        self.overflow_steps
    }

    /// Expert capacity still open (1 at reset).
    pub fn remaining_capacity(&self) -> f64 {
        self.capacity.iter().sum()
    }

    /// The agent atom mass `1/T - mass_epsilon`.
    pub fn agent_mass(&self) -> f64 {
        self.mass
    }

    fn step_standardized(&mut self) -> StepReward {
        #[cfg(target_arch = "x86_64")]
        if self.use_avx2 {
            // SAFETY: `use_avx2` is true only when the running CPU reports AVX2 and FMA.
            return unsafe { self.step_avx2() };
        }
        self.step_body::<false>()
    }

    /// The whole step compiled for AVX2 + FMA (FMA only where `mul_add` is written: the f32 scan).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn step_avx2(&mut self) -> StepReward {
        self.step_body::<true>()
    }

    #[inline(always)]
    fn step_body<const FMA: bool>(&mut self) -> StepReward {
        let experts = Arc::clone(&self.experts);
        let norm2 = centre_for_scan(&experts, &self.atom64, &mut self.atom32);
        squared_distances_body::<FMA>(&experts, &self.atom32, norm2, &mut self.dist2);
        let bound = ScanBound::new(&experts, &self.atom32, norm2);
        let (all, open) = scan_nearest::<FMA>(&self.dist2, &self.closed, true);

        let (nearest, nearest_distance) = self.resolve(&bound, all, false);
        // The open bound's atom: the greedy step's first hole (the nearest one if none is open).
        let mut open_distance = nearest_distance;

        let mut left = self.mass;
        let mut cost = 0.0;
        if self.open > 0 {
            let (mut hole, mut distance) = if self.closed[nearest] == 0.0 {
                (nearest, nearest_distance)
            } else {
                self.resolve(&bound, open, true)
            };
            open_distance = distance;
            loop {
                let capacity = self.capacity[hole];
                if left >= capacity {
                    cost += capacity * distance;
                    left -= capacity;
                    self.capacity[hole] = 0.0;
                    self.closed[hole] = f32::INFINITY;
                    self.open -= 1;
                    if left <= 0.0 || self.open == 0 {
                        break;
                    }
                    let (_, open) = scan_nearest::<FMA>(&self.dist2, &self.closed, false);
                    (hole, distance) = self.resolve(&bound, open, true);
                } else {
                    cost += left * distance;
                    self.capacity[hole] -= left;
                    left = 0.0;
                    break;
                }
            }
        }
        if left > 0.0 {
            if self.overflow_steps == 0 {
                tracing::warn!(
                    step = self.steps,
                    "expert capacity exhausted: the rest goes to the nearest atom"
                );
            }
            self.overflow_steps += 1;
            cost += left * nearest_distance;
        }
        self.steps += 1;
        let lb_cost = match self.upper_bound {
            UpperBound::Nearest => self.mass * nearest_distance,
            UpperBound::NearestOpen => (self.mass * open_distance).min(cost),
        };
        StepReward {
            greedy_cost: cost,
            lb_cost,
            r_g: reward_of_cost(self.alpha, self.sigma, cost),
            r_ub: reward_of_cost(self.alpha, self.sigma, lb_cost),
        }
    }

    /// The f64-nearest hole (open ones only if `open_only`) and its distance, from the scan's result:
    /// when no other hole is within the scan's rounding bound, the scan's argmin is it.
    #[inline(always)]
    fn resolve(&self, bound: &ScanBound, scan: ScanMin, open_only: bool) -> (usize, f64) {
        let threshold = bound.threshold(scan.min);
        if scan.second > threshold {
            return (scan.index, exact_distance(self.experts.atom(scan.index), &self.atom64));
        }
        let best = self.nearest_exact(open_only, |d2| d2 <= threshold);
        if best.0 != usize::MAX {
            return best;
        }
        // Only when f32 overflowed (coordinates beyond ~1e19): every eligible hole, in f64.
        self.nearest_exact(open_only, |_| true)
    }

    /// The f64-nearest among eligible holes whose scanned value passes `candidate`; lowest index
    /// on equal distances, as numpy's argmin. `(usize::MAX, inf)` when none passes.
    #[inline(always)]
    fn nearest_exact(&self, open_only: bool, candidate: impl Fn(f32) -> bool) -> (usize, f64) {
        let mut best = (usize::MAX, f64::INFINITY);
        for (j, (&d2, &closed)) in self.dist2.iter().zip(&self.closed).take(self.experts.len()).enumerate() {
            if (open_only && closed != 0.0) || !candidate(d2 + if open_only { closed } else { 0.0 }) {
                continue;
            }
            let distance = exact_distance(self.experts.atom(j), &self.atom64);
            if best.0 == usize::MAX || distance < best.1 {
                best = (j, distance);
            }
        }
        best
    }
}

/// Smallest scanned squared distance, its index, and the second smallest value.
#[derive(Debug, Clone, Copy)]
struct ScanMin {
    min: f32,
    second: f32,
    index: usize,
}

/// Per-lane running minimum, argmin and second minimum.
#[derive(Clone, Copy)]
struct LaneMin {
    min: [f32; LANES],
    second: [f32; LANES],
    index: [u32; LANES],
}

impl LaneMin {
    const EMPTY: Self =
        Self { min: [f32::INFINITY; LANES], second: [f32::INFINITY; LANES], index: [0; LANES] };

    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lane-parallel arrays: one index reads best
    fn push(&mut self, values: &[f32], base: u32) {
        for l in 0..LANES {
            let v = values[l];
            let lower = v < self.min[l];
            self.second[l] = if lower {
                self.min[l]
            } else if v < self.second[l] {
                v
            } else {
                self.second[l]
            };
            self.index[l] = if lower { base + l as u32 } else { self.index[l] };
            self.min[l] = if lower { v } else { self.min[l] };
        }
    }

    #[inline(always)]
    fn finish(&self) -> ScanMin {
        let mut best = 0;
        for l in 1..LANES {
            if self.min[l] < self.min[best]
                || (self.min[l] == self.min[best] && self.index[l] < self.index[best])
            {
                best = l;
            }
        }
        let mut second = self.second[best];
        for l in (0..LANES).filter(|&l| l != best) {
            second = second.min(self.min[l]);
        }
        ScanMin { min: self.min[best], second, index: self.index[best] as usize }
    }
}

/// One pass over the scanned distances: the nearest of all holes (if `with_all`) and of open holes.
/// `AVX2` is true only inside the AVX2 step (where the CPU has been checked).
#[inline(always)]
fn scan_nearest<const AVX2: bool>(dist2: &[f32], closed: &[f32], with_all: bool) -> (ScanMin, ScanMin) {
    #[cfg(target_arch = "x86_64")]
    if AVX2 {
        // SAFETY: only instantiated with AVX2 = true from `step_avx2`, which requires AVX2.
        return unsafe { scan_nearest_avx2(dist2, closed, with_all) };
    }
    scan_nearest_portable(dist2, closed, with_all)
}

/// [`scan_nearest`] with explicit AVX2 blends (the portable loop does not vectorise reliably).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn scan_nearest_avx2(dist2: &[f32], closed: &[f32], with_all: bool) -> (ScanMin, ScanMin) {
    use std::arch::x86_64::*;
    struct Acc {
        min: __m256,
        second: __m256,
        index: __m256i,
    }
    #[inline(always)]
    unsafe fn push(acc: &mut Acc, v: __m256, index: __m256i) {
        let lower = _mm256_cmp_ps::<_CMP_LT_OQ>(v, acc.min);
        acc.second = _mm256_blendv_ps(_mm256_min_ps(acc.second, v), acc.min, lower);
        acc.index = _mm256_castps_si256(_mm256_blendv_ps(
            _mm256_castsi256_ps(acc.index),
            _mm256_castsi256_ps(index),
            lower,
        ));
        acc.min = _mm256_blendv_ps(acc.min, v, lower);
    }
    #[inline(always)]
    unsafe fn lanes(acc: &Acc) -> LaneMin {
        let mut out = LaneMin::EMPTY;
        _mm256_storeu_ps(out.min.as_mut_ptr(), acc.min);
        _mm256_storeu_ps(out.second.as_mut_ptr(), acc.second);
        _mm256_storeu_si256(out.index.as_mut_ptr().cast(), acc.index);
        out
    }
    let empty = || Acc {
        min: _mm256_set1_ps(f32::INFINITY),
        second: _mm256_set1_ps(f32::INFINITY),
        index: _mm256_setzero_si256(),
    };
    let (mut all, mut open) = (empty(), empty());
    let mut index = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let step = _mm256_set1_epi32(LANES as i32);
    let chunks = dist2.len().min(closed.len()) / LANES;
    for c in 0..chunks {
        let d = _mm256_loadu_ps(dist2.as_ptr().add(c * LANES));
        if with_all {
            push(&mut all, d, index);
        }
        let k = _mm256_loadu_ps(closed.as_ptr().add(c * LANES));
        push(&mut open, _mm256_add_ps(d, k), index);
        index = _mm256_add_epi32(index, step);
    }
    (lanes(&all).finish(), lanes(&open).finish())
}

#[inline(always)]
fn scan_nearest_portable(dist2: &[f32], closed: &[f32], with_all: bool) -> (ScanMin, ScanMin) {
    let mut all = LaneMin::EMPTY;
    let mut open = LaneMin::EMPTY;
    let mut masked = [0.0f32; LANES];
    for (c, (d, k)) in dist2.chunks_exact(LANES).zip(closed.chunks_exact(LANES)).enumerate() {
        let base = (c * LANES) as u32;
        if with_all {
            all.push(d, base);
        }
        for l in 0..LANES {
            masked[l] = d[l] + k[l];
        }
        open.push(&masked, base);
    }
    (all.finish(), open.finish())
}

/// Writes the scan's f32 copy of a standardised atom (centred like the scan atoms) and returns its
/// squared norm.
#[inline(always)]
fn centre_for_scan(experts: &ExpertSet, atom: &[f64], out: &mut [f32]) -> f32 {
    let mut norm2 = 0.0;
    for ((o, &v), &c) in out.iter_mut().zip(atom).zip(experts.centroid()) {
        *o = (v - c) as f32;
        norm2 += f64::from(*o) * f64::from(*o);
    }
    norm2 as f32
}

/// Bound on the f32 scan's error, so that no hole that is nearest in f64 is missed.
///
/// The scan computes `|y|^2 + |x|^2 - 2 x.y` in f32 from f32-rounded centred coordinates:
/// - rounding the inputs moves a distance by at most `input` (each coordinate difference by
///   `(|x| + |y|) * eps32`, margin 4x);
/// - the expansion is off by at most `expansion` in squared distance (dot product accumulated
///   over `dim` terms, norms and the final sum: `(dim + 2) * eps32 * (|x| + |y|)^2`, margin 4x).
struct ScanBound {
    input: f64,
    expansion: f64,
}

impl ScanBound {
    #[inline(always)]
    fn new(experts: &ExpertSet, centred: &[f32], norm2: f32) -> Self {
        let dim = centred.len() as f64;
        let eps = f64::from(f32::EPSILON);
        // |x|, an upper bound of every |x_k|, is already known (a max over x_k would cost a loop).
        let norm = f64::from(norm2).sqrt();
        let reach = norm + experts.max_norm();
        Self {
            input: 4.0 * dim.sqrt() * (norm + experts.max_abs_coordinate()) * eps,
            expansion: 4.0 * (dim + 2.0) * eps * reach * reach,
        }
    }

    /// Scanned squared distance above which a hole cannot be the f64-nearest, given the scan's
    /// minimum `min2`: the scan's argmin is within `sqrt(min2 + E) + input` in f64.
    #[inline(always)]
    fn threshold(&self, min2: f32) -> f32 {
        let d = (f64::from(min2) + self.expansion).max(0.0).sqrt() + 2.0 * self.input;
        ((d * d + self.expansion) * (1.0 + 1e-6)) as f32
    }
}

/// Euclidean distance in f64, with the squares summed in numpy's pairwise order (what
/// `np.add.reduce` does along a contiguous axis), so that it is bit-identical to PWIL's
/// `np.linalg.norm(expert_atoms - agent_atom, axis=1)` and ties resolve as there.
#[inline(always)]
pub(crate) fn exact_distance(a: &[f64], b: &[f64]) -> f64 {
    pairwise_sum_of_squares(a, b).sqrt()
}

/// numpy's `pairwise_sum` of `(a - b)^2` (the general [`pairwise_sum`], unrolled so it vectorises).
#[inline(always)]
fn pairwise_sum_of_squares(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    if n < 8 {
        a.iter().zip(b).fold(0.0, |sum, (x, y)| sum + (x - y) * (x - y))
    } else if n <= 128 {
        // numpy seeds the partial sums with the first 8 terms; 0 + t == t, so starting at 0 is the same.
        let mut p = [0.0; 8];
        let (blocks_a, blocks_b) = (a.chunks_exact(8), b.chunks_exact(8));
        let (rest_a, rest_b) = (blocks_a.remainder(), blocks_b.remainder());
        for (x, y) in blocks_a.zip(blocks_b) {
            for j in 0..8 {
                let d = x[j] - y[j];
                p[j] += d * d;
            }
        }
        let sum = ((p[0] + p[1]) + (p[2] + p[3])) + ((p[4] + p[5]) + (p[6] + p[7]));
        rest_a.iter().zip(rest_b).fold(sum, |sum, (x, y)| sum + (x - y) * (x - y))
    } else {
        let half = n / 2 - (n / 2) % 8;
        pairwise_sum_of_squares(&a[..half], &b[..half]) + pairwise_sum_of_squares(&a[half..], &b[half..])
    }
}

/// numpy's `pairwise_sum` of `term(0..n)` (how `np.add.reduce` sums along a contiguous axis):
/// sequential below 8 terms, 8 interleaved partial sums up to 128, halves (at a multiple of 8) above.
pub(crate) fn pairwise_sum(n: usize, term: &impl Fn(usize) -> f64) -> f64 {
    pairwise_sum_range(0, n, term)
}

fn pairwise_sum_range(start: usize, n: usize, term: &impl Fn(usize) -> f64) -> f64 {
    if n < 8 {
        (start..start + n).fold(0.0, |sum, i| sum + term(i))
    } else if n <= 128 {
        let mut partial = [0.0; 8];
        for (j, p) in partial.iter_mut().enumerate() {
            *p = term(start + j);
        }
        let whole = n - n % 8;
        for i in (8..whole).step_by(8) {
            for (j, p) in partial.iter_mut().enumerate() {
                *p += term(start + i + j);
            }
        }
        let p = partial;
        let sum = ((p[0] + p[1]) + (p[2] + p[3])) + ((p[4] + p[5]) + (p[6] + p[7]));
        (whole..n).fold(sum, |sum, i| sum + term(start + i))
    } else {
        let half = n / 2 - (n / 2) % 8;
        pairwise_sum_range(start, half, term) + pairwise_sum_range(start + half, n - half, term)
    }
}

fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Squared f32 distances from `atom` to every (padded) expert atom, into `out` (tests: both paths).
#[cfg(test)]
fn squared_distances(experts: &ExpertSet, atom: &[f64], out: &mut [f32], use_avx2: bool) {
    let mut centred = vec![0.0; atom.len()];
    let norm2 = centre_for_scan(experts, atom, &mut centred);
    #[cfg(target_arch = "x86_64")]
    if use_avx2 {
        // SAFETY: `use_avx2` is true only when the running CPU reports AVX2 and FMA.
        unsafe { squared_distances_avx2(experts, &centred, norm2, out) };
        return;
    }
    let _ = use_avx2;
    squared_distances_body::<false>(experts, &centred, norm2, out);
}

#[cfg(all(test, target_arch = "x86_64"))]
#[target_feature(enable = "avx2,fma")]
fn squared_distances_avx2(experts: &ExpertSet, atom: &[f32], norm2: f32, out: &mut [f32]) {
    squared_distances_body::<true>(experts, atom, norm2, out);
}

/// Atoms per register block: 8 accumulators of 8 lanes stay in registers across all dimensions.
const GROUPS: usize = 8;

/// `|y_j|^2 + |x|^2 - 2 x.y_j` for every padded atom j (padding gives +inf): one fused
/// multiply-add per coordinate, over the dimension-major centred atoms.
#[inline(always)]
fn squared_distances_body<const FMA: bool>(experts: &ExpertSet, atom: &[f32], norm2: f32, out: &mut [f32]) {
    let (by_dim, norms2, padded) = (experts.atoms_by_dim(), experts.scan_norms2(), experts.padded_len());
    let mut start = 0;
    while start + GROUPS * LANES <= padded {
        block::<FMA, GROUPS>(by_dim, padded, atom, start, out);
        start += GROUPS * LANES;
    }
    while start < padded {
        block::<FMA, 1>(by_dim, padded, atom, start, out);
        start += LANES;
    }
    // Dot products -> squared distances, in a separate simple pass (it vectorises; fused into the
    // block it did not).
    for (o, &n) in out.iter_mut().zip(norms2) {
        *o = (n + norm2) - 2.0 * *o;
    }
}

#[inline(always)]
fn block<const FMA: bool, const G: usize>(
    by_dim: &[f32],
    padded: usize,
    atom: &[f32],
    start: usize,
    out: &mut [f32],
) {
    let mut acc = [[0.0f32; LANES]; G];
    for (k, &x) in atom.iter().enumerate() {
        let row = &by_dim[k * padded + start..k * padded + start + G * LANES];
        for (a, y) in acc.iter_mut().zip(row.chunks_exact(LANES)) {
            for l in 0..LANES {
                a[l] = if FMA { y[l].mul_add(x, a[l]) } else { a[l] + y[l] * x };
            }
        }
    }
    for (o, a) in out[start..start + G * LANES].chunks_exact_mut(LANES).zip(&acc) {
        o.copy_from_slice(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expert::ExpertConfig;
    use cemd_proto::demos::Demonstrations;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Expert set of the given 1-D points (obs_dim 1, act_dim 0), no standardisation, no subsampling.
    fn experts_1d(points: &[f32]) -> Arc<ExpertSet> {
        let d = Demonstrations::new(1, 0, points.to_vec(), vec![], vec![points.len()], None).unwrap();
        let config = ExpertConfig { subsample: 1, standardize: false, ..Default::default() };
        Arc::new(ExpertSet::build(&d, &config, 0).unwrap())
    }

    fn exact_mass(horizon: usize) -> RewardConfig {
        RewardConfig { horizon: Some(horizon), mass_epsilon: 0.0, ..Default::default() }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn hand_computed_greedy_and_lower_bound() {
        // Holes at 0 and 10, capacity 1/2 each; agent mass 1/4 (T = 4, exact mass).
        let mut s = StreamRewarder::new(experts_1d(&[0.0, 10.0]), &exact_mass(4)).unwrap();
        let costs: Vec<(f64, f64)> = [1.0, 1.0, 1.0, 1.0]
            .iter()
            .map(|&x| {
                let r = s.step(&[x], &[]).unwrap();
                (r.greedy_cost, r.lb_cost)
            })
            .collect();
        // Steps 1-2 fill hole 0 at distance 1; steps 3-4 go to hole 10 at distance 9.
        assert!(close(costs[0].0, 0.25) && close(costs[1].0, 0.25));
        assert!(close(costs[2].0, 2.25) && close(costs[3].0, 2.25));
        for (_, lb) in &costs {
            assert!(close(*lb, 0.25));
        }
        assert!(close(s.remaining_capacity(), 0.0));
        assert_eq!(s.overflow_steps(), 0);
    }

    #[test]
    fn a_step_can_split_over_several_holes() {
        // Three holes of capacity 1/3; mass 1/2 (T = 2): the first step fills hole 0 (d 0) and puts
        // 1/6 into hole 1 (d 1); the second fills the rest of hole 1 (1/6 at d 1) and 1/3 of hole 2 (d 2).
        let mut s = StreamRewarder::new(experts_1d(&[0.0, 1.0, 2.0]), &exact_mass(2)).unwrap();
        let a = s.step(&[0.0], &[]).unwrap();
        assert!(close(a.greedy_cost, 1.0 / 6.0), "{a:?}");
        assert!(close(a.lb_cost, 0.0));
        let b = s.step(&[0.0], &[]).unwrap();
        assert!(close(b.greedy_cost, 1.0 / 6.0 + 2.0 / 3.0), "{b:?}");
    }

    #[test]
    fn rewards_follow_the_mapping() {
        let config =
            RewardConfig { alpha: 2.0, beta: 3.0, horizon: Some(4), mass_epsilon: 0.0, ..Default::default() };
        let mut s = StreamRewarder::new(experts_1d(&[0.0, 10.0]), &config).unwrap();
        let r = s.step(&[1.0], &[]).unwrap();
        let sigma = 3.0 * 4.0 / 1.0;
        assert!(close(r.r_g, 2.0 * (-sigma * r.greedy_cost).exp()));
        assert!(close(r.r_ub, 2.0 * (-sigma * r.lb_cost).exp()));
    }

    #[test]
    fn fig1_greedy_is_worse_than_optimal() {
        // Paper Fig. 1: holes e2 (at 0) and e3 (at 3); agent atoms arrive p2 (at 1) then p3 (at 0).
        // Greedy puts p2 into e2 (its nearest), so p3 must travel to e3: cost (1 + 3)/2 = 2.
        // Optimal sends p2 to e3 and p3 to e2: (2 + 0)/2 = 1.
        let experts = experts_1d(&[0.0, 3.0]);
        let mut s = StreamRewarder::new(Arc::clone(&experts), &exact_mass(2)).unwrap();
        let g: f64 = [1.0, 0.0].iter().map(|&x| s.step(&[x], &[]).unwrap().greedy_cost).sum();
        assert!(close(g, 2.0));
        let exact = crate::exact::exact_emd(&[1.0, 0.0], experts.atoms(), 1).unwrap();
        assert!(close(exact, 1.0));
        assert!(exact < g);
    }

    #[test]
    fn ties_and_duplicated_atoms_go_to_the_lowest_index() {
        // Holes at -1 and +1 tie for an agent at 0; a duplicated hole (5, 5) acts as one of twice the capacity.
        let mut s = StreamRewarder::new(experts_1d(&[-1.0, 1.0, 5.0, 5.0]), &exact_mass(8)).unwrap();
        for _ in 0..2 {
            s.step(&[0.0], &[]).unwrap();
        }
        // Two steps of 1/8 fill hole 0 (capacity 1/4); the third goes to hole 1, same distance.
        assert_eq!(s.capacity[0], 0.0);
        assert!(close(s.capacity[1], 0.25));
        let r = s.step(&[0.0], &[]).unwrap();
        assert!(close(r.greedy_cost, 0.125));
        assert!(close(s.capacity[1], 0.125));
        // At 5, the duplicates take 4 steps in total at zero cost.
        for _ in 0..4 {
            assert_eq!(s.step(&[5.0], &[]).unwrap().greedy_cost, 0.0);
        }
        assert_eq!(s.capacity[2], 0.0);
        assert_eq!(s.capacity[3], 0.0);
    }

    #[test]
    fn more_atoms_than_the_horizon_overflow_to_the_nearest_atom() {
        let mut s = StreamRewarder::new(experts_1d(&[0.0, 4.0]), &exact_mass(2)).unwrap();
        s.step(&[1.0], &[]).unwrap();
        s.step(&[1.0], &[]).unwrap();
        assert_eq!(s.overflow_steps(), 0);
        let r = s.step(&[1.0], &[]).unwrap();
        assert_eq!(s.overflow_steps(), 1);
        assert!(close(r.greedy_cost, 0.5) && close(r.lb_cost, 0.5));
        s.reset();
        assert_eq!((s.steps(), s.overflow_steps()), (0, 0));
        assert!(close(s.remaining_capacity(), 1.0));
    }

    #[test]
    fn pwil_mass_leaves_capacity_after_the_horizon() {
        let config = RewardConfig { horizon: Some(10), ..Default::default() };
        let mut s = StreamRewarder::new(experts_1d(&[0.0, 1.0, 2.0]), &config).unwrap();
        for _ in 0..10 {
            s.step(&[0.5], &[]).unwrap();
        }
        assert!(close(s.remaining_capacity(), 10.0 * 1e-6));
        assert_eq!(s.overflow_steps(), 0);
        // Episode ended early: reset restores everything.
        s.reset();
        s.step(&[0.5], &[]).unwrap();
        assert!(close(s.remaining_capacity(), 1.0 - (0.1 - 1e-6)));
    }

    /// Reference: PWIL's loop written plainly in f64 (sort all open holes by distance).
    fn reference_episode(experts: &ExpertSet, atoms: &[Vec<f64>], mass: f64) -> Vec<(f64, f64)> {
        let n = experts.len();
        let mut capacity = vec![1.0 / n as f64; n];
        let mut open = vec![true; n];
        atoms
            .iter()
            .map(|x| {
                let d: Vec<f64> = (0..n).map(|j| exact_distance(experts.atom(j), x)).collect();
                let lb = mass * d.iter().cloned().fold(f64::INFINITY, f64::min);
                let mut w = mass;
                let mut cost = 0.0;
                while w > 0.0 {
                    let mut best = usize::MAX;
                    for j in 0..n {
                        if open[j] && (best == usize::MAX || d[j] < d[best]) {
                            best = j;
                        }
                    }
                    if w >= capacity[best] {
                        w -= capacity[best];
                        cost += capacity[best] * d[best];
                        capacity[best] = 0.0;
                        open[best] = false;
                    } else {
                        cost += w * d[best];
                        capacity[best] -= w;
                        w = 0.0;
                    }
                }
                (cost, lb)
            })
            .collect()
    }

    #[test]
    fn matches_a_plain_reference_on_random_data_and_bounds_hold() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for case in 0..30 {
            let obs_dim = rng.random_range(1..8);
            let act_dim = rng.random_range(0..4);
            let steps = rng.random_range(5..60);
            let obs: Vec<f32> = (0..steps * obs_dim).map(|_| rng.random_range(-2.0..2.0)).collect();
            let act: Vec<f32> = (0..steps * act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let d = Demonstrations::new(obs_dim, act_dim, obs, act, vec![steps], None).unwrap();
            let config = ExpertConfig { subsample: rng.random_range(1..4), ..Default::default() };
            let experts = Arc::new(ExpertSet::build(&d, &config, case).unwrap());
            let horizon = rng.random_range(3..40);
            let reward = RewardConfig { horizon: Some(horizon), ..Default::default() };
            let mut s = StreamRewarder::new(Arc::clone(&experts), &reward).unwrap();
            let agent: Vec<Vec<f64>> = (0..horizon)
                .map(|_| (0..experts.dim()).map(|_| rng.random_range(-2.0..2.0)).collect())
                .collect();
            let expected = reference_episode(&experts, &agent, s.agent_mass());
            for (x, (g, lb)) in agent.iter().zip(expected) {
                let r = s.step_atom(x).unwrap();
                assert!(close(r.greedy_cost, g), "case {case}: {} vs {g}", r.greedy_cost);
                assert!(close(r.lb_cost, lb), "case {case}");
                assert!(r.lb_cost <= r.greedy_cost && r.r_ub >= r.r_g);
            }
        }
    }

    /// Reference for the open bound, plainly in f64: greedy as PWIL's loop, the rest to the nearest
    /// atom once all are closed; the bound from the nearest atom open before the step, then `min(e_g)`.
    fn reference_open_bound(experts: &ExpertSet, atoms: &[Vec<f64>], mass: f64) -> Vec<(f64, f64)> {
        let n = experts.len();
        let mut capacity = vec![1.0 / n as f64; n];
        atoms
            .iter()
            .map(|x| {
                let d: Vec<f64> = (0..n).map(|j| exact_distance(experts.atom(j), x)).collect();
                let nearest = d.iter().cloned().fold(f64::INFINITY, f64::min);
                let open_min =
                    (0..n).filter(|&j| capacity[j] > 0.0).map(|j| d[j]).fold(f64::INFINITY, f64::min);
                let bound_distance = if open_min.is_finite() { open_min } else { nearest };
                let (mut w, mut cost) = (mass, 0.0);
                while w > 0.0 {
                    let best = (0..n)
                        .filter(|&j| capacity[j] > 0.0)
                        .min_by(|&a, &b| d[a].total_cmp(&d[b]).then(a.cmp(&b)));
                    let Some(best) = best else {
                        cost += w * nearest;
                        break;
                    };
                    let moved = w.min(capacity[best]);
                    cost += moved * d[best];
                    capacity[best] = if w >= capacity[best] { 0.0 } else { capacity[best] - w };
                    w -= moved;
                }
                (cost, (mass * bound_distance).min(cost))
            })
            .collect()
    }

    #[test]
    fn the_open_bound_holds_at_every_step_and_a_held_pose_cannot_farm_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        let (dim, steps) = (5, 60);
        let obs: Vec<f32> = (0..steps * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let d = Demonstrations::new(dim, 0, obs.clone(), vec![], vec![steps], None).unwrap();
        let config = ExpertConfig { subsample: 3, standardize: false, ..Default::default() };
        let experts = Arc::new(ExpertSet::build(&d, &config, 1).unwrap());
        let horizon = 40;
        let pose: Vec<f64> = obs[7 * dim..8 * dim].iter().map(|&v| f64::from(v) + 0.01).collect();
        // Episodes built to farm a bound: a held pose, a jittered one, a drift; the last two run
        // past the horizon, where every atom is used up.
        let held = vec![pose.clone(); horizon];
        let jittered: Vec<Vec<f64>> = (0..horizon + 20)
            .map(|_| pose.iter().map(|v| v + rng.random_range(-0.05..0.05)).collect())
            .collect();
        let drift: Vec<Vec<f64>> =
            (0..horizon * 2).map(|t| pose.iter().map(|v| v + 0.01 * t as f64).collect()).collect();
        let (mut farmed, mut open_pay, mut greedy_pay) = (0.0, 0.0, 0.0);
        for (name, episode) in [("held", &held), ("jittered", &jittered), ("drift", &drift)] {
            let reward =
                |upper_bound| RewardConfig { horizon: Some(horizon), upper_bound, ..Default::default() };
            let mut open =
                StreamRewarder::new(Arc::clone(&experts), &reward(UpperBound::NearestOpen)).unwrap();
            let mut paper = StreamRewarder::new(Arc::clone(&experts), &reward(UpperBound::Nearest)).unwrap();
            let expected = reference_open_bound(&experts, episode, open.agent_mass());
            for (t, (x, (g, lb))) in episode.iter().zip(expected).enumerate() {
                let r = open.step_atom(x).unwrap();
                let p = paper.step_atom(x).unwrap();
                assert!(
                    close(r.greedy_cost, g) && close(r.lb_cost, lb),
                    "{name} step {t}: {r:?} vs ({g}, {lb})"
                );
                assert!(r.lb_cost <= r.greedy_cost && r.r_ub >= r.r_g, "{name} step {t}: eq. 7, {r:?}");
                assert_eq!(r.greedy_cost, p.greedy_cost, "the bound does not change r_g");
                assert!(r.r_ub <= p.r_ub, "{name} step {t}: tighter than the paper's");
                if name == "held" {
                    (farmed, open_pay, greedy_pay) = (farmed + p.r_ub, open_pay + r.r_ub, greedy_pay + r.r_g);
                }
            }
            if name != "held" {
                assert!(open.overflow_steps() > 0, "{name} runs past the horizon");
            }
        }
        // Held still, the paper's bound pays its atom at every step; the open one only until the
        // atom is used up, then the next one's (farther) price, as r_g does.
        assert!(open_pay < 0.5 * farmed, "open {open_pay} against the paper's {farmed}");
        assert!(open_pay >= greedy_pay, "{open_pay} < {greedy_pay}");
    }

    #[test]
    fn near_coincident_atoms_far_from_the_origin_match_the_reference() {
        // Values near 1000 without standardisation, agents within 1e-3 of expert atoms: f32 cannot
        // tell these holes apart, so the choice rests on the f64 re-check.
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (dim, steps) = (6, 40);
        let obs: Vec<f64> = (0..steps * dim).map(|_| 1000.0 + rng.random_range(-0.01..0.01)).collect();
        let d = Demonstrations::<f64>::new(dim, 0, obs.clone(), vec![], vec![steps], None).unwrap();
        let config = ExpertConfig { subsample: 1, standardize: false, ..Default::default() };
        let experts = Arc::new(ExpertSet::build(&d, &config, 0).unwrap());
        let reward = RewardConfig { horizon: Some(60), ..Default::default() };
        let mut s = StreamRewarder::new(Arc::clone(&experts), &reward).unwrap();
        let agent: Vec<Vec<f64>> = (0..60)
            .map(|t| {
                obs[(t % steps) * dim..(t % steps + 1) * dim]
                    .iter()
                    .map(|v| v + rng.random_range(-1e-3..1e-3))
                    .collect()
            })
            .collect();
        let expected = reference_episode(&experts, &agent, s.agent_mass());
        for (x, (g, lb)) in agent.iter().zip(expected) {
            let r = s.step_atom(x).unwrap();
            assert_eq!((r.greedy_cost, r.lb_cost), (g, lb));
        }
    }

    #[test]
    fn huge_finite_inputs_do_not_panic() {
        let mut s = StreamRewarder::new(experts_1d(&[0.0, 1.0, 2.0]), &exact_mass(3)).unwrap();
        for x in [3.0e38f32, -3.0e38, 1.0e30, 0.5] {
            let r = s.step(&[x], &[]).unwrap();
            assert!(r.lb_cost <= r.greedy_cost, "{r:?}");
            assert!(r.r_g >= 0.0 && r.r_ub >= r.r_g);
        }
        assert_eq!(s.overflow_steps(), 1);
    }

    #[test]
    fn portable_and_avx2_scans_agree() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let steps = 77;
        let obs: Vec<f32> = (0..steps * 13).map(|_| rng.random_range(-3.0..3.0)).collect();
        let d = Demonstrations::new(13, 0, obs, vec![], vec![steps], None).unwrap();
        let config = ExpertConfig { subsample: 1, ..Default::default() };
        let experts = ExpertSet::build(&d, &config, 0).unwrap();
        let x: Vec<f64> = (0..13).map(|_| rng.random_range(-3.0..3.0)).collect();
        let mut a = vec![0.0; experts.padded_len()];
        let mut b = vec![0.0; experts.padded_len()];
        squared_distances(&experts, &x, &mut a, false);
        squared_distances(&experts, &x, &mut b, avx2_available());
        for j in experts.len()..experts.padded_len() {
            assert_eq!((a[j], b[j]), (f32::INFINITY, f32::INFINITY));
        }
        for j in 0..experts.len() {
            let exact = exact_distance(experts.atom(j), &x).powi(2);
            assert!((f64::from(a[j]) - exact).abs() < 1e-4 * (1.0 + exact));
            assert!((f64::from(b[j]) - exact).abs() < 1e-4 * (1.0 + exact));
        }
    }

    /// The whole coupling on the portable scan, forced on every machine, gives what the AVX2 one
    /// gives (where the CPU has it; elsewhere both run the portable path).
    #[test]
    fn an_episode_on_the_forced_portable_path_is_rewarded_as_on_the_fast_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (steps, dim) = (120, 11);
        let obs: Vec<f32> = (0..steps * dim).map(|_| rng.random_range(-2.0..2.0)).collect();
        let d = Demonstrations::new(dim, 0, obs, vec![], vec![steps], None).unwrap();
        let experts =
            Arc::new(ExpertSet::build(&d, &ExpertConfig { subsample: 3, ..Default::default() }, 4).unwrap());
        let config = RewardConfig::default().with_task_horizon(60);
        let mut fast = StreamRewarder::new(experts.clone(), &config).unwrap();
        let mut portable = StreamRewarder::new(experts, &config).unwrap();
        portable.use_avx2 = false;
        // More steps than the horizon, so capacity runs out and the overflow path is taken too.
        for t in 0..80 {
            let x: Vec<f64> = (0..dim).map(|_| rng.random_range(-2.5..2.5)).collect();
            assert_eq!(portable.step_atom(&x).unwrap(), fast.step_atom(&x).unwrap(), "step {t}");
        }
        assert!(portable.overflow_steps() > 0);
        assert_eq!(portable.overflow_steps(), fast.overflow_steps());
    }

    #[test]
    fn unrolled_and_general_pairwise_sums_agree_bitwise() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for n in [1, 7, 8, 9, 16, 61, 128, 129, 300] {
            let a: Vec<f64> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
            let b: Vec<f64> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
            let general = pairwise_sum(n, &|i| (a[i] - b[i]) * (a[i] - b[i]));
            assert_eq!(pairwise_sum_of_squares(&a, &b).to_bits(), general.to_bits(), "n = {n}");
        }
    }

    #[test]
    fn bad_steps_are_refused() {
        let unset = RewardConfig::default();
        assert!(matches!(StreamRewarder::new(experts_1d(&[0.0, 1.0]), &unset), Err(RewardError::Config(_))));
        let mut s = StreamRewarder::new(experts_1d(&[0.0, 1.0]), &unset.with_task_horizon(1000)).unwrap();
        assert!(matches!(s.step(&[0.0, 1.0], &[]), Err(RewardError::Dimension { .. })));
        assert!(matches!(s.step(&[f32::INFINITY], &[]), Err(RewardError::NonFinite(_))));
        assert!(matches!(s.step_atom(&[f64::NAN]), Err(RewardError::NonFinite(_))));
        assert_eq!(s.steps(), 0);
    }
}
