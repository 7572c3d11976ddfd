//! The expert set: demonstration steps turned into standardised atoms (PWIL's scheme).
//!
//! 1. pick `demos_count` episodes after a seeded shuffle (all by default);
//! 2. subsample each every `subsample` steps from its own seeded random offset in `0..subsample`
//!    (for an episode shorter than `subsample`, the offset is drawn in `0..len` so that every picked
//!    episode contributes at least one atom);
//! 3. an atom is `[observation, action]`, or the observation alone in state-only mode;
//! 4. standardise every dimension with the expert atoms' mean and standard deviation (ddof 0); a
//!    dimension that is constant over the expert atoms keeps scale 1 (scikit-learn's guard, which PWIL
//!    inherits); so does one whose std is at most `min_std` (1e-3 by default; PWIL: 0), for the
//!    dimensions a planar robot holds at zero up to the simulator's rounding (std about 1e-7 to
//!    1e-5), which standardising would blow up into the largest of all distances.

use cemd_proto::demos::{Demonstrations, Scalar};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::greedy::pairwise_sum;
use crate::RewardError;

/// How demonstrations become the expert set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExpertConfig {
    /// Number of demonstration episodes to use, drawn by a seeded shuffle; `None` uses all of them.
    pub demos_count: Option<usize>,
    /// Keep every `subsample`-th step of each episode (PWIL: 20, so 1000 steps give 50 atoms); 1 keeps all.
    pub subsample: usize,
    /// Atoms are observations only (the action is ignored), PWIL's `observation_only`.
    pub state_only: bool,
    /// Standardise atoms with the expert atoms' per-dimension mean and std (PWIL does).
    pub standardize: bool,
    /// A dimension whose expert std is at most this is constant (scale 1, not its std). 0: only
    /// scikit-learn's ulp guard (PWIL's, what the paper-lite rows of hopper and halfcheetah ran
    /// with). The shipped planar robots' structurally-zero dimensions have std 3e-6 to 1.4e-5 and
    /// every other dimension at least 9e-3, so the default 1e-3 parts them: standardised, those
    /// rounding-noise dimensions made about 80% of an expert step's distance to its nearest atom,
    /// and 1e-3 lifted CEMD-1 by 0.19 of the expert on both robots (RESULTS.md, experiment 1).
    pub min_std: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self { demos_count: None, subsample: 20, state_only: false, standardize: true, min_std: 1e-3 }
    }
}

impl ExpertConfig {
    /// The settings that do not depend on the demonstrations (`demos_count` does; `build` checks it).
    pub fn check(&self) -> Result<(), RewardError> {
        if self.subsample == 0 {
            return Err(RewardError::Config("subsample must be at least 1".into()));
        }
        if !(self.min_std.is_finite() && self.min_std >= 0.0) {
            return Err(RewardError::Config(format!(
                "min_std {} must be finite and at least 0",
                self.min_std
            )));
        }
        Ok(())
    }
}

/// The pooled expert atoms, in standardised space, with the transform that agent atoms go through.
#[derive(Debug, Clone)]
pub struct ExpertSet {
    obs_dim: usize,
    act_dim: usize,
    state_only: bool,
    /// Atom length: `obs_dim + act_dim`, or `obs_dim` in state-only mode.
    dim: usize,
    /// Number of atoms N.
    len: usize,
    mean: Vec<f64>,
    scale: Vec<f64>,
    /// Standardised atoms, row-major `N x dim`, f64: exact distances.
    atoms: Vec<f64>,
    /// The atoms for the fast f32 scan: centred on `centroid` (distances do not change, f32 keeps
    /// more digits), dimension-major `dim x padded_len`, zero padding.
    atoms_by_dim: Vec<f32>,
    /// Squared norm of each centred scan atom; +inf for padding, so padding is never nearest.
    scan_norms2: Vec<f32>,
    centroid: Vec<f64>,
    padded_len: usize,
    /// Largest |coordinate| and largest norm of any centred atom; bound the scan's rounding error.
    max_abs_coordinate: f64,
    max_norm: f64,
    /// Which demonstration episodes were picked, in pooling order.
    episodes: Vec<usize>,
    /// The subsampling offset drawn for each picked episode.
    offsets: Vec<usize>,
}

/// Lanes of the distance scan; the padded atom count is a multiple of this.
pub(crate) const LANES: usize = 8;

impl ExpertSet {
    /// Builds the expert set from demonstrations; `seed` drives the episode shuffle and the offsets.
    pub fn build<T: Scalar>(
        demos: &Demonstrations<T>,
        config: &ExpertConfig,
        seed: u64,
    ) -> Result<Self, RewardError> {
        config.check()?;
        let available = demos.num_episodes();
        let count = config.demos_count.unwrap_or(available);
        if count == 0 || count > available {
            return Err(RewardError::Config(format!(
                "demos_count {count} is not in 1..={available} (episodes in the demonstrations)"
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut order: Vec<usize> = (0..available).collect();
        order.shuffle(&mut rng);
        order.truncate(count);

        let dim = if config.state_only { demos.obs_dim } else { demos.obs_dim + demos.act_dim };
        let mut raw = Vec::new();
        let mut offsets = Vec::with_capacity(order.len());
        for &episode in &order {
            let steps = demos.episode_range(episode);
            let offset = rng.random_range(0..config.subsample.min(steps.len()));
            offsets.push(offset);
            for t in steps.skip(offset).step_by(config.subsample) {
                raw.extend(demos.observation(t).iter().map(|&v| v.into()));
                if !config.state_only {
                    raw.extend(demos.action(t).iter().map(|&v| v.into()));
                }
            }
        }
        let len = raw.len() / dim;
        let (mean, scale) = if config.standardize {
            mean_and_scale(&raw, dim, config.min_std)
        } else {
            (vec![0.0; dim], vec![1.0; dim])
        };
        let mut set = Self {
            obs_dim: demos.obs_dim,
            act_dim: demos.act_dim,
            state_only: config.state_only,
            dim,
            len,
            mean,
            scale,
            atoms: Vec::new(),
            atoms_by_dim: Vec::new(),
            scan_norms2: Vec::new(),
            centroid: vec![0.0; dim],
            padded_len: len.div_ceil(LANES) * LANES,
            max_abs_coordinate: 0.0,
            max_norm: 0.0,
            episodes: order,
            offsets,
        };
        let mut atoms = raw;
        for atom in atoms.chunks_exact_mut(dim) {
            set.standardize_in_place(atom);
        }
        for atom in atoms.chunks_exact(dim) {
            set.centroid.iter_mut().zip(atom).for_each(|(c, v)| *c += v / len as f64);
        }
        set.atoms_by_dim = vec![0.0; dim * set.padded_len];
        set.scan_norms2 = vec![f32::INFINITY; set.padded_len];
        for (j, atom) in atoms.chunks_exact(dim).enumerate() {
            let mut norm2 = 0.0;
            for (k, (&v, &c)) in atom.iter().zip(&set.centroid).enumerate() {
                let centred = (v - c) as f32;
                set.atoms_by_dim[k * set.padded_len + j] = centred;
                norm2 += f64::from(centred) * f64::from(centred);
                set.max_abs_coordinate = set.max_abs_coordinate.max(f64::from(centred.abs()));
            }
            set.scan_norms2[j] = norm2 as f32;
            set.max_norm = set.max_norm.max(norm2.sqrt());
        }
        set.atoms = atoms;
        tracing::debug!(atoms = len, dim, episodes = ?set.episodes, offsets = ?set.offsets, "expert set built");
        Ok(set)
    }

    /// Number of expert atoms N.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false: a built set has at least one atom.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Atom length (`obs_dim + act_dim`, or `obs_dim` in state-only mode).
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Observation length the set expects.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action length the set expects.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The D in PWIL's `sigma = beta * T / sqrt(D)`: `obs_dim + act_dim`, even in state-only mode.
    pub fn reward_dim(&self) -> usize {
        self.obs_dim + self.act_dim
    }

    /// Whether atoms are observations only.
    pub fn state_only(&self) -> bool {
        self.state_only
    }

    /// Demonstration episodes used, in pooling order.
    pub fn episodes(&self) -> &[usize] {
        &self.episodes
    }

    /// The subsampling offset of each episode in [`Self::episodes`].
    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }

    /// Standardised atom `j` (f64).
    pub fn atom(&self, j: usize) -> &[f64] {
        &self.atoms[j * self.dim..(j + 1) * self.dim]
    }

    /// All standardised atoms, row-major `N x dim`.
    pub fn atoms(&self) -> &[f64] {
        &self.atoms
    }

    /// Per-dimension mean and scale of the standardisation (0 and 1 when it is off).
    pub fn transform(&self) -> (&[f64], &[f64]) {
        (&self.mean, &self.scale)
    }

    pub(crate) fn atoms_by_dim(&self) -> &[f32] {
        &self.atoms_by_dim
    }

    pub(crate) fn padded_len(&self) -> usize {
        self.padded_len
    }

    pub(crate) fn max_abs_coordinate(&self) -> f64 {
        self.max_abs_coordinate
    }

    pub(crate) fn max_norm(&self) -> f64 {
        self.max_norm
    }

    pub(crate) fn scan_norms2(&self) -> &[f32] {
        &self.scan_norms2
    }

    pub(crate) fn centroid(&self) -> &[f64] {
        &self.centroid
    }

    fn standardize_in_place(&self, atom: &mut [f64]) {
        for ((v, m), s) in atom.iter_mut().zip(&self.mean).zip(&self.scale) {
            *v = (*v - m) / s;
        }
    }

    /// Turns one raw `(observation, action)` into a standardised atom, written into `out` (length `dim`).
    /// The action must have `act_dim` values even in state-only mode (where it is ignored).
    pub fn agent_atom<T: Scalar>(&self, obs: &[T], action: &[T], out: &mut [f64]) -> Result<(), RewardError> {
        if obs.len() != self.obs_dim {
            return Err(RewardError::Dimension {
                what: "observation",
                expected: self.obs_dim,
                got: obs.len(),
            });
        }
        if action.len() != self.act_dim {
            return Err(RewardError::Dimension { what: "action", expected: self.act_dim, got: action.len() });
        }
        if let Some(v) = obs.iter().chain(action).map(|&v| v.into()).find(|v: &f64| !v.is_finite()) {
            return Err(RewardError::NonFinite(format!("agent observation/action holds {v}")));
        }
        let parts = if self.state_only { &action[..0] } else { action };
        for (o, &v) in out.iter_mut().zip(obs.iter().chain(parts)) {
            *o = v.into();
        }
        self.standardize_in_place(out);
        Ok(())
    }

    /// Standardised atoms of `steps` agent steps (row-major observations and actions).
    pub fn agent_atoms<T: Scalar>(
        &self,
        obs: &[T],
        actions: &[T],
        steps: usize,
    ) -> Result<Vec<f64>, RewardError> {
        if obs.len() != steps * self.obs_dim || actions.len() != steps * self.act_dim {
            return Err(RewardError::Dimension {
                what: "episode (observations + actions values)",
                expected: steps * (self.obs_dim + self.act_dim),
                got: obs.len() + actions.len(),
            });
        }
        let mut atoms = vec![0.0; steps * self.dim];
        for (t, out) in atoms.chunks_exact_mut(self.dim).enumerate() {
            let o = &obs[t * self.obs_dim..(t + 1) * self.obs_dim];
            let a = &actions[t * self.act_dim..(t + 1) * self.act_dim];
            self.agent_atom(o, a, out)?;
        }
        Ok(atoms)
    }

    /// The paper's "true EMD" (Table 2) of one agent episode against this set: exact optimal
    /// transport between uniform masses, in the standardised space, over all `steps` agent atoms
    /// (the agent episode is not subsampled).
    pub fn exact_emd_of_episode<T: Scalar>(
        &self,
        obs: &[T],
        actions: &[T],
        steps: usize,
    ) -> Result<f64, RewardError> {
        let agent = self.agent_atoms(obs, actions, steps)?;
        Ok(crate::exact::exact_emd(&agent, &self.atoms, self.dim)?)
    }
}

/// Per-dimension mean and std (ddof 0) of row-major atoms; a constant dimension, or one whose std
/// is at most `min_std`, gets scale 1.
/// Sums run in numpy's order (`np.mean(axis=0)`, `np.std(axis=0)`): row by row, except for a single
/// column, which numpy reduces pairwise as a contiguous axis.
fn mean_and_scale(atoms: &[f64], dim: usize, min_std: f64) -> (Vec<f64>, Vec<f64>) {
    let rows = atoms.len() / dim;
    let n = rows as f64;
    let column_sum = |k: usize, term: &dyn Fn(f64) -> f64| {
        if dim == 1 {
            pairwise_sum(rows, &|i| term(atoms[i]))
        } else {
            (0..rows).fold(0.0, |sum, i| sum + term(atoms[i * dim + k]))
        }
    };
    let mean: Vec<f64> = (0..dim).map(|k| column_sum(k, &|v| v) / n).collect();
    let scale = (0..dim)
        .map(|k| {
            let m = mean[k];
            let var = column_sum(k, &|v| (v - m) * (v - m)) / n;
            // A constant column can show a variance of a few ulps of its mean: scikit-learn's bound.
            let constant_bound = (n * m.abs() * f64::EPSILON).powi(2);
            if var <= constant_bound || var.sqrt() <= min_std {
                1.0
            } else {
                var.sqrt()
            }
        })
        .collect();
    (mean, scale)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three episodes of 4, 4 and 2 steps; obs = [t, 10 t], action = [-t] with t the global step.
    pub(crate) fn demos() -> Demonstrations {
        let steps = 10;
        let obs = (0..steps).flat_map(|t| [t as f32, 10.0 * t as f32]).collect();
        let act = (0..steps).map(|t| -(t as f32)).collect();
        Demonstrations::new(2, 1, obs, act, vec![4, 8, 10], None).unwrap()
    }

    #[test]
    fn no_subsampling_keeps_every_step_and_standardises() {
        let config = ExpertConfig { subsample: 1, standardize: true, ..Default::default() };
        let set = ExpertSet::build(&demos(), &config, 7).unwrap();
        assert_eq!(set.len(), 10);
        assert_eq!(set.dim(), 3);
        // Mean 4.5, std sqrt(8.25) for t; every dimension standardises to the same values up to sign.
        let (mean, scale) = set.transform();
        assert!((mean[0] - 4.5).abs() < 1e-12 && (mean[1] - 45.0).abs() < 1e-12);
        assert!((scale[0] - 8.25f64.sqrt()).abs() < 1e-12);
        let col_mean: f64 = (0..10).map(|j| set.atom(j)[2]).sum::<f64>() / 10.0;
        let col_var: f64 = (0..10).map(|j| set.atom(j)[2].powi(2)).sum::<f64>() / 10.0;
        assert!(col_mean.abs() < 1e-12 && (col_var - 1.0).abs() < 1e-12);
    }

    /// Checks that the atoms are, episode by episode, `start + o, start + o + k, ...` with `o < k`.
    fn assert_pwil_subsampling(set: &ExpertSet, d: &Demonstrations, k: usize) -> Vec<usize> {
        let mut offsets = Vec::new();
        let mut j = 0;
        for &e in set.episodes() {
            let range = d.episode_range(e);
            let first = set.atom(j)[0] as usize;
            let offset = first - range.start;
            assert!(offset < k.min(range.len()), "offset {offset} for episode {e}");
            for t in range.clone().skip(offset).step_by(k) {
                assert_eq!(set.atom(j)[0], t as f64);
                assert_eq!(set.atom(j)[2], -(t as f64));
                j += 1;
            }
            offsets.push(offset);
        }
        assert_eq!(j, set.len());
        offsets
    }

    #[test]
    fn subsampling_takes_every_kth_step_from_an_offset_per_episode() {
        let d = demos();
        for k in 1..6 {
            let config = ExpertConfig { subsample: k, standardize: false, ..Default::default() };
            for seed in 0..20 {
                let set = ExpertSet::build(&d, &config, seed).unwrap();
                assert_pwil_subsampling(&set, &d, k);
            }
        }
    }

    #[test]
    fn offsets_are_seeded_and_cover_the_range() {
        let d = demos();
        let config = ExpertConfig { subsample: 4, standardize: false, ..Default::default() };
        let a = ExpertSet::build(&d, &config, 3).unwrap();
        let b = ExpertSet::build(&d, &config, 3).unwrap();
        assert_eq!(a.atoms(), b.atoms());
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..50 {
            let set = ExpertSet::build(&d, &config, seed).unwrap();
            seen.extend(assert_pwil_subsampling(&set, &d, 4));
        }
        assert_eq!(seen.len(), 4, "offsets 0..4 should all occur over 50 seeds: {seen:?}");
    }

    #[test]
    fn demos_count_and_state_only() {
        let config = ExpertConfig {
            demos_count: Some(2),
            subsample: 1,
            state_only: true,
            standardize: false,
            min_std: 0.0,
        };
        let set = ExpertSet::build(&demos(), &config, 1).unwrap();
        assert_eq!(set.episodes().len(), 2);
        assert_eq!(set.dim(), 2);
        assert_eq!(set.reward_dim(), 3);
        let d = demos();
        let expected: usize = set.episodes().iter().map(|&e| d.episode_range(e).len()).sum();
        assert_eq!(set.len(), expected);
        for bad in [Some(0), Some(4)] {
            let config = ExpertConfig { demos_count: bad, ..Default::default() };
            assert!(matches!(ExpertSet::build(&d, &config, 1), Err(RewardError::Config(_))));
        }
        let config = ExpertConfig { subsample: 0, ..Default::default() };
        assert!(matches!(ExpertSet::build(&d, &config, 1), Err(RewardError::Config(_))));
    }

    #[test]
    fn constant_dimension_keeps_scale_one() {
        let obs = vec![3.3f32; 5];
        let act: Vec<f32> = (0..5).map(|t| t as f32).collect();
        let d = Demonstrations::new(1, 1, obs, act, vec![5], None).unwrap();
        let config = ExpertConfig { subsample: 1, ..Default::default() };
        let set = ExpertSet::build(&d, &config, 0).unwrap();
        assert_eq!(set.transform().1[0], 1.0);
        let mut out = [0.0; 2];
        set.agent_atom(&[4.3], &[2.0], &mut out).unwrap();
        assert!((out[0] - 1.0).abs() < 1e-6 && out[1].abs() < 1e-12);
    }

    /// A dimension held at zero up to rounding (values ±1e-6: std 1e-6) is standardised by its std
    /// with PWIL's `min_std = 0`, and constant under the default 1e-3; then an agent at pi there (a
    /// flipped planar robot's roll) sits pi from the expert in that dimension, not pi/1e-6.
    #[test]
    fn a_dimension_whose_std_is_below_min_std_is_constant() {
        let obs: Vec<f32> = (0..6).map(|t| if t % 2 == 0 { 1e-6 } else { -1e-6 }).collect();
        let act: Vec<f32> = (0..6).map(|t| t as f32).collect();
        let d = Demonstrations::new(1, 1, obs, act, vec![6], None).unwrap();
        let pwil = ExpertConfig { subsample: 1, min_std: 0.0, ..Default::default() };
        let plain = ExpertSet::build(&d, &pwil, 0).unwrap();
        let std = plain.transform().1[0];
        assert!((std - 1e-6).abs() < 1e-12, "{std}");
        let config = ExpertConfig { subsample: 1, ..Default::default() };
        assert_eq!(config.min_std, 1e-3);
        let guarded = ExpertSet::build(&d, &config, 0).unwrap();
        assert_eq!(guarded.transform().1[0], 1.0);
        // The action's std (1.7078, from 0..6) is above the bound: still standardised.
        assert!((guarded.transform().1[1] - (35.0f64 / 12.0).sqrt()).abs() < 1e-12);
        let mut out = [0.0; 2];
        guarded.agent_atom(&[std::f32::consts::PI], &[2.5], &mut out).unwrap();
        assert!((out[0] - std::f64::consts::PI).abs() < 1e-6, "{out:?}");
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let config = ExpertConfig { subsample: 1, min_std: bad, ..Default::default() };
            assert!(matches!(ExpertSet::build(&d, &config, 0), Err(RewardError::Config(_))), "{bad}");
        }
    }
    #[test]
    fn agent_atom_refuses_bad_input() {
        let set = ExpertSet::build(&demos(), &ExpertConfig::default(), 0).unwrap();
        let mut out = [0.0; 3];
        assert!(matches!(set.agent_atom(&[1.0], &[1.0], &mut out), Err(RewardError::Dimension { .. })));
        assert!(matches!(set.agent_atom(&[1.0, 2.0], &[], &mut out), Err(RewardError::Dimension { .. })));
        assert!(matches!(set.agent_atom(&[1.0, f32::NAN], &[1.0], &mut out), Err(RewardError::NonFinite(_))));
    }
}
