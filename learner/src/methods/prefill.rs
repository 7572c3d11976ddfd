//! PWIL's expert prefill (`prefill_rb_with_demonstrations` in google-research `pwil/trainer.py`):
//! before the first env step, the replay holds `rows` copies of the expert's transitions at the
//! largest reward the EMD mapping pays, `alpha` (`alpha * exp(0)`), so TD3 has something to climb
//! from its first update while its own steps still earn rewards near 0.
//!
//! The transitions are the steps the reward server's expert set holds (the same episodes and
//! offsets), cycled in order until `rows` are stored. One deviation from PWIL: each row's successor
//! is the demonstration's real next state; PWIL pairs a subsampled step with the next subsampled
//! one, `subsample` steps later. Each row is a stream of its own (no n-step walk crosses rows), under
//! an actor id no actor has ([`PREFILL_ACTOR`]). Prefilled rows are not env steps: the rate limiter,
//! the evaluation schedule and the run's length count only the agent's.

use crate::methods::expert::ExpertTransitions;
use crate::replay::{ReplayBuffer, ReplayError, Transition};

/// The actor id of prefilled rows (actors are numbered from 0 by the launcher).
pub const PREFILL_ACTOR: u32 = u32::MAX;

/// Pushes `rows` expert transitions (cycled) into `replay` with `r_g = r_UB = reward`; returns how
/// many it stored (0 when the expert data holds no transition).
pub fn prefill(
    replay: &mut ReplayBuffer,
    expert: &ExpertTransitions,
    rows: usize,
    reward: f32,
) -> Result<usize, ReplayError> {
    let available = expert.num_transitions();
    if available == 0 {
        return Ok(0);
    }
    for row in 0..rows {
        let i = row % available;
        let (obs, action, not_done) = expert.transition(i);
        replay.push(Transition {
            actor: PREFILL_ACTOR,
            episode: row as u64,
            step: 0,
            obs,
            action,
            next_obs: expert.next_observation(i),
            r_g: reward,
            r_ub: reward,
            env_reward: 0.0,
            terminal: not_done == 0.0,
        })?;
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::methods::expert::tests::demos;
    use crate::methods::expert::Selection;
    use crate::replay::RewardField;

    #[test]
    fn the_replay_holds_the_expert_transitions_cycled_at_reward_alpha_with_their_own_successors() {
        // Episode 0 (5 steps) runs to the horizon 5, episode 1 (3 steps) terminates; every 2nd step
        // from offsets 1 and 0: picked 1, 3 (successors 2, 4) and 10, 12 (12 is last: no successor).
        let d = demos(&[5, 3]);
        let selection = Selection { episodes: vec![(0, 1), (1, 0)], subsample: 2 };
        let expert = ExpertTransitions::build(&d, &selection, 5).unwrap();
        let mut replay = ReplayBuffer::new(100, 1, 1);
        assert_eq!(prefill(&mut replay, &expert, 7, 5.0).unwrap(), 7);
        assert_eq!(replay.len(), 7);
        // Transitions in order 1->2, 3->4, 10->11, cycled: rows 0..7 are 1, 3, 10, 1, 3, 10, 1.
        let want_obs = [1.0, 3.0, 10.0, 1.0, 3.0, 10.0, 1.0];
        for (slot, &o) in want_obs.iter().enumerate() {
            let (obs, action, next_obs) = replay.row(slot);
            assert_eq!((obs[0], action[0], next_obs[0]), (o, -o, o + 1.0), "slot {slot}");
            // 10 -> 11 is not the episode's last transition (11 -> 12 is): not terminal.
            assert!(!replay.is_terminal(slot), "slot {slot}");
            assert_eq!(replay.successor(slot), None, "slot {slot}: each row is its own stream");
            let walk = replay.n_step(slot, 6, 0.9, RewardField::Greedy);
            assert_eq!(walk, (5.0, 0.9, slot), "slot {slot}: the n-step walk stops at the row");
        }
    }

    #[test]
    fn a_termination_in_the_demonstrations_is_terminal_in_replay() {
        // Every step of an episode of 3 that ended before the horizon 5: 0->1, 1->2, and 1->2 ends it.
        let d = demos(&[3]);
        let expert = ExpertTransitions::build(&d, &Selection::all(&d), 5).unwrap();
        let mut replay = ReplayBuffer::new(10, 1, 1);
        prefill(&mut replay, &expert, 2, 1.0).unwrap();
        assert_eq!((replay.is_terminal(0), replay.is_terminal(1)), (false, true));
    }
}
