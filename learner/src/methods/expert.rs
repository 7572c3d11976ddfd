//! The expert's transitions `(s_t, a_t, s_{t+1}, done)` for the baselines, picked from the
//! demonstrations exactly as the reward server's expert set picks its atoms (the same episodes, the
//! same per-episode subsampling offsets), so every method imitates the same data.
//!
//! Following pillbox (`obs = s[:-1]`, `next_obs = s[1:]`), a picked step needs its successor in the
//! demonstration to be a transition; the final step of an episode has none and is kept only as a
//! BC pair. Unlike pillbox, which marks every episode's end `done`, only an episode shorter than the
//! task's horizon ended by termination: a demonstration that ran to the horizon was cut by the time
//! limit, and TD3 must keep bootstrapping through it.

use cemd_proto::demos::Demonstrations;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::replay::Batch;
use crate::LearnerError;

/// Which steps of the demonstrations to use: `(episode, offset)` per picked episode, every
/// `subsample`-th step from the offset (the expert set's [`cemd_reward_server::ExpertSet`]
/// `episodes()` and `offsets()`).
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    pub episodes: Vec<(usize, usize)>,
    pub subsample: usize,
}

impl Selection {
    /// Every step of every episode.
    pub fn all<T: cemd_proto::demos::Scalar>(demos: &Demonstrations<T>) -> Self {
        Selection { episodes: (0..demos.num_episodes()).map(|e| (e, 0)).collect(), subsample: 1 }
    }

    /// Every step of the episodes the expert set `set` picked (IQ-Learn's authors learn from
    /// whole demonstrations).
    pub fn episodes_of_expert_set(set: &cemd_reward_server::ExpertSet) -> Self {
        Selection { episodes: set.episodes().iter().map(|&e| (e, 0)).collect(), subsample: 1 }
    }

    /// The steps the expert set `set` (built with `subsample`) holds.
    pub fn of_expert_set(set: &cemd_reward_server::ExpertSet, subsample: usize) -> Self {
        Selection {
            episodes: set.episodes().iter().copied().zip(set.offsets().iter().copied()).collect(),
            subsample,
        }
    }
}

/// Expert (s, a) pairs, and the transitions among them, row-major.
#[derive(Debug, Clone)]
pub struct ExpertTransitions {
    obs_dim: usize,
    act_dim: usize,
    /// Every picked step: `[n, obs_dim]`, `[n, act_dim]` (BC's pairs).
    obs: Vec<f32>,
    action: Vec<f32>,
    /// The picked steps that have a successor, as indices into the pairs, with that successor's
    /// observation (`[m, obs_dim]`) and `1 - done`.
    with_next: Vec<usize>,
    next_obs: Vec<f32>,
    not_done: Vec<f32>,
    /// Demonstration episodes picked (AdRIL's `N_E`).
    episodes: usize,
}

impl ExpertTransitions {
    /// The selected steps of `demos`; `horizon` is the task's (an episode this long was truncated).
    pub fn build(
        demos: &Demonstrations,
        selection: &Selection,
        horizon: usize,
    ) -> Result<Self, LearnerError> {
        let (o, a) = (demos.obs_dim, demos.act_dim);
        if selection.subsample == 0 || selection.episodes.is_empty() {
            return Err(LearnerError::Shape("the expert selection picks no step".into()));
        }
        let mut out = ExpertTransitions {
            obs_dim: o,
            act_dim: a,
            obs: Vec::new(),
            action: Vec::new(),
            with_next: Vec::new(),
            next_obs: Vec::new(),
            not_done: Vec::new(),
            episodes: selection.episodes.len(),
        };
        for &(episode, offset) in &selection.episodes {
            if episode >= demos.num_episodes() {
                return Err(LearnerError::Shape(format!(
                    "expert episode {episode} of {} in the demonstrations",
                    demos.num_episodes()
                )));
            }
            let range = demos.episode_range(episode);
            let terminated = range.len() < horizon;
            for t in range.clone().skip(offset).step_by(selection.subsample) {
                let row = out.obs.len() / o;
                out.obs.extend_from_slice(demos.observation(t));
                out.action.extend_from_slice(demos.action(t));
                if t + 1 < range.end {
                    out.with_next.push(row);
                    out.next_obs.extend_from_slice(demos.observation(t + 1));
                    let done = terminated && t + 2 == range.end;
                    out.not_done.push(if done { 0.0 } else { 1.0 });
                }
            }
        }
        if out.obs.is_empty() {
            return Err(LearnerError::Shape("the expert selection picks no step".into()));
        }
        Ok(out)
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Picked (s, a) pairs.
    pub fn num_pairs(&self) -> usize {
        self.obs.len() / self.obs_dim
    }

    /// Picked steps with a successor.
    pub fn num_transitions(&self) -> usize {
        self.with_next.len()
    }

    /// Demonstration episodes they come from.
    pub fn num_episodes(&self) -> usize {
        self.episodes
    }

    /// Observations of every pair, `[num_pairs, obs_dim]`.
    pub fn pair_observations(&self) -> &[f32] {
        &self.obs
    }

    /// Actions of every pair, `[num_pairs, act_dim]`.
    pub fn pair_actions(&self) -> &[f32] {
        &self.action
    }

    /// Appends transition `i` (`< num_transitions`) to `batch` with TD reward `reward`.
    pub fn push_transition(&self, i: usize, reward: f32, batch: &mut Batch) {
        let (o, a) = (self.obs_dim, self.act_dim);
        let row = self.with_next[i];
        batch.push(
            &self.obs[row * o..(row + 1) * o],
            &self.action[row * a..(row + 1) * a],
            &self.next_obs[i * o..(i + 1) * o],
            reward,
            reward,
            self.not_done[i],
        );
    }

    /// Transition `i`'s observation, action and `1 - done`.
    pub fn transition(&self, i: usize) -> (&[f32], &[f32], f32) {
        let (o, a) = (self.obs_dim, self.act_dim);
        let row = self.with_next[i];
        (&self.obs[row * o..(row + 1) * o], &self.action[row * a..(row + 1) * a], self.not_done[i])
    }

    /// Transition `i`'s successor observation.
    pub fn next_observation(&self, i: usize) -> &[f32] {
        &self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// A uniformly drawn transition index; an error when none has a successor.
    pub fn sample_transition(&self, rng: &mut ChaCha8Rng) -> Result<usize, LearnerError> {
        if self.with_next.is_empty() {
            return Err(LearnerError::Method(
                "the expert data holds no transition (every picked step is an episode's last)".into(),
            ));
        }
        Ok(rng.random_range(0..self.with_next.len()))
    }
}

/// Fills `batch` with `agent.0` uniform rows of the agent's replay at reward `agent.1`, then
/// `expert.0` uniform expert transitions at reward `expert.1` (SQIL's and IQ-Learn's minibatches).
pub fn agent_then_expert(
    replay: &crate::replay::ReplayBuffer,
    transitions: &ExpertTransitions,
    rng: &mut ChaCha8Rng,
    agent: (usize, f32),
    expert: (usize, f32),
    batch: &mut Batch,
) -> Result<(), LearnerError> {
    batch.clear();
    for _ in 0..agent.0 {
        let slot = replay.sample_slot(rng)?;
        replay.push_row(slot, agent.1, batch);
    }
    for _ in 0..expert.0 {
        let i = transitions.sample_transition(rng)?;
        transitions.push_transition(i, expert.1, batch);
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Two episodes, 1-D, observation = 10 * episode + step, action = -observation.
    pub(crate) fn demos(lengths: &[usize]) -> Demonstrations {
        let mut obs = Vec::new();
        let mut ends = Vec::new();
        for (e, &len) in lengths.iter().enumerate() {
            obs.extend((0..len).map(|t| (10 * e + t) as f32));
            ends.push(obs.len());
        }
        let actions = obs.iter().map(|v| -v).collect();
        Demonstrations::new(1, 1, obs, actions, ends, None).unwrap()
    }

    #[test]
    fn transitions_pair_each_picked_step_with_its_successor_and_only_a_termination_is_done() {
        // Episode 0 runs to the horizon (5): truncated. Episode 1 ends at 3 < 5: terminated.
        let d = demos(&[5, 3]);
        let all = ExpertTransitions::build(&d, &Selection::all(&d), 5).unwrap();
        assert_eq!(all.num_pairs(), 8);
        assert_eq!(all.num_transitions(), 6, "each episode's last step has no successor");
        let mut b = Batch::default();
        for i in 0..all.num_transitions() {
            all.push_transition(i, 1.0, &mut b);
        }
        assert_eq!(b.obs, vec![0.0, 1.0, 2.0, 3.0, 10.0, 11.0]);
        assert_eq!(b.next_obs, vec![1.0, 2.0, 3.0, 4.0, 11.0, 12.0]);
        assert_eq!(b.obs_action, vec![0.0, -0.0, 1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 10.0, -10.0, 11.0, -11.0]);
        assert_eq!(
            b.not_done,
            vec![1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
            "the terminated episode's last transition"
        );

        // Every 2nd step from offsets 1 and 0: steps 1, 3 of episode 0 and 10, 12 of episode 1.
        let sub = Selection { episodes: vec![(0, 1), (1, 0)], subsample: 2 };
        let picked = ExpertTransitions::build(&d, &sub, 5).unwrap();
        assert_eq!(picked.pair_observations(), &[1.0, 3.0, 10.0, 12.0]);
        assert_eq!(
            (picked.num_transitions(), picked.num_episodes()),
            (3, 2),
            "12 is its episode's last step"
        );
    }
}
