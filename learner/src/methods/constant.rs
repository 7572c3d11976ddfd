//! A constant TD reward (variant `constant`): every step of the agent's replay is worth the same,
//! whatever it did. On a robot whose episode ends when it falls, the return then counts the steps
//! it stayed up, so this learns survival and nothing of the demonstrations: the control that tells
//! how much of an imitation reward's success on such robots is survival (RESULTS.md, "Why CEMD
//! lost", experiment 5).

use rand_chacha::ChaCha8Rng;

use crate::replay::{Batch, ReplayBuffer, RewardField};
use crate::LearnerError;

/// A uniform minibatch of the agent's replay with TD reward `reward` on every row.
pub fn sample(
    replay: &ReplayBuffer,
    reward: f32,
    rng: &mut ChaCha8Rng,
    size: usize,
    batch: &mut Batch,
) -> Result<(), LearnerError> {
    replay.sample_into(rng, size, RewardField::Env, None, batch)?;
    batch.reward.iter_mut().chain(batch.r_ub.iter_mut()).for_each(|r| *r = reward);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Transition;
    use rand::SeedableRng;

    #[test]
    fn every_row_is_worth_the_constant_and_terminals_stay_terminal() {
        let mut replay = ReplayBuffer::new(8, 1, 1);
        for t in 0..4u32 {
            let obs = [t as f32];
            replay
                .push(Transition {
                    actor: 0,
                    episode: 0,
                    step: t,
                    obs: &obs,
                    action: &[0.0],
                    next_obs: &[t as f32 + 1.0],
                    r_g: -3.0,
                    r_ub: -3.0,
                    env_reward: 100.0 * t as f32,
                    terminal: t == 3,
                })
                .unwrap();
        }
        let mut batch = Batch::default();
        sample(&replay, 5.0, &mut ChaCha8Rng::seed_from_u64(1), 64, &mut batch).unwrap();
        assert_eq!(batch.size, 64);
        assert!(batch.reward.iter().all(|&r| r == 5.0), "{:?}", batch.reward);
        for (o, nd) in batch.obs.iter().zip(&batch.not_done) {
            assert_eq!(*nd, if *o == 3.0 { 0.0 } else { 1.0 }, "the fall ends the return");
        }
        assert!(batch.obs.contains(&3.0) && batch.obs.contains(&0.0));
    }
}
