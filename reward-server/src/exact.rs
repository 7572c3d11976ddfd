//! Exact EMD: optimal transport between uniform masses (the paper's "true EMD", Table 2; what POT's
//! `ot.emd2` computes for uniform weights).
//!
//! With masses `1/M` and `1/N`, scaling by `L = lcm(M, N)` gives integer supplies `L/M` and capacities
//! `L/N`, so the problem is an integral transportation problem. It is solved exactly by successive
//! shortest paths: every augmentation runs Dijkstra, on reduced costs kept non-negative by node
//! potentials, over the dense bipartite graph (forward edges everywhere, backward edges where flow
//! is), and pushes the bottleneck amount. Each augmentation empties a supply, fills a capacity or
//! clears a backward edge, so the flows stay integral and the result is optimal; costs are f64.
//! The smaller side is put on the columns, so each Dijkstra step costs one pass over few columns.

use crate::greedy::exact_distance;

/// Refused exact-EMD input.
#[derive(Debug, thiserror::Error)]
pub enum EmdError {
    #[error("exact EMD needs at least one atom on each side (got {agent} agent and {expert} expert atoms)")]
    Empty { agent: usize, expert: usize },
    #[error("atom buffer of {len} values is not a whole number of atoms of dimension {dim}")]
    Ragged { len: usize, dim: usize },
    #[error("cost matrix has {len} entries, expected {rows} x {cols}")]
    CostShape { len: usize, rows: usize, cols: usize },
    #[error("non-finite or negative cost {value} at ({row}, {col})")]
    BadCost { row: usize, col: usize, value: f64 },
}

/// An optimal coupling and its cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Transport {
    /// The EMD: `sum_ij mass_ij * cost_ij`.
    pub value: f64,
    /// Non-zero entries `(agent i, expert j, mass)`; row sums are `1/M`, column sums `1/N`.
    pub coupling: Vec<(usize, usize, f64)>,
}

/// Exact EMD between uniform masses over `agent` (M atoms) and `expert` (N atoms), Euclidean cost.
/// Both are row-major with `dim` values per atom.
pub fn exact_emd(agent: &[f64], expert: &[f64], dim: usize) -> Result<f64, EmdError> {
    Ok(exact_transport(agent, expert, dim)?.value)
}

/// Like [`exact_emd`], and also returns the coupling.
pub fn exact_transport(agent: &[f64], expert: &[f64], dim: usize) -> Result<Transport, EmdError> {
    for len in [agent.len(), expert.len()] {
        if dim == 0 || len % dim != 0 {
            return Err(EmdError::Ragged { len, dim });
        }
    }
    let (m, n) = (agent.len() / dim, expert.len() / dim);
    let mut cost = Vec::with_capacity(m * n);
    for a in agent.chunks_exact(dim) {
        cost.extend(expert.chunks_exact(dim).map(|b| exact_distance(a, b)));
    }
    transport_uniform(&cost, m, n)
}

/// Optimal transport between uniform masses `1/rows` and `1/cols` for a row-major cost matrix.
pub fn transport_uniform(cost: &[f64], rows: usize, cols: usize) -> Result<Transport, EmdError> {
    if rows == 0 || cols == 0 {
        return Err(EmdError::Empty { agent: rows, expert: cols });
    }
    if cost.len() != rows * cols {
        return Err(EmdError::CostShape { len: cost.len(), rows, cols });
    }
    if let Some(i) = cost.iter().position(|c| !c.is_finite() || *c < 0.0) {
        return Err(EmdError::BadCost { row: i / cols, col: i % cols, value: cost[i] });
    }
    // Few columns make every Dijkstra step cheap: transpose when the agent side is the smaller one.
    if rows < cols {
        let mut transposed = vec![0.0; cost.len()];
        for i in 0..rows {
            for j in 0..cols {
                transposed[j * rows + i] = cost[i * cols + j];
            }
        }
        let mut t = Solver::new(&transposed, cols, rows).solve();
        t.coupling.iter_mut().for_each(|e| *e = (e.1, e.0, e.2));
        t.coupling.sort_by_key(|e| (e.0, e.1));
        return Ok(t);
    }
    Ok(Solver::new(cost, rows, cols).solve())
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Successive-shortest-path state. Reduced cost of row i -> column j: `c_ij + row_pot_i - col_pot_j`.
struct Solver<'a> {
    cost: &'a [f64],
    rows: usize,
    cols: usize,
    total: u64,
    row_left: Vec<u64>,
    col_left: Vec<u64>,
    row_pot: Vec<f64>,
    col_pot: Vec<f64>,
    /// Per column, the rows with positive flow into it and the amount.
    flows: Vec<Vec<(usize, u64)>>,
    // Dijkstra scratch. A settled column's tentative distance is -inf, so relaxations skip it
    // without a branch; its settled distance lives in `done_cols`.
    col_dist: Vec<f64>,
    col_pred: Vec<u32>,
    row_dist: Vec<f64>,
    row_pred: Vec<usize>,
    row_seen: Vec<bool>,
    done_cols: Vec<(usize, f64)>,
    seen_rows: Vec<usize>,
}

impl<'a> Solver<'a> {
    fn new(cost: &'a [f64], rows: usize, cols: usize) -> Self {
        let total = rows as u64 / gcd(rows as u64, cols as u64) * cols as u64;
        // Column potentials start at each column's minimum cost: all reduced costs are >= 0.
        let mut col_pot = vec![f64::INFINITY; cols];
        for row in cost.chunks_exact(cols) {
            col_pot.iter_mut().zip(row).for_each(|(p, &c)| *p = p.min(c));
        }
        Self {
            cost,
            rows,
            cols,
            total,
            row_left: vec![total / rows as u64; rows],
            col_left: vec![total / cols as u64; cols],
            row_pot: vec![0.0; rows],
            col_pot,
            flows: vec![Vec::new(); cols],
            col_dist: vec![0.0; cols],
            col_pred: vec![0; cols],
            row_dist: vec![0.0; rows],
            row_pred: vec![0; rows],
            row_seen: vec![false; rows],
            done_cols: Vec::new(),
            seen_rows: Vec::new(),
        }
    }

    fn solve(self) -> Transport {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the running CPU reports AVX2.
            return unsafe { self.solve_avx2() };
        }
        self.solve_body()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn solve_avx2(self) -> Transport {
        self.solve_body()
    }

    #[inline(always)]
    fn solve_body(mut self) -> Transport {
        for source in 0..self.rows {
            while self.row_left[source] > 0 {
                let sink = self.shortest_path(source);
                self.augment(source, sink);
            }
        }
        let scale = self.total as f64;
        let mut value = 0.0;
        let mut coupling = Vec::new();
        for (j, column) in self.flows.iter().enumerate() {
            for &(i, amount) in column {
                value += amount as f64 * self.cost[i * self.cols + j];
                coupling.push((i, j, amount as f64 / scale));
            }
        }
        coupling.sort_by_key(|e| (e.0, e.1));
        Transport { value: value / scale, coupling }
    }

    /// Scans row `i` reached at distance `dist`: relaxes its forward edges to unsettled columns.
    #[inline(always)]
    fn scan_row(&mut self, i: usize, dist: f64) {
        let base = dist + self.row_pot[i];
        let row = &self.cost[i * self.cols..(i + 1) * self.cols];
        let label = i as u32;
        let columns = row.iter().zip(&self.col_pot);
        for ((&c, &pot), (best, pred)) in columns.zip(self.col_dist.iter_mut().zip(self.col_pred.iter_mut()))
        {
            let d = base + c - pot;
            let shorter = d < *best;
            *best = if shorter { d } else { *best };
            *pred = if shorter { label } else { *pred };
        }
    }

    /// The unsettled column with the smallest tentative distance (lowest index on ties).
    #[inline(always)]
    fn closest_column(&self) -> (usize, f64) {
        const W: usize = 4;
        let mut min = [f64::INFINITY; W];
        let mut index = [usize::MAX; W];
        let chunks = self.col_dist.chunks_exact(W);
        let tail = chunks.remainder();
        for (c, d) in chunks.enumerate() {
            for l in 0..W {
                let v = if d[l] == f64::NEG_INFINITY { f64::INFINITY } else { d[l] };
                let lower = v < min[l];
                min[l] = if lower { v } else { min[l] };
                index[l] = if lower { c * W + l } else { index[l] };
            }
        }
        let mut best = (usize::MAX, f64::INFINITY);
        for l in 0..W {
            if index[l] != usize::MAX && (min[l] < best.1 || (min[l] == best.1 && index[l] < best.0)) {
                best = (index[l], min[l]);
            }
        }
        let offset = self.cols - tail.len();
        for (k, &d) in tail.iter().enumerate() {
            if d != f64::NEG_INFINITY && (d < best.1 || best.0 == usize::MAX) {
                best = (offset + k, d);
            }
        }
        if best.0 == usize::MAX {
            // Every reachable distance is +inf only if costs overflowed; take any unsettled column.
            let j = self.col_dist.iter().position(|&d| d != f64::NEG_INFINITY).unwrap_or(0);
            best = (j, self.col_dist[j]);
        }
        best
    }

    /// Dijkstra from row `source` to the nearest column with capacity left; updates the potentials.
    #[inline(always)]
    fn shortest_path(&mut self, source: usize) -> usize {
        self.col_dist.iter_mut().for_each(|d| *d = f64::INFINITY);
        self.row_seen[source] = true;
        self.row_dist[source] = 0.0;
        self.seen_rows.push(source);
        self.scan_row(source, 0.0);
        let (sink, delta) = loop {
            let (j, dist) = self.closest_column();
            if self.col_left[j] > 0 {
                break (j, dist);
            }
            self.col_dist[j] = f64::NEG_INFINITY;
            self.done_cols.push((j, dist));
            for k in 0..self.flows[j].len() {
                let i = self.flows[j][k].0;
                if !self.row_seen[i] {
                    self.row_seen[i] = true;
                    self.row_dist[i] = dist;
                    self.row_pred[i] = j;
                    self.seen_rows.push(i);
                    self.scan_row(i, dist);
                }
            }
        };
        // Johnson's update, shifted by -delta so that only the nodes settled before the sink move.
        for &(j, dist) in &self.done_cols {
            self.col_pot[j] += dist - delta;
        }
        for &i in &self.seen_rows {
            self.row_pot[i] += self.row_dist[i] - delta;
            self.row_seen[i] = false;
        }
        self.done_cols.clear();
        self.seen_rows.clear();
        sink
    }

    #[inline(always)]
    fn flow_index(&self, row: usize, col: usize) -> usize {
        self.flows[col].iter().position(|&(i, _)| i == row).unwrap_or(usize::MAX)
    }

    /// Pushes the bottleneck amount along the path found to `sink`.
    #[inline(always)]
    fn augment(&mut self, source: usize, sink: usize) {
        let mut amount = self.row_left[source].min(self.col_left[sink]);
        let mut col = sink;
        loop {
            let row = self.col_pred[col] as usize;
            if row == source {
                break;
            }
            let back = self.row_pred[row];
            amount = amount.min(self.flows[back][self.flow_index(row, back)].1);
            col = back;
        }
        let mut col = sink;
        loop {
            let row = self.col_pred[col] as usize;
            match self.flow_index(row, col) {
                usize::MAX => self.flows[col].push((row, amount)),
                k => self.flows[col][k].1 += amount,
            }
            if row == source {
                break;
            }
            let back = self.row_pred[row];
            let k = self.flow_index(row, back);
            self.flows[back][k].1 -= amount;
            if self.flows[back][k].1 == 0 {
                self.flows[back].swap_remove(k);
            }
            col = back;
        }
        self.row_left[source] -= amount;
        self.col_left[sink] -= amount;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-10 * (1.0 + a.abs().max(b.abs()))
    }

    /// Brute force for tiny square cases: the best permutation (optimal for equal uniform masses).
    fn best_permutation(cost: &[f64], n: usize) -> f64 {
        fn go(cost: &[f64], n: usize, i: usize, used: &mut Vec<bool>, acc: f64, best: &mut f64) {
            if i == n {
                *best = best.min(acc);
                return;
            }
            for j in 0..n {
                if !used[j] {
                    used[j] = true;
                    go(cost, n, i + 1, used, acc + cost[i * n + j], best);
                    used[j] = false;
                }
            }
        }
        let mut best = f64::INFINITY;
        go(cost, n, 0, &mut vec![false; n], 0.0, &mut best);
        best / n as f64
    }

    fn check_marginals(t: &Transport, m: usize, n: usize) {
        let mut rows = vec![0.0; m];
        let mut cols = vec![0.0; n];
        for &(i, j, w) in &t.coupling {
            assert!(w > 0.0);
            rows[i] += w;
            cols[j] += w;
        }
        assert!(rows.iter().all(|&r| close(r, 1.0 / m as f64)), "{rows:?}");
        assert!(cols.iter().all(|&c| close(c, 1.0 / n as f64)), "{cols:?}");
    }

    #[test]
    fn hand_computed_cases() {
        // 1-D: agent {0, 1}, expert {0.5}: every unit goes 0.5.
        assert!(close(exact_emd(&[0.0, 1.0], &[0.5], 1).unwrap(), 0.5));
        // Agent {0, 1, 2, 3}, expert {0, 3}: halves of mass 1/4 each: (0 + 1 + 1 + 0) / 4.
        assert!(close(exact_emd(&[0.0, 1.0, 2.0, 3.0], &[0.0, 3.0], 1).unwrap(), 0.5));
        // 2-D, M = 2, N = 3: agent {(0,0), (3,0)}, expert {(0,0), (1,0), (3,0)}, masses 1/2 and 1/3.
        // Optimal: (0,0) -> (0,0) 1/3, (0,0) -> (1,0) 1/6, (3,0) -> (1,0) 1/6, (3,0) -> (3,0) 1/3.
        let t = exact_transport(&[0.0, 0.0, 3.0, 0.0], &[0.0, 0.0, 1.0, 0.0, 3.0, 0.0], 2).unwrap();
        assert!(close(t.value, 1.0 / 6.0 + 2.0 / 6.0), "{t:?}");
        check_marginals(&t, 2, 3);
    }

    #[test]
    fn zero_for_identical_sets_symmetric_and_permutation_invariant() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let dim = 5;
        let a: Vec<f64> = (0..40 * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f64> = (0..15 * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        assert!(exact_emd(&a, &a, dim).unwrap().abs() < 1e-12);
        let ab = exact_emd(&a, &b, dim).unwrap();
        let ba = exact_emd(&b, &a, dim).unwrap();
        assert!(close(ab, ba), "{ab} vs {ba}");
        let mut rows: Vec<&[f64]> = a.chunks(dim).collect();
        rows.reverse();
        rows.swap(3, 17);
        let permuted: Vec<f64> = rows.concat();
        assert!(close(exact_emd(&permuted, &b, dim).unwrap(), ab));
        // Duplicating every atom keeps the uniform distribution, hence the EMD.
        let doubled: Vec<f64> = a.chunks(dim).flat_map(|r| [r, r]).flatten().copied().collect();
        assert!(close(exact_emd(&doubled, &b, dim).unwrap(), ab));
    }

    #[test]
    fn matches_brute_force_on_small_square_cases_with_ties() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for case in 0..200 {
            let n = rng.random_range(1..7);
            // Small integer grid: many ties and duplicated atoms.
            let a: Vec<f64> = (0..n * 2).map(|_| rng.random_range(0..3) as f64).collect();
            let b: Vec<f64> = (0..n * 2).map(|_| rng.random_range(0..3) as f64).collect();
            let t = exact_transport(&a, &b, 2).unwrap();
            let mut cost = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    cost[i * n + j] = exact_distance(&a[i * 2..i * 2 + 2], &b[j * 2..j * 2 + 2]);
                }
            }
            assert!(close(t.value, best_permutation(&cost, n)), "case {case}");
            check_marginals(&t, n, n);
        }
    }

    #[test]
    fn unbalanced_sizes_are_optimal_against_replication() {
        // M atoms vs N atoms equals the L x L assignment of atoms replicated L/M and L/N times.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for (m, n) in [(2, 3), (3, 2), (5, 1), (1, 4), (2, 4), (8, 4), (4, 8), (8, 2)] {
            let a: Vec<f64> = (0..m).map(|_| rng.random_range(-2.0..2.0)).collect();
            let b: Vec<f64> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
            let l = m / gcd(m as u64, n as u64) as usize * n;
            let ra: Vec<f64> = a.iter().flat_map(|&x| std::iter::repeat_n(x, l / m)).collect();
            let rb: Vec<f64> = b.iter().flat_map(|&x| std::iter::repeat_n(x, l / n)).collect();
            let mut cost = vec![0.0; l * l];
            for i in 0..l {
                for j in 0..l {
                    cost[i * l + j] = (ra[i] - rb[j]).abs();
                }
            }
            let t = exact_transport(&a, &b, 1).unwrap();
            assert!(close(t.value, best_permutation(&cost, l)), "{m}x{n}: {}", t.value);
            check_marginals(&t, m, n);
        }
    }

    #[test]
    fn one_dimensional_cases_match_the_quantile_formula() {
        // In 1-D the optimal cost between uniform measures is the integral of |F^-1 - G^-1|.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..20 {
            let m = rng.random_range(1..40);
            let n = rng.random_range(1..40);
            let mut a: Vec<f64> = (0..m).map(|_| rng.random_range(-5.0..5.0)).collect();
            let mut b: Vec<f64> = (0..n).map(|_| rng.random_range(-5.0..5.0)).collect();
            let value = exact_emd(&a, &b, 1).unwrap();
            a.sort_by(f64::total_cmp);
            b.sort_by(f64::total_cmp);
            let l = m / gcd(m as u64, n as u64) as usize * n;
            let quantile: f64 =
                (0..l).map(|k| (a[k / (l / m)] - b[k / (l / n)]).abs()).sum::<f64>() / l as f64;
            assert!(close(value, quantile), "{m}x{n}: {value} vs {quantile}");
        }
    }

    #[test]
    fn bad_input_is_refused() {
        assert!(matches!(exact_emd(&[], &[1.0], 1), Err(EmdError::Empty { .. })));
        assert!(matches!(exact_emd(&[1.0, 2.0, 3.0], &[1.0, 2.0], 2), Err(EmdError::Ragged { .. })));
        assert!(matches!(exact_emd(&[1.0], &[1.0], 0), Err(EmdError::Ragged { .. })));
        assert!(matches!(transport_uniform(&[0.0, f64::NAN], 1, 2), Err(EmdError::BadCost { .. })));
        assert!(matches!(transport_uniform(&[0.0], 1, 2), Err(EmdError::CostShape { .. })));
    }
}
