//! AdRIL (Swamy et al. 2021), on TD3: no discriminator. Every transition carries a tag, and its
//! reward is computed from the tag when it is sampled:
//!
//! - an expert transition: `+1 / N_E` (`N_E`: demonstration episodes);
//! - a learner transition of an earlier iteration: `-1 / N_L` (`N_L`: learner episodes completed so
//!   far; earlier learner data is not discounted further);
//! - a learner transition of the current iteration: 0.
//!
//! An iteration is `iteration_steps` env steps (pillbox: 1250); a learner transition's tag is the
//! iteration it was inserted in, `insertion index / iteration_steps`. Expert transitions live in the
//! same pool as the agent's and a minibatch is uniform over both; the balanced variant instead draws
//! half from each, like SQIL (pillbox's Ant plot uses it). pillbox runs AdRIL on SAC; ours is TD3.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::expert::ExpertTransitions;
use crate::replay::{Batch, ReplayBuffer};
use crate::LearnerError;

/// AdRIL's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdrilConfig {
    /// Env steps per iteration (pillbox: 1250).
    pub iteration_steps: u64,
}

impl Default for AdrilConfig {
    fn default() -> Self {
        AdrilConfig { iteration_steps: 1250 }
    }
}

impl AdrilConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.iteration_steps == 0 {
            return Err("adril.iteration_steps must be at least 1".into());
        }
        Ok(())
    }
}

/// Where a transition came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tag {
    Expert,
    /// A learner transition inserted in this iteration.
    Learner {
        iteration: u64,
    },
}

/// The reward of a transition tagged `tag` while the learner is in iteration `current`, with `n_e`
/// expert episodes and `n_l` learner episodes completed (at least 1 counts: before the first
/// episode ends there is nothing to normalise by).
pub fn reward(tag: Tag, current: u64, n_e: usize, n_l: u64) -> f32 {
    match tag {
        Tag::Expert => 1.0 / n_e.max(1) as f32,
        Tag::Learner { iteration } if iteration < current => -1.0 / n_l.max(1) as f32,
        Tag::Learner { .. } => 0.0,
    }
}

/// The tags and rewards of the learner's replay as it stands.
struct Tagging<'a> {
    replay: &'a ReplayBuffer,
    iteration_steps: u64,
    current: u64,
    n_e: usize,
    n_l: u64,
}

impl<'a> Tagging<'a> {
    fn new(replay: &'a ReplayBuffer, expert: &ExpertTransitions, config: &AdrilConfig) -> Self {
        Tagging {
            replay,
            iteration_steps: config.iteration_steps,
            current: replay.pushed() / config.iteration_steps,
            n_e: expert.num_episodes(),
            n_l: replay.episodes_ended(),
        }
    }

    fn learner_reward(&self, slot: usize) -> f32 {
        let iteration = self.replay.insertion_index(slot) / self.iteration_steps;
        reward(Tag::Learner { iteration }, self.current, self.n_e, self.n_l)
    }

    fn expert_reward(&self) -> f32 {
        reward(Tag::Expert, self.current, self.n_e, self.n_l)
    }
}

/// Fills `batch` with `size` rows: uniform over agent replay and expert transitions together, or
/// (`balanced`) `size - size / 2` agent rows then `size / 2` expert rows.
pub fn sample(
    replay: &ReplayBuffer,
    expert: &ExpertTransitions,
    config: &AdrilConfig,
    balanced: bool,
    rng: &mut ChaCha8Rng,
    size: usize,
    batch: &mut Batch,
) -> Result<(), LearnerError> {
    if replay.is_empty() {
        return Err(crate::ReplayError::Empty.into());
    }
    let tags = Tagging::new(replay, expert, config);
    batch.clear();
    if balanced {
        let from_expert = size / 2;
        for _ in 0..size - from_expert {
            let slot = replay.sample_slot(rng)?;
            replay.push_row(slot, tags.learner_reward(slot), batch);
        }
        for _ in 0..from_expert {
            let i = expert.sample_transition(rng)?;
            expert.push_transition(i, tags.expert_reward(), batch);
        }
    } else {
        let pool = replay.len() + expert.num_transitions();
        for _ in 0..size {
            let i = rng.random_range(0..pool);
            if i < replay.len() {
                replay.push_row(i, tags.learner_reward(i), batch);
            } else {
                expert.push_transition(i - replay.len(), tags.expert_reward(), batch);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::methods::expert::tests::demos;
    use crate::methods::expert::Selection;
    use crate::replay::Transition;

    #[test]
    fn the_reward_by_tag_and_iteration_matches_a_hand_computation() {
        // 5 expert episodes, 8 learner episodes done, in iteration 3.
        assert_eq!(reward(Tag::Expert, 3, 5, 8), 0.2);
        assert_eq!(reward(Tag::Learner { iteration: 0 }, 3, 5, 8), -0.125);
        assert_eq!(reward(Tag::Learner { iteration: 2 }, 3, 5, 8), -0.125, "not discounted by age");
        assert_eq!(reward(Tag::Learner { iteration: 3 }, 3, 5, 8), 0.0, "the current iteration");
        assert_eq!(reward(Tag::Learner { iteration: 0 }, 0, 5, 0), 0.0, "iteration 0: all current");
    }

    /// A replay of `steps` pushes into `capacity` slots, episodes of 10 steps; obs = insertion index.
    fn replay(capacity: usize, steps: u32) -> ReplayBuffer {
        let mut r = ReplayBuffer::new(capacity, 1, 1);
        for i in 0..steps {
            let obs = [1000.0 + i as f32];
            r.push(Transition {
                actor: 0,
                episode: (i / 10) as u64,
                step: i % 10,
                obs: &obs,
                action: &[0.0],
                next_obs: &obs,
                r_g: 9.0,
                r_ub: 9.0,
                env_reward: 9.0,
                terminal: false,
            })
            .unwrap();
            if i % 10 == 9 {
                r.end_episode();
            }
        }
        r
    }

    #[test]
    fn sampled_rewards_follow_each_rows_tag_through_the_ring() {
        let d = demos(&[6, 6, 6, 6]);
        let expert = ExpertTransitions::build(&d, &Selection::all(&d), 6).unwrap();
        let config = AdrilConfig { iteration_steps: 25 };
        // 60 pushes into 40 slots: insertion indices 20..59 are stored; iteration 60 / 25 = 2 is
        // current (indices 50..59), indices 20..49 are of iterations 0 and 1; 6 episodes ended.
        let r = replay(40, 60);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut batch = Batch::default();
        for balanced in [false, true] {
            sample(&r, &expert, &config, balanced, &mut rng, 512, &mut batch).unwrap();
            let (mut agent, mut earlier) = (0, 0);
            for (&obs, &rew) in batch.obs.iter().zip(&batch.reward) {
                if obs >= 1000.0 {
                    agent += 1;
                    let index = obs - 1000.0;
                    assert!((20.0..60.0).contains(&index), "only stored slots: {index}");
                    let expected = if index < 50.0 { -1.0 / 6.0 } else { 0.0 };
                    earlier += (index < 50.0) as usize;
                    assert_eq!(rew, expected, "insertion index {index}");
                } else {
                    assert_eq!(rew, 0.25, "1 / N_E, 4 demonstration episodes");
                }
            }
            assert!(earlier > 0 && earlier < agent, "both kinds of learner rows drawn");
            let expected_agent = if balanced { 256.0 } else { 512.0 * 40.0 / 60.0 };
            assert!(
                (agent as f64 - expected_agent).abs() < if balanced { 0.5 } else { 40.0 },
                "balanced {balanced}: {agent} agent rows of 512 (pool: 40 agent, 20 expert)"
            );
        }
    }
}
