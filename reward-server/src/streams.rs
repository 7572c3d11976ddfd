//! Per-stream bookkeeping of the reward server: one greedy coupling per (actor, episode) stream, and
//! the rule that keeps rewards right: a stream's batches must arrive gapless and in order, starting at
//! step 0. A stream that skips, repeats or restarts a step is never mis-rewarded: the whole episode is
//! dropped (its earlier batches were correct and stay), and counted by reason.

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

use cemd_proto::expert_fingerprint::ExpertFingerprint;
use cemd_proto::messages::{RewardedBatch, StreamId, TransitionBatch};
use serde::Serialize;

use crate::{ExpertSet, RewardConfig, RewardError, StreamRewarder};

/// Why a batch was not rewarded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The first batch seen of a stream does not start at step 0.
    MissedStart,
    /// A batch starts after the step the stream expects (a lost batch).
    Gap,
    /// A batch starts before the step the stream expects (a repeat or reorder).
    Repeat,
    /// A batch of a stream that already ended or was dropped.
    ClosedStream,
    /// The batch's dimensions do not fit the expert set.
    Dimension,
}

/// Counts of what the table did, for metrics.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct StreamStats {
    pub rewarded_batches: u64,
    pub rewarded_steps: u64,
    pub episodes_completed: u64,
    pub episodes_dropped: u64,
    /// Open episodes no batch continued for the idle limit (their actor died): dropped too.
    pub episodes_abandoned: u64,
    pub dropped_batches: HashMap<String, u64>,
    /// Dropped episodes (abandoned included) by actor id, so an operator (or the cluster test) can
    /// tell whose episodes broke; at most [`MAX_ACTORS_COUNTED`] actors, the rest in the total only.
    pub episodes_dropped_by_actor: BTreeMap<u32, u64>,
}

/// Actors whose dropped episodes are counted one by one: hostile ids cannot grow the map further.
pub const MAX_ACTORS_COUNTED: usize = 4096;

/// Closed streams remembered (to refuse their late batches by name); the oldest are forgotten
/// beyond this, so the table's memory stays bounded however long a run goes. A forgotten stream's
/// late batch is still never rewarded wrongly: it does not start at step 0 (`MissedStart`).
pub const MAX_CLOSED_STREAMS: usize = 65_536;

struct Stream {
    rewarder: StreamRewarder,
    next_step: u64,
    last_seen: Instant,
}

/// The result of offering one batch to the table.
#[derive(Debug)]
pub enum Outcome {
    /// Boxed: a rewarded batch carries the whole episode slice, a drop only its reason.
    Rewarded(Box<RewardedBatch>),
    Dropped(DropReason),
}

pub struct StreamTable {
    expert: Arc<ExpertSet>,
    reward: RewardConfig,
    /// What every rewarded batch says it was rewarded with.
    fingerprint: ExpertFingerprint,
    active: HashMap<StreamId, Stream>,
    closed: HashSet<StreamId>,
    /// `closed` in the order of closing, to forget the oldest.
    closed_order: VecDeque<StreamId>,
    stats: StreamStats,
}

impl StreamTable {
    /// A table rewarding against `expert` with `reward`; `fingerprint` names both (see
    /// [`crate::fingerprint`]) on every rewarded batch.
    pub fn new(
        expert: Arc<ExpertSet>,
        reward: RewardConfig,
        fingerprint: ExpertFingerprint,
    ) -> Result<Self, RewardError> {
        // Fail on bad constants now, not on the first batch.
        StreamRewarder::new(expert.clone(), &reward)?;
        Ok(StreamTable {
            expert,
            reward,
            fingerprint,
            active: HashMap::new(),
            closed: HashSet::new(),
            closed_order: VecDeque::new(),
            stats: StreamStats::default(),
        })
    }

    pub fn stats(&self) -> &StreamStats {
        &self.stats
    }

    pub fn active_streams(&self) -> usize {
        self.active.len()
    }

    pub fn closed_streams(&self) -> usize {
        self.closed.len()
    }

    /// Remembers `stream` as closed; true if it was not already.
    fn close(&mut self, stream: StreamId) -> bool {
        if !self.closed.insert(stream) {
            return false;
        }
        self.closed_order.push_back(stream);
        while self.closed_order.len() > MAX_CLOSED_STREAMS {
            if let Some(old) = self.closed_order.pop_front() {
                self.closed.remove(&old);
            }
        }
        true
    }

    /// Counts one dropped episode of `stream`'s actor.
    fn count_dropped(&mut self, stream: StreamId) {
        self.stats.episodes_dropped += 1;
        let by_actor = &mut self.stats.episodes_dropped_by_actor;
        if by_actor.len() < MAX_ACTORS_COUNTED || by_actor.contains_key(&stream.actor) {
            *by_actor.entry(stream.actor).or_default() += 1;
        }
    }

    /// Drops the open episodes no batch continued for `idle` (a dead or restarted actor's), so
    /// they do not hold memory for ever; their late batches are refused as `ClosedStream`.
    pub fn expire_idle(&mut self, idle: Duration) -> usize {
        let stale: Vec<StreamId> =
            self.active.iter().filter(|(_, s)| s.last_seen.elapsed() >= idle).map(|(id, _)| *id).collect();
        for id in &stale {
            self.active.remove(id);
            if self.close(*id) {
                self.count_dropped(*id);
                self.stats.episodes_abandoned += 1;
            }
        }
        stale.len()
    }

    /// Drops the episode of a batch the rewarder failed on (counted like any refusal).
    pub fn drop_failed(&mut self, stream: StreamId) {
        self.active.remove(&stream);
        if self.close(stream) {
            self.count_dropped(stream);
        }
        *self.stats.dropped_batches.entry("reward_error".into()).or_default() += 1;
    }

    fn drop_batch(&mut self, stream: StreamId, reason: DropReason) -> Outcome {
        self.active.remove(&stream);
        // Counted once per episode: the first refusal closes it, later batches are `ClosedStream`.
        if self.close(stream) {
            self.count_dropped(stream);
        }
        let name =
            serde_json::to_value(reason).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
        *self.stats.dropped_batches.entry(name).or_default() += 1;
        Outcome::Dropped(reason)
    }

    /// Rewards a batch if it continues its stream exactly; otherwise drops the episode.
    pub fn offer(&mut self, batch: TransitionBatch) -> Result<Outcome, RewardError> {
        let id = batch.stream;
        if batch.obs_dim as usize != self.expert.obs_dim() || batch.act_dim as usize != self.expert.act_dim()
        {
            return Ok(self.drop_batch(id, DropReason::Dimension));
        }
        if self.closed.contains(&id) {
            return Ok(self.drop_batch(id, DropReason::ClosedStream));
        }
        if !self.active.contains_key(&id) {
            if batch.first_step != 0 {
                return Ok(self.drop_batch(id, DropReason::MissedStart));
            }
            let rewarder = StreamRewarder::new(self.expert.clone(), &self.reward)?;
            let stream = Stream { rewarder, next_step: 0, last_seen: Instant::now() };
            self.active.insert(id, stream);
        }
        let expected = self.active[&id].next_step;
        let first = batch.first_step as u64;
        if first != expected {
            let reason = if first > expected { DropReason::Gap } else { DropReason::Repeat };
            return Ok(self.drop_batch(id, reason));
        }
        let stream = self.active.get_mut(&id).expect("stream inserted above");
        stream.last_seen = Instant::now();
        let steps = batch.steps();
        let (mut r_g, mut r_ub) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
        for i in 0..steps {
            let r = stream.rewarder.step(batch.observation(i), batch.action(i))?;
            r_g.push(r.r_g as f32);
            r_ub.push(r.r_ub as f32);
        }
        stream.next_step += steps as u64;
        self.stats.rewarded_batches += 1;
        self.stats.rewarded_steps += steps as u64;
        if batch.ends_episode() {
            self.active.remove(&id);
            self.close(id);
            self.stats.episodes_completed += 1;
        }
        let rewarded = RewardedBatch { transitions: batch, r_g, r_ub, expert: self.fingerprint.clone() };
        Ok(Outcome::Rewarded(Box::new(rewarded)))
    }
}

#[cfg(test)]
mod tests {
    use cemd_proto::demos::Demonstrations;

    use super::*;
    use crate::ExpertConfig;

    fn table() -> StreamTable {
        let obs: Vec<f32> = (0..40).map(|i| (i as f32 * 0.1).sin()).collect();
        let act: Vec<f32> = (0..20).map(|i| (i as f32 * 0.2).cos()).collect();
        let demos = Demonstrations::new(2, 1, obs, act, vec![20], None).unwrap();
        let config = ExpertConfig { subsample: 1, ..Default::default() };
        let expert = Arc::new(ExpertSet::build(&demos, &config, 0).unwrap());
        let reward = RewardConfig { horizon: Some(20), ..Default::default() };
        let fingerprint = crate::fingerprint::fingerprint(b"demos", &config, &reward, 0).unwrap();
        StreamTable::new(expert, reward, fingerprint).unwrap()
    }

    fn batch(actor: u32, episode: u64, first_step: u32, steps: usize, ends: bool) -> TransitionBatch {
        TransitionBatch {
            run: "r".into(),
            stream: StreamId { actor, incarnation: 1, episode },
            first_step,
            policy_version: 1,
            obs_dim: 2,
            act_dim: 1,
            observations: vec![0.1; steps * 2],
            actions: vec![0.2; steps],
            next_observations: vec![0.1; steps * 2],
            env_rewards: vec![1.0; steps],
            terminated: false,
            truncated: ends,
        }
    }

    #[test]
    fn every_rewarded_batch_carries_the_tables_fingerprint() {
        let mut t = table();
        for first in [0, 3] {
            let Outcome::Rewarded(rewarded) = t.offer(batch(1, 1, first, 3, first == 3)).unwrap() else {
                panic!("a continuing stream is rewarded");
            };
            assert_eq!(rewarded.expert, t.fingerprint);
            assert_eq!((rewarded.expert.horizon, rewarded.expert.subsample), (20, 1));
        }
    }

    #[test]
    fn the_set_of_closed_streams_stays_bounded_and_late_batches_are_still_refused() {
        let mut t = table();
        let n = MAX_CLOSED_STREAMS as u64 + 10;
        for e in 0..n {
            assert!(matches!(t.offer(batch(0, e, 0, 1, true)).unwrap(), Outcome::Rewarded(..)));
        }
        assert_eq!(t.closed_streams(), MAX_CLOSED_STREAMS);
        assert_eq!(t.stats().episodes_completed, n);
        // A late batch of the newest closed episode is refused by name; of a forgotten one, as
        // not starting at step 0: neither is rewarded.
        assert!(matches!(
            t.offer(batch(0, n - 1, 1, 1, false)).unwrap(),
            Outcome::Dropped(DropReason::ClosedStream)
        ));
        assert!(matches!(
            t.offer(batch(0, 0, 1, 1, false)).unwrap(),
            Outcome::Dropped(DropReason::MissedStart)
        ));
    }

    #[test]
    fn an_abandoned_open_episode_is_expired_and_its_late_batches_refused() {
        let mut t = table();
        assert!(matches!(t.offer(batch(3, 1, 0, 2, false)).unwrap(), Outcome::Rewarded(..)));
        assert!(matches!(t.offer(batch(4, 1, 0, 2, false)).unwrap(), Outcome::Rewarded(..)));
        assert_eq!(t.expire_idle(Duration::from_secs(60)), 0, "both were just continued");
        std::thread::sleep(Duration::from_millis(30));
        assert!(matches!(t.offer(batch(4, 1, 2, 2, false)).unwrap(), Outcome::Rewarded(..)));
        assert_eq!(t.expire_idle(Duration::from_millis(20)), 1);
        assert_eq!(t.active_streams(), 1);
        assert_eq!((t.stats().episodes_abandoned, t.stats().episodes_dropped), (1, 1));
        assert!(matches!(
            t.offer(batch(3, 1, 2, 2, false)).unwrap(),
            Outcome::Dropped(DropReason::ClosedStream)
        ));
    }

    #[test]
    fn dropped_episodes_are_counted_by_actor_and_hostile_ids_cannot_grow_the_map() {
        let mut t = table();
        // Actor 7: one gap and one abandoned episode; actor 9: a missed start; actor 2 completes.
        assert!(matches!(t.offer(batch(7, 1, 0, 2, false)).unwrap(), Outcome::Rewarded(..)));
        assert!(matches!(t.offer(batch(7, 1, 5, 2, false)).unwrap(), Outcome::Dropped(DropReason::Gap)));
        assert!(matches!(
            t.offer(batch(9, 1, 3, 2, false)).unwrap(),
            Outcome::Dropped(DropReason::MissedStart)
        ));
        assert!(matches!(t.offer(batch(7, 2, 0, 2, false)).unwrap(), Outcome::Rewarded(..)));
        assert!(matches!(t.offer(batch(2, 1, 0, 20, true)).unwrap(), Outcome::Rewarded(..)));
        std::thread::sleep(Duration::from_millis(5));
        assert_eq!(t.expire_idle(Duration::from_millis(1)), 1);
        let expected: BTreeMap<u32, u64> = [(7, 2), (9, 1)].into_iter().collect();
        assert_eq!(t.stats().episodes_dropped_by_actor, expected);
        assert_eq!(t.stats().episodes_dropped, 3);
        // Many distinct actor ids: the map stops at its cap, the total goes on counting.
        for actor in 100..100 + MAX_ACTORS_COUNTED as u32 + 50 {
            t.offer(batch(actor, 1, 1, 1, false)).unwrap();
        }
        assert_eq!(t.stats().episodes_dropped_by_actor.len(), MAX_ACTORS_COUNTED);
        assert_eq!(t.stats().episodes_dropped, 3 + MAX_ACTORS_COUNTED as u64 + 50);
        // Actors already counted still are.
        t.offer(batch(9, 2, 4, 1, false)).unwrap();
        assert_eq!(t.stats().episodes_dropped_by_actor[&9], 2);
    }
}
