//! SQIL (Reddy et al. 2020), on TD3: every minibatch is half agent replay with its reward
//! overwritten to 0 and half expert transitions with reward 1; termination flags are kept. The rest
//! of the learner (targets, twin critics, actor, Polyak) is TD3 unchanged.
//!
//! SQIL's authors, and pillbox's SQIL that the paper ran, build it on SAC: its analysis needs a soft
//! (entropy-regularised) Q. On TD3 it is a heuristic variant of theirs (RESULTS.md says so).

use rand_chacha::ChaCha8Rng;

use super::expert::ExpertTransitions;
use crate::replay::{Batch, ReplayBuffer};
use crate::LearnerError;

/// The reward of an agent transition.
pub const AGENT_REWARD: f32 = 0.0;
/// The reward of an expert transition.
pub const EXPERT_REWARD: f32 = 1.0;

/// Rows of a minibatch of `size` drawn from the expert: half, rounded down.
pub fn expert_rows(size: usize) -> usize {
    size / 2
}

/// Fills `batch` with `size - size / 2` uniform agent rows (reward 0), then `size / 2` uniform
/// expert rows (reward 1).
pub fn sample(
    replay: &ReplayBuffer,
    expert: &ExpertTransitions,
    rng: &mut ChaCha8Rng,
    size: usize,
    batch: &mut Batch,
) -> Result<(), LearnerError> {
    let from_expert = expert_rows(size);
    super::expert::agent_then_expert(
        replay,
        expert,
        rng,
        (size - from_expert, AGENT_REWARD),
        (from_expert, EXPERT_REWARD),
        batch,
    )
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::methods::expert::tests::demos;
    use crate::methods::expert::Selection;
    use crate::replay::Transition;

    #[test]
    fn half_the_rows_are_agent_replay_at_reward_0_and_half_expert_at_reward_1() {
        // Agent observations are >= 100, expert ones < 100: each row says where it came from.
        let mut replay = ReplayBuffer::new(64, 1, 1);
        for step in 0..40u32 {
            let obs = [100.0 + step as f32];
            replay
                .push(Transition {
                    actor: 0,
                    episode: 0,
                    step,
                    obs: &obs,
                    action: &[0.5],
                    next_obs: &[obs[0] + 1.0],
                    r_g: 7.0,
                    r_ub: 7.0,
                    env_reward: 3.0,
                    terminal: step == 39,
                })
                .unwrap();
        }
        let d = demos(&[6, 4]);
        let expert = ExpertTransitions::build(&d, &Selection::all(&d), 6).unwrap();
        let mut batch = Batch::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for size in [256, 7] {
            sample(&replay, &expert, &mut rng, size, &mut batch).unwrap();
            assert_eq!(batch.size, size);
            let from_expert = batch.obs.iter().filter(|&&o| o < 100.0).count();
            assert_eq!(from_expert, size / 2, "batch of {size}");
            for j in 0..size {
                let (obs, next, reward, not_done) =
                    (batch.obs[j], batch.next_obs[j], batch.reward[j], batch.not_done[j]);
                if obs >= 100.0 {
                    assert_eq!(reward, 0.0, "agent row {j}: the stored rewards are overwritten");
                    assert_eq!(not_done, if obs == 139.0 { 0.0 } else { 1.0 }, "its termination is kept");
                    assert_eq!(batch.obs_action[2 * j + 1], 0.5);
                } else {
                    assert_eq!(reward, 1.0, "expert row {j}");
                    assert_eq!(next, obs + 1.0, "the demonstration's next step");
                    assert_eq!(batch.obs_action[2 * j + 1], -obs, "the demonstration's action");
                    // Episode 1 (10..13) ended before the horizon 6: its last transition is done.
                    assert_eq!(not_done, if obs == 12.0 { 0.0 } else { 1.0 });
                }
            }
        }
        // The agent half comes first: rows 0..size - size/2.
        assert!(batch.obs[..4].iter().all(|&o| o >= 100.0) && batch.obs[4..].iter().all(|&o| o < 100.0));
    }
}
