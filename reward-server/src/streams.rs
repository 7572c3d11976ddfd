//! Per-stream bookkeeping of the reward server: one greedy coupling per (actor, episode) stream, and
//! the rule that keeps rewards right: a stream's batches must arrive gapless and in order, starting at
//! step 0. A stream that skips, repeats or restarts a step is never mis-rewarded: the whole episode is
//! dropped (its earlier batches were correct and stay), and counted by reason.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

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
    pub dropped_batches: HashMap<String, u64>,
}

struct Stream {
    rewarder: StreamRewarder,
    next_step: u64,
    /// Evaluation episodes keep their atoms for the exact EMD at the end.
    evaluation: Option<(Vec<f32>, Vec<f32>)>,
    env_return: f64,
    gap_sum: f64,
}

/// What a finished evaluation episode scored.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EvaluationScore {
    pub stream: StreamId,
    pub steps: u64,
    pub env_return: f64,
    pub emd_exact: f64,
    pub mean_rg_minus_rub: f64,
}

/// The result of offering one batch to the table.
#[derive(Debug)]
pub enum Outcome {
    /// Boxed: a rewarded batch carries the whole episode slice, a drop only its reason.
    Rewarded(Box<RewardedBatch>, Option<EvaluationScore>),
    Dropped(DropReason),
}

pub struct StreamTable {
    expert: Arc<ExpertSet>,
    reward: RewardConfig,
    active: HashMap<StreamId, Stream>,
    closed: HashSet<StreamId>,
    stats: StreamStats,
}

impl StreamTable {
    pub fn new(expert: Arc<ExpertSet>, reward: RewardConfig) -> Result<Self, RewardError> {
        // Fail on bad constants now, not on the first batch.
        StreamRewarder::new(expert.clone(), &reward)?;
        Ok(StreamTable {
            expert,
            reward,
            active: HashMap::new(),
            closed: HashSet::new(),
            stats: StreamStats::default(),
        })
    }

    pub fn stats(&self) -> &StreamStats {
        &self.stats
    }

    pub fn active_streams(&self) -> usize {
        self.active.len()
    }

    fn drop_batch(&mut self, stream: StreamId, reason: DropReason) -> Outcome {
        self.active.remove(&stream);
        // Counted once per episode: the first refusal closes it, later batches are `ClosedStream`.
        if self.closed.insert(stream) {
            self.stats.episodes_dropped += 1;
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
            let evaluation = batch.evaluation.then(|| (Vec::new(), Vec::new()));
            self.active
                .insert(id, Stream { rewarder, next_step: 0, evaluation, env_return: 0.0, gap_sum: 0.0 });
        }
        let expected = self.active[&id].next_step;
        let first = batch.first_step as u64;
        if first != expected {
            let reason = if first > expected { DropReason::Gap } else { DropReason::Repeat };
            return Ok(self.drop_batch(id, reason));
        }
        let stream = self.active.get_mut(&id).expect("stream inserted above");
        let steps = batch.steps();
        let (mut r_g, mut r_ub) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
        for i in 0..steps {
            let r = stream.rewarder.step(batch.observation(i), batch.action(i))?;
            r_g.push(r.r_g as f32);
            r_ub.push(r.r_ub as f32);
            stream.gap_sum += r.r_g - r.r_ub;
        }
        stream.next_step += steps as u64;
        stream.env_return += batch.env_rewards.iter().map(|&r| r as f64).sum::<f64>();
        if let Some((obs, act)) = stream.evaluation.as_mut() {
            obs.extend_from_slice(&batch.observations);
            act.extend_from_slice(&batch.actions);
        }
        self.stats.rewarded_batches += 1;
        self.stats.rewarded_steps += steps as u64;
        let mut score = None;
        if batch.ends_episode() {
            let stream = self.active.remove(&id).expect("stream present");
            self.closed.insert(id);
            self.stats.episodes_completed += 1;
            if let Some((obs, act)) = stream.evaluation {
                let n = stream.next_step as usize;
                score = Some(EvaluationScore {
                    stream: id,
                    steps: stream.next_step,
                    env_return: stream.env_return,
                    emd_exact: self.expert.exact_emd_of_episode(&obs, &act, n)?,
                    mean_rg_minus_rub: stream.gap_sum / n.max(1) as f64,
                });
            }
        }
        Ok(Outcome::Rewarded(Box::new(RewardedBatch { transitions: batch, r_g, r_ub }), score))
    }
}
