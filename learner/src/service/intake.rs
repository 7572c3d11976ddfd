//! The intake: batches from the wire into replay. Every message is counted once, as taken or as
//! refused (malformed, mis-shaped, implausible, of another expert set, not continuing its episode),
//! and nothing refused reaches replay.

use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};

use cemd_actor::env::EnvSpec;
use cemd_fabric::channel::Delivery;
use cemd_fabric::Counters;
use cemd_proto::expert_fingerprint::{ExpertFingerprint, ExpertSetMismatch};
use cemd_proto::messages::{RewardedBatch, StreamId, TransitionBatch};
use cemd_proto::plausible::{check_continues, Implausible, Plausibility, PlausibilityConfig};
use cemd_proto::wire::decode;
use cemd_reward_server::{RewardScale, ScaleSummary};

use super::LOG_TARGET;
use crate::resume::Progress;
use crate::{ReplayBuffer, RewardSource, Transition};

/// The refusal reason (in the `received` counters) of a batch rewarded against another expert set.
pub const EXPERT_SET_MISMATCH: &str = "rewarded against another expert set";
/// How often a run of expert-set mismatches is logged again.
const MISMATCH_LOG_EVERY: Duration = Duration::from_secs(30);

/// An episode no batch continued for this long belongs to a dead actor.
pub(super) const ABANDONED_AFTER: Duration = Duration::from_secs(120);

/// The episode id in replay: unique per (incarnation, episode) of one actor.
fn replay_episode(stream: &StreamId) -> u64 {
    cemd_actor::rollout::derive_seed(stream.incarnation, stream.episode, 3)
}

/// What the intake knows of one training episode stream, until it is forgotten.
#[derive(Debug, Clone, PartialEq)]
struct EpisodeIntake {
    /// Env return of the steps taken so far.
    env_return: f64,
    /// The step its next batch must start at.
    next_step: u64,
    /// Its last batch was taken: later ones are refused (late copies) until it is forgotten.
    ended: bool,
    last_seen: Instant,
}

impl EpisodeIntake {
    fn new() -> Self {
        EpisodeIntake { env_return: 0.0, next_step: 0, ended: false, last_seen: Instant::now() }
    }
}

/// Takes the batches of training episodes into replay, and counts what it took and refused.
pub(super) struct Intake {
    pub counters: Counters,
    /// The rules a batch must pass to enter replay.
    rules: Plausibility,
    /// This learner's expert set (rewarded batches must carry the same); `None` for env rewards.
    expert: Option<ExpertFingerprint>,
    /// When an expert-set mismatch was last logged (they are logged every so often, not each).
    last_mismatch_log: Option<Instant>,
    /// Env steps taken into replay: the clock of an online run.
    pub env_steps: u64,
    /// Env steps taken from each actor: what the pace tells the actors.
    pub by_actor: BTreeMap<u32, u64>,
    /// Returns of the training episodes completed since the last logged row.
    pub train_returns: Vec<f64>,
    /// Training episodes in progress (and recently ended), by (actor, incarnation, episode).
    episodes: HashMap<(u32, u64, u64), EpisodeIntake>,
    /// The TD rewards inserted since the last logged row (`reward_*` columns).
    scale: RewardScale,
}

/// The rules a batch of `task` must pass: the configured bounds, the task's action bounds and
/// horizon, and for rewarded batches the reward server's alpha (`service.reward` must match its
/// reward config).
pub(super) fn rules(config: &PlausibilityConfig, task: &EnvSpec, reward_alpha: Option<f64>) -> Plausibility {
    let mut rules = Plausibility::new(config.clone())
        .with_action_bounds(&task.action_low, &task.action_high)
        .with_horizon(task.horizon as u64);
    if let Some(alpha) = reward_alpha {
        rules = rules.with_reward_scale(alpha);
    }
    rules
}

impl Intake {
    /// An intake that refuses what `rules` refuse, and batches rewarded against another expert
    /// set than `expert`. A resumed run (`progress`) continues the counters of its checkpoint. Not
    /// restored: the per-actor receipt counts (the actors are new incarnations that count from 0)
    /// and the running returns of episodes the old actors never finished.
    pub fn new(rules: Plausibility, expert: Option<ExpertFingerprint>, progress: Option<&Progress>) -> Self {
        Intake {
            counters: Counters {
                malformed: progress.map_or(0, |p| p.malformed),
                implausible: progress.map_or(0, |p| p.implausible),
                ..Counters::default()
            },
            rules,
            expert,
            last_mismatch_log: None,
            env_steps: progress.map_or(0, |p| p.env_steps),
            by_actor: Default::default(),
            train_returns: progress.map_or_else(Vec::new, |p| p.train_returns.clone()),
            episodes: Default::default(),
            scale: Default::default(),
        }
    }

    /// The scale of the TD rewards inserted since the last call (`None`: none were); the next
    /// window starts here.
    pub fn take_reward_scale(&mut self) -> Option<ScaleSummary> {
        self.scale.take()
    }

    /// The mean return of the training episodes completed since the last call, if any were.
    pub fn take_train_return(&mut self) -> Option<f64> {
        if self.train_returns.is_empty() {
            return None;
        }
        let mean = self.train_returns.iter().sum::<f64>() / self.train_returns.len() as f64;
        self.train_returns.clear();
        Some(mean)
    }

    /// Decodes one delivery and inserts its steps; refused messages are counted and dropped.
    pub fn take(&mut self, d: &Delivery, source: RewardSource, replay: &mut ReplayBuffer) {
        let decoded = match source {
            RewardSource::Emd => decode::<RewardedBatch>(&d.payload)
                .map(|r| (r.transitions, Some((r.r_g, r.r_ub)), Some(r.expert))),
            RewardSource::Env => decode::<TransitionBatch>(&d.payload).map(|t| (t, None, None)),
        };
        let (batch, rewards, rewarded_with) = match decoded {
            Ok(ok) => ok,
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, key = %d.key, error = %e, "dropping malformed message");
                self.counters.refuse(&e);
                return;
            }
        };
        // Rewards computed against another expert set are refused and counted, and the run goes
        // on: the sender is a stale or misconfigured reward server (another run's, one started by
        // hand with other flags), which must neither put wrong rewards in replay nor stop the
        // learner that servers agreeing with it keep feeding. The error names both settings.
        if let (Some(theirs), Some(ours)) = (&rewarded_with, &self.expert) {
            if let Err(mismatch) = theirs.expect_same(ours) {
                self.refuse_mismatch(&d.key, &mismatch);
                return;
            }
        }
        if batch.obs_dim as usize != replay.obs_dim() || batch.act_dim as usize != replay.act_dim() {
            let e = format!(
                "batch of obs {} / act {} for a learner of {} / {}",
                batch.obs_dim,
                batch.act_dim,
                replay.obs_dim(),
                replay.act_dim()
            );
            tracing::warn!(target: LOG_TARGET, key = %d.key, error = %e, "dropping mis-shaped batch");
            self.counters.refuse(&e);
            return;
        }
        let key = (batch.stream.actor, batch.stream.incarnation, batch.stream.episode);
        let known = self.episodes.get(&key);
        let continues = match known {
            Some(e) if e.ended => Err(Implausible::AfterEpisodeEnd),
            _ => check_continues(known.map(|e| e.next_step), &batch),
        };
        if let Err(e) = continues {
            // The stream stays where it was, so its real next batch is still taken.
            tracing::warn!(target: LOG_TARGET, key = %d.key, error = %e, "refusing a batch that does not continue its episode");
            self.counters.refuse_implausible(&e);
            return;
        }
        let plausible = self.rules.check_transitions(&batch).and_then(|()| match &rewards {
            Some((r_g, r_ub)) => self.rules.check_rewards(r_g, r_ub),
            None => Ok(()),
        });
        if let Err(e) = plausible {
            tracing::warn!(target: LOG_TARGET, key = %d.key, error = %e, "refusing an implausible batch");
            self.counters.refuse_implausible(&e);
            // Its steps are accounted for: the episode's next batch continues after them.
            let entry = self.episodes.entry(key).or_insert_with(EpisodeIntake::new);
            entry.next_step = batch.next_step();
            entry.ended = batch.ends_episode();
            entry.last_seen = Instant::now();
            return;
        }
        let episode = replay_episode(&batch.stream);
        let n = batch.steps();
        for i in 0..n {
            let (r_g, r_ub) = match &rewards {
                Some((g, u)) => (g[i], u[i]),
                None => (batch.env_rewards[i], batch.env_rewards[i]),
            };
            let terminal = i + 1 == n && batch.terminated;
            let pushed = replay.push(Transition {
                actor: batch.stream.actor,
                episode,
                step: batch.first_step + i as u32,
                obs: batch.observation(i),
                action: batch.action(i),
                next_obs: batch.next_observation(i),
                r_g,
                r_ub,
                env_reward: batch.env_rewards[i],
                terminal,
            });
            if let Err(e) = pushed {
                // Counted once, as refused: the steps before it (valid) stay in replay.
                tracing::warn!(target: LOG_TARGET, key = %d.key, error = %e, "refusing a batch replay does not take");
                self.counters.refuse(&e);
                return;
            }
            self.env_steps += 1;
            self.scale.push(r_g);
            *self.by_actor.entry(batch.stream.actor).or_default() += 1;
        }
        self.counters.accept();
        let entry = self.episodes.entry(key).or_insert_with(EpisodeIntake::new);
        entry.env_return += batch.env_rewards.iter().map(|&r| r as f64).sum::<f64>();
        entry.next_step = batch.next_step();
        entry.last_seen = Instant::now();
        if batch.ends_episode() {
            entry.ended = true;
            self.train_returns.push(entry.env_return);
            replay.end_episode();
        }
    }

    /// Counts a batch of another expert set under [`EXPERT_SET_MISMATCH`] and logs it, naming both
    /// settings, at most every [`MISMATCH_LOG_EVERY`].
    fn refuse_mismatch(&mut self, key: &str, mismatch: &ExpertSetMismatch) {
        self.counters.refuse(&EXPERT_SET_MISMATCH);
        if self.last_mismatch_log.is_none_or(|t| t.elapsed() >= MISMATCH_LOG_EVERY) {
            let refused = self.counters.malformed_by_reason.get(EXPERT_SET_MISMATCH).copied().unwrap_or(0);
            tracing::error!(target: LOG_TARGET, key, refused, "refusing rewarded batches: {mismatch}");
            self.last_mismatch_log = Some(Instant::now());
        }
    }

    /// Forgets the episodes no batch continued for `idle`: a dead actor's, and ended ones, whose
    /// late copies are refused until then (memory stays bounded by the episodes of that window).
    pub fn forget_abandoned(&mut self, idle: Duration) {
        self.episodes.retain(|_, e| e.last_seen.elapsed() < idle);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cemd_proto::wire::encode;
    use cemd_reward_server::{ExpertConfig, RewardConfig};

    fn rewarded(obs_dim: u32, first_step: u32, steps: usize, ends: bool) -> Delivery {
        let o = obs_dim as usize;
        let transitions = TransitionBatch {
            run: "r".into(),
            stream: StreamId { actor: 1, incarnation: 9, episode: 4 },
            first_step,
            policy_version: 2,
            obs_dim,
            act_dim: 1,
            observations: vec![0.5; steps * o],
            actions: vec![0.1; steps],
            next_observations: vec![0.25; steps * o],
            env_rewards: vec![2.0; steps],
            terminated: false,
            truncated: ends,
        };
        let batch = RewardedBatch {
            transitions,
            r_g: vec![1.5; steps],
            r_ub: vec![2.5; steps],
            expert: fingerprint(20),
        };
        Delivery { key: "cemd/r/rewarded/1".into(), payload: encode(&batch) }
    }

    /// The fingerprint of an expert set of every `subsample`-th step, T = 1000.
    fn fingerprint(subsample: usize) -> ExpertFingerprint {
        let expert = ExpertConfig { subsample, ..Default::default() };
        let reward = RewardConfig::default().with_task_horizon(1000);
        cemd_reward_server::fingerprint::fingerprint(b"demos", &expert, &reward, 0).unwrap()
    }

    /// A learner's intake for a task with actions in [-1, 1], horizon 1000 and alpha 5.
    fn intake() -> Intake {
        let rules = Plausibility::new(PlausibilityConfig::default())
            .with_action_bounds(&[-1.0], &[1.0])
            .with_horizon(1000)
            .with_reward_scale(5.0);
        Intake {
            counters: Counters::default(),
            rules,
            expert: None,
            last_mismatch_log: None,
            env_steps: 0,
            by_actor: Default::default(),
            train_returns: Vec::new(),
            episodes: Default::default(),
            scale: Default::default(),
        }
    }

    /// `rewarded(3, first_step, steps, ends)` with one change made to the decoded batch.
    fn altered(first_step: u32, steps: usize, ends: bool, change: impl Fn(&mut RewardedBatch)) -> Delivery {
        let mut batch = decode::<RewardedBatch>(&rewarded(3, first_step, steps, ends).payload).unwrap();
        change(&mut batch);
        Delivery { key: "cemd/r/rewarded/1".into(), payload: encode(&batch) }
    }

    #[test]
    fn the_intake_counts_every_message_once_and_inserts_only_what_fits() {
        let mut intake = intake();
        let mut replay = ReplayBuffer::new(100, 3, 1);
        intake.take(&rewarded(3, 0, 4, false), RewardSource::Emd, &mut replay);
        intake.take(&rewarded(5, 0, 4, false), RewardSource::Emd, &mut replay);
        intake.take(&Delivery { key: "k".into(), payload: vec![1, 2, 3] }, RewardSource::Emd, &mut replay);
        let mut past_the_end = decode::<RewardedBatch>(&rewarded(3, 0, 4, false).payload).unwrap();
        past_the_end.transitions.first_step = u32::MAX - 1;
        let payload = encode(&past_the_end);
        intake.take(&Delivery { key: "k".into(), payload }, RewardSource::Emd, &mut replay);
        intake.take(&rewarded(3, 4, 2, true), RewardSource::Emd, &mut replay);
        let c = &intake.counters;
        assert_eq!((c.received, c.accepted, c.malformed), (5, 2, 3), "{c:?}");
        assert_eq!((intake.env_steps, replay.len()), (6, 6));
        assert_eq!(intake.train_returns, vec![12.0], "six steps of env reward 2");
        let scale = intake.scale.take().unwrap();
        assert_eq!((scale.n, scale.p50), (6, 1.5), "the TD reward (r_g) is what the scale sees");
    }

    #[test]
    fn implausible_batches_are_counted_by_rule_and_never_reach_replay() {
        let mut intake = intake();
        let mut replay = ReplayBuffer::new(100, 3, 1);
        let take = |intake: &mut Intake, replay: &mut ReplayBuffer, d: Delivery| {
            intake.take(&d, RewardSource::Emd, replay);
        };
        take(&mut intake, &mut replay, rewarded(3, 0, 4, false));
        // Each of these holds values no actor or reward server makes; each continues the stream,
        // so only its values refuse it.
        take(&mut intake, &mut replay, altered(4, 2, false, |b| b.transitions.actions[1] = 1.5));
        take(&mut intake, &mut replay, altered(6, 2, false, |b| b.r_g[0] = 1e30));
        take(&mut intake, &mut replay, altered(8, 2, false, |b| b.r_ub[1] = -0.5));
        take(&mut intake, &mut replay, altered(10, 2, false, |b| b.transitions.observations[4] = 2e4));
        // Steps that do not continue the stream: a late copy of its first batch, a jump ahead.
        take(&mut intake, &mut replay, rewarded(3, 0, 4, false));
        take(&mut intake, &mut replay, rewarded(3, 50, 2, false));
        // Another episode running past the task's horizon.
        take(&mut intake, &mut replay, altered(999, 2, false, |b| b.transitions.stream.episode = 5));
        // The real stream goes on where the refused batches left it, and ends.
        take(&mut intake, &mut replay, rewarded(3, 12, 2, true));
        // A late copy of its last batch.
        take(&mut intake, &mut replay, rewarded(3, 12, 2, true));

        let c = &intake.counters;
        assert_eq!((c.received, c.accepted, c.malformed, c.implausible), (10, 2, 0, 8), "{c:?}");
        let by_reason: Vec<(&str, u64)> =
            c.implausible_by_reason.iter().map(|(r, n)| (r.as_str(), *n)).collect();
        assert_eq!(
            by_reason,
            vec![
                ("actions_out_of_bounds", 1),
                ("after_episode_end", 1),
                ("observations_out_of_bounds", 1),
                ("past_horizon", 1),
                ("r_g_out_of_bounds", 1),
                ("r_ub_out_of_bounds", 1),
                ("step_jump", 2),
            ]
        );
        assert_eq!((intake.env_steps, replay.len()), (6, 6), "the accepted batches' steps only");
        assert_eq!(intake.by_actor.get(&1), Some(&6), "the pace counts only what replay took");
        assert_eq!(intake.train_returns, vec![12.0], "the accepted steps' env reward");
        let scale = intake.scale.take().unwrap();
        assert_eq!(scale.p90, 1.5, "no refused reward reached the TD rewards");
    }

    #[test]
    fn batches_rewarded_against_another_expert_set_are_refused_counted_and_named() {
        let mut intake = Intake { expert: Some(fingerprint(20)), ..intake() };
        let mut replay = ReplayBuffer::new(100, 3, 1);
        intake.take(&rewarded(3, 0, 4, false), RewardSource::Emd, &mut replay);
        let other = altered(4, 2, false, |b| b.expert = fingerprint(10));
        intake.take(&other, RewardSource::Emd, &mut replay);
        intake.take(&other, RewardSource::Emd, &mut replay);
        let c = &intake.counters;
        assert_eq!((c.received, c.accepted, c.malformed), (3, 1, 2), "{c:?}");
        assert_eq!(c.malformed_by_reason.get(EXPERT_SET_MISMATCH), Some(&2), "{c:?}");
        assert_eq!((intake.env_steps, replay.len()), (4, 4), "no step of another expert set is learned from");
        // The stream goes on with the next batch of the right expert set.
        intake.take(&rewarded(3, 4, 2, true), RewardSource::Emd, &mut replay);
        assert_eq!((intake.counters.accepted, replay.len()), (2, 6));
        // What the learner logs names both settings.
        let theirs = fingerprint(10);
        let err = theirs.expect_same(&fingerprint(20)).unwrap_err().to_string();
        assert!(err.contains("differs in subsample"), "{err}");
        assert!(err.contains("reward server: demos sha256") && err.contains("subsample 10,"), "{err}");
        assert!(err.contains("learner: demos sha256") && err.contains("subsample 20,"), "{err}");
    }

    #[test]
    fn an_abandoned_episode_is_forgotten() {
        let Some(long_ago) = Instant::now().checked_sub(Duration::from_secs(600)) else { return };
        let mut intake = intake();
        let episode = |last_seen| EpisodeIntake { env_return: 5.0, next_step: 7, ended: false, last_seen };
        intake.episodes = [((1, 1, 1), episode(long_ago)), ((2, 1, 1), episode(Instant::now()))].into();
        intake.forget_abandoned(ABANDONED_AFTER);
        assert_eq!(intake.episodes.len(), 1);
        assert!(intake.episodes.contains_key(&(2, 1, 1)));
    }
}
