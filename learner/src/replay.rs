//! Replay: a preallocated struct-of-arrays ring buffer whose slots can be followed along their
//! episode, so that n-step targets are formed along stored trajectories.
//!
//! Many actors insert concurrently, so consecutive slots are not one episode. Every transition carries
//! its stream identity `(actor, episode)` and its `step` within the episode; when step `t + 1` of a
//! stream arrives right after step `t` was stored, slot(t) gets a link to slot(t + 1). A link is only
//! followed after checking that the linked slot still holds the same stream at step `t + 1`, so a
//! slot overwritten by the ring is never read across.

use std::collections::HashMap;

mod snapshot;
pub use snapshot::SnapshotError;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Why a transition was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ReplayError {
    #[error("{what} has length {found}, the replay buffer expects {expected}")]
    WrongLength { what: &'static str, found: usize, expected: usize },
    #[error("transition {what} holds a non-finite value")]
    NonFinite { what: &'static str },
    #[error("cannot sample from an empty replay buffer")]
    Empty,
}

/// One environment step, as the reward server delivers it.
#[derive(Debug, Clone, Copy)]
pub struct Transition<'a> {
    pub actor: u32,
    pub episode: u64,
    /// Index of this step within its episode (0 for the first).
    pub step: u32,
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub next_obs: &'a [f32],
    /// Greedy-coupling reward.
    pub r_g: f32,
    /// Upper-bound reward (lower-bound EMD).
    pub r_ub: f32,
    /// The environment's own reward.
    pub env_reward: f32,
    /// A true end of the episode (not a time-limit truncation).
    pub terminal: bool,
}

/// Which stored reward drives the TD targets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RewardField {
    Greedy,
    Env,
}

const NO_LINK: u32 = u32::MAX;

/// The ring buffer.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    len: usize,
    /// The slot the next push writes.
    cursor: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    next_obs: Vec<f32>,
    r_g: Vec<f32>,
    r_ub: Vec<f32>,
    env_reward: Vec<f32>,
    terminal: Vec<bool>,
    actor: Vec<u32>,
    episode: Vec<u64>,
    step: Vec<u32>,
    /// The slot holding the next step of this slot's episode, or `NO_LINK`.
    next_slot: Vec<u32>,
    /// The slot of the last stored step of every open stream.
    last_slot: HashMap<(u32, u64), u32>,
    /// Transitions pushed since the buffer was made (what the ring has overwritten included): the
    /// insertion index of every slot follows from it and the cursor (AdRIL's iteration tags).
    pushed: u64,
    /// Training episodes whose end was reported ([`ReplayBuffer::end_episode`]): AdRIL's `N_L`.
    episodes_ended: u64,
}

/// The sampled rows of one minibatch, laid out row-major for the networks.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    pub size: usize,
    /// `[size, obs_dim + act_dim]`: observation then action, the critic's input.
    pub obs_action: Vec<f32>,
    /// `[size, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[size, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// The TD reward (r_g or the env reward, per [`RewardField`]).
    pub reward: Vec<f32>,
    pub r_ub: Vec<f32>,
    /// `1 - terminal`.
    pub not_done: Vec<f32>,
    /// n-step lower bound, when requested: discounted reward sum along the trajectory,
    pub lb_return: Vec<f32>,
    /// the discount of its bootstrap (`gamma^k`, 0 after a terminal),
    pub lb_discount: Vec<f32>,
    /// and the observation it bootstraps from (`[size, obs_dim]`).
    pub lb_obs: Vec<f32>,
    /// DAC's absorbing-state rows (empty for every other method): the next state is absorbing (its
    /// next action is 0), and the row is the absorbing state's own loop (no actor loss).
    pub next_absorbing: Vec<bool>,
    pub absorbing: Vec<bool>,
}

impl Batch {
    /// Empties every column (keeping their allocations).
    pub fn clear(&mut self) {
        self.size = 0;
        for v in [
            &mut self.obs_action,
            &mut self.obs,
            &mut self.next_obs,
            &mut self.reward,
            &mut self.r_ub,
            &mut self.not_done,
            &mut self.lb_return,
            &mut self.lb_discount,
            &mut self.lb_obs,
        ] {
            v.clear();
        }
        self.next_absorbing.clear();
        self.absorbing.clear();
    }

    /// Appends one row (no n-step pieces).
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        reward: f32,
        r_ub: f32,
        not_done: f32,
    ) {
        self.obs_action.extend_from_slice(obs);
        self.obs_action.extend_from_slice(action);
        self.obs.extend_from_slice(obs);
        self.next_obs.extend_from_slice(next_obs);
        self.reward.push(reward);
        self.r_ub.push(r_ub);
        self.not_done.push(not_done);
        self.size += 1;
    }
}

impl ReplayBuffer {
    /// Preallocates every column for `capacity` transitions.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        let capacity = capacity.clamp(1, NO_LINK as usize - 1);
        Self {
            capacity,
            obs_dim,
            act_dim,
            len: 0,
            cursor: 0,
            obs: vec![0.0; capacity * obs_dim],
            action: vec![0.0; capacity * act_dim],
            next_obs: vec![0.0; capacity * obs_dim],
            r_g: vec![0.0; capacity],
            r_ub: vec![0.0; capacity],
            env_reward: vec![0.0; capacity],
            terminal: vec![false; capacity],
            actor: vec![0; capacity],
            episode: vec![0; capacity],
            step: vec![0; capacity],
            next_slot: vec![NO_LINK; capacity],
            last_slot: HashMap::new(),
            pushed: 0,
            episodes_ended: 0,
        }
    }

    /// Transitions pushed so far, including those the ring has since overwritten.
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// The insertion index (0 for the first push ever) of the transition in `slot` (`< len`).
    pub fn insertion_index(&self, slot: usize) -> u64 {
        // The newest sits just before the cursor; the others count back from it around the ring.
        let back = (self.cursor + self.capacity - 1 - slot) % self.capacity;
        self.pushed - 1 - back as u64
    }

    /// Counts the end of one training episode (a termination or a time limit): the intake reports
    /// it after storing the episode's last step.
    pub fn end_episode(&mut self) {
        self.episodes_ended += 1;
    }

    /// Training episodes whose end was reported so far.
    pub fn episodes_ended(&self) -> u64 {
        self.episodes_ended
    }

    /// A uniformly drawn occupied slot.
    pub fn sample_slot(&self, rng: &mut ChaCha8Rng) -> Result<usize, ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::Empty);
        }
        Ok(rng.random_range(0..self.len))
    }

    /// Appends the transition in `slot` to `batch` with TD reward `reward` (its own `r_ub` and
    /// terminal flag), without the n-step pieces.
    pub fn push_row(&self, slot: usize, reward: f32, batch: &mut Batch) {
        let (o, a) = (self.obs_dim, self.act_dim);
        batch.push(
            &self.obs[slot * o..(slot + 1) * o],
            &self.action[slot * a..(slot + 1) * a],
            &self.next_obs[slot * o..(slot + 1) * o],
            reward,
            self.r_ub[slot],
            if self.terminal[slot] { 0.0 } else { 1.0 },
        );
    }

    /// The observation, action and next observation in `slot`.
    pub fn row(&self, slot: usize) -> (&[f32], &[f32], &[f32]) {
        let (o, a) = (self.obs_dim, self.act_dim);
        (
            &self.obs[slot * o..(slot + 1) * o],
            &self.action[slot * a..(slot + 1) * a],
            &self.next_obs[slot * o..(slot + 1) * o],
        )
    }

    /// Whether `slot` holds a true termination.
    pub fn is_terminal(&self, slot: usize) -> bool {
        self.terminal[slot]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Stores one transition (overwriting the oldest when full) and links it to its predecessor.
    pub fn push(&mut self, t: Transition<'_>) -> Result<(), ReplayError> {
        let check = |what, v: &[f32], expected| {
            if v.len() != expected {
                Err(ReplayError::WrongLength { what, found: v.len(), expected })
            } else if v.iter().any(|x| !x.is_finite()) {
                Err(ReplayError::NonFinite { what })
            } else {
                Ok(())
            }
        };
        check("obs", t.obs, self.obs_dim)?;
        check("action", t.action, self.act_dim)?;
        check("next_obs", t.next_obs, self.obs_dim)?;
        check("rewards", &[t.r_g, t.r_ub, t.env_reward], 3)?;

        let slot = self.cursor;
        if self.len == self.capacity {
            // The old occupant leaves: forget it as the tail of its stream.
            let old = (self.actor[slot], self.episode[slot]);
            if self.last_slot.get(&old) == Some(&(slot as u32)) {
                self.last_slot.remove(&old);
            }
        }
        let (o, a) = (self.obs_dim, self.act_dim);
        self.obs[slot * o..(slot + 1) * o].copy_from_slice(t.obs);
        self.action[slot * a..(slot + 1) * a].copy_from_slice(t.action);
        self.next_obs[slot * o..(slot + 1) * o].copy_from_slice(t.next_obs);
        self.r_g[slot] = t.r_g;
        self.r_ub[slot] = t.r_ub;
        self.env_reward[slot] = t.env_reward;
        self.terminal[slot] = t.terminal;
        self.actor[slot] = t.actor;
        self.episode[slot] = t.episode;
        self.step[slot] = t.step;
        self.next_slot[slot] = NO_LINK;

        let stream = (t.actor, t.episode);
        if let Some(&prev) = self.last_slot.get(&stream) {
            let p = prev as usize;
            if p != slot && self.holds(p, stream, t.step.wrapping_sub(1)) && t.step > 0 {
                self.next_slot[p] = slot as u32;
            }
        }
        if t.terminal {
            self.last_slot.remove(&stream);
        } else {
            self.last_slot.insert(stream, slot as u32);
        }

        self.cursor = (self.cursor + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.pushed += 1;
        Ok(())
    }

    fn holds(&self, slot: usize, stream: (u32, u64), step: u32) -> bool {
        self.actor[slot] == stream.0 && self.episode[slot] == stream.1 && self.step[slot] == step
    }

    /// The slot of the next step of `slot`'s episode, if it is still stored.
    pub fn successor(&self, slot: usize) -> Option<usize> {
        let next = self.next_slot[slot];
        if next == NO_LINK {
            return None;
        }
        let next = next as usize;
        let stream = (self.actor[slot], self.episode[slot]);
        self.holds(next, stream, self.step[slot].wrapping_add(1)).then_some(next)
    }

    fn reward(&self, slot: usize, field: RewardField) -> f32 {
        match field {
            RewardField::Greedy => self.r_g[slot],
            RewardField::Env => self.env_reward[slot],
        }
    }

    /// The n-step lower-bound target's pieces for `slot`: `(sum_{i<k} gamma^i r_{t+i}, discount, bootstrap slot)`.
    ///
    /// The walk follows the episode for up to `n` steps and stops early at a terminal (discount 0,
    /// no bootstrap) or where the stored trajectory ends (a time-limit truncation, a step not yet
    /// arrived, or an overwritten slot): then it bootstraps from the last available `next_obs` with
    /// `gamma^k`, k the number of rewards summed. The bootstrap observation is `next_obs` of the
    /// returned slot.
    pub fn n_step(&self, slot: usize, n: usize, gamma: f32, field: RewardField) -> (f32, f32, usize) {
        let mut sum = 0.0;
        let mut discount = 1.0;
        let mut at = slot;
        for k in 0..n.max(1) {
            sum += discount * self.reward(at, field);
            discount *= gamma;
            if self.terminal[at] {
                return (sum, 0.0, at);
            }
            if k + 1 == n.max(1) {
                break;
            }
            match self.successor(at) {
                Some(next) => at = next,
                None => break,
            }
        }
        (sum, discount, at)
    }

    /// Samples `size` slots uniformly (with replacement) into `batch`; with `n_step`, also the
    /// lower-bound pieces.
    pub fn sample_into(
        &self,
        rng: &mut ChaCha8Rng,
        size: usize,
        field: RewardField,
        n_step: Option<(usize, f32)>,
        batch: &mut Batch,
    ) -> Result<(), ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::Empty);
        }
        let o = self.obs_dim;
        batch.clear();
        for _ in 0..size {
            let i = rng.random_range(0..self.len);
            self.push_row(i, self.reward(i, field), batch);
            if let Some((n, gamma)) = n_step {
                let (ret, discount, last) = self.n_step(i, n, gamma, field);
                batch.lb_return.push(ret);
                batch.lb_discount.push(discount);
                batch.lb_obs.extend_from_slice(&self.next_obs[last * o..(last + 1) * o]);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1-D transition whose obs encodes (episode, step) so reads can be checked.
    fn push(buf: &mut ReplayBuffer, actor: u32, episode: u64, step: u32, r: f32, terminal: bool) {
        let obs = [episode as f32 * 100.0 + step as f32];
        let next = [obs[0] + 1.0];
        buf.push(Transition {
            actor,
            episode,
            step,
            obs: &obs,
            action: &[0.0],
            next_obs: &next,
            r_g: r,
            r_ub: r + 1.0,
            env_reward: -r,
            terminal,
        })
        .unwrap();
    }

    const G: f32 = 0.5;

    #[test]
    fn n_step_stops_at_terminal_and_at_trajectory_end() {
        let mut buf = ReplayBuffer::new(16, 1, 1);
        // Episode 1: rewards 1, 2, 4, terminal at step 2.
        push(&mut buf, 0, 1, 0, 1.0, false);
        push(&mut buf, 0, 1, 1, 2.0, false);
        push(&mut buf, 0, 1, 2, 4.0, true);
        // Episode 2 (same actor): truncated after two steps.
        push(&mut buf, 0, 2, 0, 8.0, false);
        push(&mut buf, 0, 2, 1, 16.0, false);

        let (ret, disc, last) = buf.n_step(0, 6, G, RewardField::Greedy);
        assert_eq!((ret, disc, last), (1.0 + 0.5 * 2.0 + 0.25 * 4.0, 0.0, 2));
        // n = 2 stops before the terminal and bootstraps with gamma^2 from slot 1's next_obs.
        assert_eq!(buf.n_step(0, 2, G, RewardField::Greedy), (2.0, 0.25, 1));
        // n = 1 is the one-step target.
        assert_eq!(buf.n_step(1, 1, G, RewardField::Greedy), (2.0, 0.5, 1));
        // Never across the episode boundary: episode 2 starts fresh; truncated chain bootstraps.
        assert_eq!(buf.n_step(3, 6, G, RewardField::Greedy), (8.0 + 0.5 * 16.0, 0.25, 4));
        assert_eq!(buf.successor(2), None);
        // Env reward field.
        assert_eq!(buf.n_step(3, 6, G, RewardField::Env).0, -16.0);
    }

    #[test]
    fn interleaved_streams_are_followed_by_link() {
        let mut buf = ReplayBuffer::new(16, 1, 1);
        // Two actors' episodes interleaved slot by slot.
        for step in 0..3 {
            push(&mut buf, 7, 1, step, 1.0, false);
            push(&mut buf, 9, 1, step, 10.0, step == 2);
        }
        assert_eq!(buf.successor(0), Some(2));
        assert_eq!(buf.successor(1), Some(3));
        assert_eq!(buf.n_step(0, 3, G, RewardField::Greedy), (1.75, 0.125, 4));
        assert_eq!(buf.n_step(1, 6, G, RewardField::Greedy), (17.5, 0.0, 5));
        // A step that skips one (a lost step) is not linked.
        push(&mut buf, 7, 1, 4, 1.0, false);
        assert_eq!(buf.successor(4), None);
    }

    #[test]
    fn wrap_around_never_reads_an_overwritten_slot() {
        let mut buf = ReplayBuffer::new(4, 1, 1);
        // Episode 1 fills the ring; episode 2 from another actor then overwrites slots 0 and 1.
        for step in 0..4 {
            push(&mut buf, 0, 1, step, 1.0, false);
        }
        assert_eq!(buf.n_step(0, 6, G, RewardField::Greedy).2, 3);
        push(&mut buf, 1, 2, 0, 5.0, false);
        push(&mut buf, 1, 2, 1, 5.0, false);
        assert_eq!(buf.len(), 4);
        // Slot 3 (episode 1, step 3) still exists; its episode continues at step 4 in slot 2.
        push(&mut buf, 0, 1, 4, 2.0, false);
        assert_eq!(buf.successor(3), Some(2));
        // Slot 3 at the end of episode 1's chain: 1 + gamma * 2, bootstrap from slot 2.
        assert_eq!(buf.n_step(3, 6, G, RewardField::Greedy), (2.0, 0.25, 2));
        // Slot 0 now holds episode 2 step 0, linked to slot 1 (episode 2 step 1), not episode 1's chain.
        assert_eq!(buf.n_step(0, 6, G, RewardField::Greedy), (7.5, 0.25, 1));
        // Overwrite slot 3 (the wrap): the link 3 -> 2 belongs to the old occupant and is gone.
        push(&mut buf, 1, 2, 2, 5.0, false);
        assert_eq!(buf.successor(3), None);
        // Episode 2 step 1 (slot 1) now links through to step 2 in slot 3.
        assert_eq!(buf.successor(1), Some(3));
        // Overwrite slot 0 with a new stream: slot 0's old link to slot 1 must not be followed.
        push(&mut buf, 2, 3, 0, 9.0, false);
        assert_eq!(buf.successor(0), None);
        assert_eq!(buf.n_step(0, 6, G, RewardField::Greedy), (9.0, 0.5, 0));
    }

    #[test]
    fn sampling_is_seeded_and_refuses_bad_input() {
        use rand::SeedableRng;
        let mut buf = ReplayBuffer::new(32, 1, 1);
        for step in 0..20 {
            push(&mut buf, 0, 1, step, step as f32, false);
        }
        let mut a = Batch::default();
        let mut b = Batch::default();
        buf.sample_into(&mut ChaCha8Rng::seed_from_u64(3), 8, RewardField::Greedy, Some((6, G)), &mut a)
            .unwrap();
        buf.sample_into(&mut ChaCha8Rng::seed_from_u64(3), 8, RewardField::Greedy, Some((6, G)), &mut b)
            .unwrap();
        assert_eq!(a.obs, b.obs);
        assert_eq!(a.lb_return, b.lb_return);
        assert_eq!(a.obs_action.len(), 16);
        let err = buf.push(Transition {
            actor: 0,
            episode: 0,
            step: 0,
            obs: &[0.0, 1.0],
            action: &[0.0],
            next_obs: &[0.0],
            r_g: 0.0,
            r_ub: 0.0,
            env_reward: 0.0,
            terminal: false,
        });
        assert_eq!(err, Err(ReplayError::WrongLength { what: "obs", found: 2, expected: 1 }));
        let empty = ReplayBuffer::new(4, 1, 1);
        assert_eq!(
            empty.sample_into(&mut ChaCha8Rng::seed_from_u64(0), 1, RewardField::Greedy, None, &mut a),
            Err(ReplayError::Empty)
        );
    }
}
