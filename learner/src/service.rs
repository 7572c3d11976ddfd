//! `cemd-learner run`: the networked learner. Read top to bottom, one loop iteration:
//!
//! 1. move what arrived (rewarded batches, or plain transitions for the `env` reward source) into replay;
//! 2. tell the actors how far they may run ahead ([`Pace`]: the rate limiter's credit);
//! 3. make one TD3/CEMD update if the rate limiter allows it, broadcasting weights every K updates;
//! 4. evaluate every E env steps, log a row to the run directory, checkpoint;
//! 5. stop once `total_env_steps` have been learned from (or, for an expert, once an evaluation
//!    reaches `stop_at_return`).
//!
//! BC (`crate::methods::bc`) runs the same loop without actors: no batch arrives, every iteration
//! makes one regression update, and its clock (evaluation schedule, end) counts updates up to
//! `bc.updates` instead of env steps.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use cemd_actor::env::EnvSpec;
use cemd_fabric::channel::Delivery;
use cemd_fabric::{open_session, Counters, Inbox, Outbox, ZenohArgs};
use cemd_proto::action_bounds::ActionBounds;
use cemd_proto::demos::Demonstrations;
use cemd_proto::expert_fingerprint::{ExpertFingerprint, ExpertSetMismatch};
use cemd_proto::keys::{Component, Keys};
use cemd_proto::messages::{metrics, Pace, PolicyWeights, RewardedBatch, TransitionBatch};
use cemd_proto::plausible::{check_continues, Implausible, Plausibility, PlausibilityConfig};
use cemd_proto::wire::{decode, encode};
use cemd_reward_server::fingerprint::fingerprint_file;
use cemd_reward_server::{ExpertConfig, ExpertSet, RewardConfig};
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::data_wait::DataWait;
use crate::evaluation::{evaluate, EvalReport, ExpertScoring};
use crate::methods::expert::{ExpertTransitions, Selection};
use crate::rate_limiter::{RateLimiter, RateLimiterConfig};
use crate::resume::{self, Best, Progress, RunState};
use crate::run_dir::{Row, RunDir};
use crate::{Learner, LearnerConfig, ReplayBuffer, RewardSource, Transition};

/// Everything about the learner process that is not a learning hyperparameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceConfig {
    /// Run id: the `<run>` of every key expression.
    pub run: String,
    /// Task, for evaluation episodes (must match the actors').
    pub env: String,
    /// Expert demonstrations (NPZ). Required for the `emd` reward source (BC error, true EMD).
    pub demos: Option<PathBuf>,
    /// How the expert set is built from the demonstrations. With the reward mapping, the
    /// demonstrations file and the learner's seed it makes the expert-set fingerprint, which every
    /// rewarded batch must carry: batches of a reward server whose set differs are refused.
    pub expert: ExpertConfig,
    /// Reward mapping (must match the reward server's, see `expert`), for `r_g - r_UB` in
    /// evaluation; `horizon` unset: the task's.
    pub reward: RewardConfig,
    /// Env steps to learn from; the run ends when they are in replay and the updates have caught up.
    pub total_env_steps: u64,
    /// Warm-up, samples per insert and actor slack.
    pub rate: RateLimiterConfig,
    /// Broadcast the policy every this many updates.
    pub broadcast_every: u64,
    /// Evaluate (and log a row) every this many env steps.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Gaussian action noise of the evaluation episodes, times the action bound; 0 (the default)
    /// evaluates the deterministic policy. An expert evaluated under its exploration noise is
    /// selected (and stopped by `stop_at_return`) only for a mastery that small errors do not
    /// undo, which is what an imitator of its demonstrations needs.
    pub eval_noise: f32,
    /// End an expert's run (reward source `env`) as soon as an evaluation's mean return reaches
    /// this, e.g. a task's maximum: TD3 may lose a mastered task again as it trains on. Refused for
    /// the `emd` source, which must not be steered by the environment's return.
    pub stop_at_return: Option<f64>,
    /// Checkpoint every this many updates, besides after every evaluation and at the end (0: only
    /// those).
    pub checkpoint_every: u64,
    /// Where metrics, plots, policy and checkpoints go.
    pub run_dir: PathBuf,
    /// Continue the run of `run_dir` from its checkpoint (`crate::resume`): replay, counters,
    /// evaluation schedule and metrics go on where the checkpoint left them. Refused when the
    /// settings differ from the checkpoint's (except `total_env_steps`, `checkpoint_every`,
    /// `run_dir` and `run`); a finished run is reported and left unchanged.
    pub resume: bool,
    /// Bounds beyond which a batch holds values no actor or reward server makes: it is refused and
    /// counted (`implausible`), never put in replay. The task's action bounds and horizon, and the
    /// EMD rewards' `[0, reward.alpha]`, are checked too.
    pub plausibility: PlausibilityConfig,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            run: "default".into(),
            env: "pendulum-swingup".into(),
            demos: None,
            expert: ExpertConfig::default(),
            reward: RewardConfig::default(),
            total_env_steps: 100_000,
            rate: RateLimiterConfig::default(),
            broadcast_every: 100,
            eval_every: 5000,
            eval_episodes: 10,
            eval_noise: 0.0,
            stop_at_return: None,
            checkpoint_every: 0,
            run_dir: PathBuf::from("runs/default"),
            resume: false,
            plausibility: PlausibilityConfig::default(),
        }
    }
}

/// The learner process's whole configuration, as written to `<run_dir>/config.toml`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    pub learner: LearnerConfig,
    pub service: ServiceConfig,
}

impl RunConfig {
    /// This config for `task`: its horizon as the reward's T and its start steps as
    /// `rate.min_inserts` where the config leaves them unset (a set value wins), and its action box
    /// (always the task's: the actor's outputs must span what the task accepts).
    pub fn for_task(&self, task: &EnvSpec) -> RunConfig {
        let mut c = self.clone();
        c.service.reward = c.service.reward.with_task_horizon(task.horizon);
        c.service.rate = c.service.rate.for_task(&task.name);
        c.learner.action_bounds = ActionBounds::of_task(&task.action_low, &task.action_high);
        c
    }

    /// Refuses settings that cannot run, before anything starts (the launcher calls it too).
    pub fn check(&self) -> anyhow::Result<()> {
        let service = &self.service;
        anyhow::ensure!(service.broadcast_every > 0, "broadcast_every must be at least 1");
        anyhow::ensure!(service.eval_every > 0, "eval_every must be at least 1");
        anyhow::ensure!(
            service.eval_noise.is_finite() && service.eval_noise >= 0.0,
            "eval_noise must be a finite number >= 0, got {}",
            service.eval_noise
        );
        if self.learner.reward_source == RewardSource::Emd {
            service.reward.agent_mass()?;
        }
        service.plausibility.validate().map_err(anyhow::Error::msg)?;
        if service.stop_at_return.is_some() && self.learner.reward_source != RewardSource::Env {
            bail!(
                "stop_at_return is for experts (reward source `env`): an imitator must not be stopped by the env's return"
            );
        }
        Ok(())
    }
}

/// What a finished run reports (also `<run_dir>/summary.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
    pub updates_per_s: f64,
    pub final_eval: Option<EvalReport>,
    pub malformed: u64,
    /// Batches refused by a plausibility rule (`cemd_proto::plausible`).
    #[serde(default)]
    pub implausible: u64,
    /// Updates (or actor steps) whose loss or gradient was not finite or exploded: skipped.
    #[serde(default)]
    pub skipped_updates: u64,
    /// The policy at the end of the run.
    pub policy_path: PathBuf,
    /// The best evaluated policy by the run's own criterion (see [`selection_score`]), and when.
    pub best_policy_path: Option<PathBuf>,
    pub best_eval: Option<EvalReport>,
    pub best_at_env_steps: Option<u64>,
    /// Restarts of each component during the run (the launcher's supervision; empty otherwise).
    #[serde(default)]
    pub restarts: std::collections::BTreeMap<String, u64>,
    /// The longest the learner waited for data since its process started ([`DataWait`]).
    #[serde(default)]
    pub longest_data_wait_s: f64,
}

impl RunSummary {
    /// The run's chosen policy: the best evaluated one, or the last if none was evaluated.
    pub fn selected_policy(&self) -> &std::path::Path {
        self.best_policy_path.as_deref().unwrap_or(&self.policy_path)
    }
}

/// Model selection without peeking at what the run must not know: an expert (env reward) is
/// selected by its evaluation return. An imitator is not selected at all: its policy is the last
/// one. It must not see the environment's return, and neither of its own signals picks well
/// (BENCHMARKS.md, quickstart): the true EMD compares each episode's own state distribution with
/// the demonstrations whatever its length, so one that fell after 680 of 1000 steps scored as well
/// as one that held all 1000; its return in its own reward `r_g` (`eval_imitation_return`) varies
/// more with where in the demonstrations' states a policy sits than with how long it holds, and
/// picked a 786-return policy over later 1000s. In 16 of 18 quickstart runs the last policy did at
/// least as well as the selected one, and 3% worse at most in the other two. Higher is better.
pub fn selection_score(source: RewardSource, report: &EvalReport) -> Option<f64> {
    match source {
        RewardSource::Env => Some(report.mean_return),
        RewardSource::Emd => None,
    }
}

/// The refusal reason (in the `received` counters) of a batch rewarded against another expert set.
pub const EXPERT_SET_MISMATCH: &str = "rewarded against another expert set";
/// How often a run of expert-set mismatches is logged again.
const MISMATCH_LOG_EVERY: Duration = Duration::from_secs(30);

/// An episode no batch continued for this long belongs to a dead actor.
const ABANDONED_AFTER: Duration = Duration::from_secs(120);

/// The episode id in replay: unique per (incarnation, episode) of one actor.
fn replay_episode(stream: &cemd_proto::messages::StreamId) -> u64 {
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

struct Intake {
    counters: Counters,
    /// The rules a batch must pass to enter replay.
    rules: Plausibility,
    /// This learner's expert set (rewarded batches must carry the same); `None` for env rewards.
    expert: Option<ExpertFingerprint>,
    /// When an expert-set mismatch was last logged (they are logged every so often, not each).
    last_mismatch_log: Option<Instant>,
    env_steps: u64,
    by_actor: std::collections::BTreeMap<u32, u64>,
    train_returns: Vec<f64>,
    /// Training episodes in progress (and recently ended), by (actor, incarnation, episode).
    episodes: std::collections::HashMap<(u32, u64, u64), EpisodeIntake>,
    /// The TD rewards inserted since the last logged row (`reward_*` columns).
    scale: cemd_reward_server::RewardScale,
}

impl Intake {
    /// Decodes one delivery and inserts its steps; refused messages are counted and dropped.
    fn take(&mut self, d: &Delivery, source: RewardSource, replay: &mut ReplayBuffer) {
        let decoded = match source {
            RewardSource::Emd => decode::<RewardedBatch>(&d.payload)
                .map(|r| (r.transitions, Some((r.r_g, r.r_ub)), Some(r.expert))),
            RewardSource::Env => decode::<TransitionBatch>(&d.payload).map(|t| (t, None, None)),
        };
        let (batch, rewards, rewarded_with) = match decoded {
            Ok(ok) => ok,
            Err(e) => {
                tracing::warn!(key = %d.key, error = %e, "dropping malformed message");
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
            tracing::warn!(key = %d.key, error = %e, "dropping mis-shaped batch");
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
            tracing::warn!(key = %d.key, error = %e, "refusing a batch that does not continue its episode");
            self.counters.refuse_implausible(&e);
            return;
        }
        let plausible = self.rules.check_transitions(&batch).and_then(|()| match &rewards {
            Some((r_g, r_ub)) => self.rules.check_rewards(r_g, r_ub),
            None => Ok(()),
        });
        if let Err(e) = plausible {
            tracing::warn!(key = %d.key, error = %e, "refusing an implausible batch");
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
                tracing::warn!(key = %d.key, error = %e, "refusing a batch replay does not take");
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
            tracing::error!(key, refused, "refusing rewarded batches: {mismatch}");
            self.last_mismatch_log = Some(Instant::now());
        }
    }

    /// Forgets the episodes no batch continued for `idle`: a dead actor's, and ended ones, whose
    /// late copies are refused until then (memory stays bounded by the episodes of that window).
    fn forget_abandoned(&mut self, idle: Duration) {
        self.episodes.retain(|_, e| e.last_seen.elapsed() < idle);
    }
}

/// Runs the learner until `total_env_steps` are learned from, or `stop` is set.
pub fn run(
    config: RunConfig,
    zenoh: &ZenohArgs,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> anyhow::Result<RunSummary> {
    // Everything that can be refused is checked before any work starts.
    let mut eval_env = cemd_actor::envs::make(&config.service.env)?;
    let spec = eval_env.spec().clone();
    let config = config.for_task(&spec);
    let RunConfig { learner: learner_cfg, service } = config.clone();
    let keys = Keys::new(&service.run)?;
    let limiter = RateLimiter::new(service.rate).map_err(anyhow::Error::msg)?;
    config.check()?;
    let demos = match &service.demos {
        Some(path) => Some(Demonstrations::read_npz(path)?),
        None => None,
    };
    if learner_cfg.reward_source == RewardSource::Emd && demos.is_none() {
        bail!("the emd reward source needs demonstrations: set service.demos (--demos)");
    }
    if let Some(d) = &demos {
        if d.obs_dim != spec.obs_dim || d.act_dim != spec.act_dim {
            bail!(
                "demonstrations have obs {} / act {}, `{}` has {} / {}",
                d.obs_dim,
                d.act_dim,
                spec.name,
                spec.obs_dim,
                spec.act_dim
            );
        }
    }
    // What the reward server's batches must carry: the fingerprint of this learner's expert set.
    let expert_fingerprint = match (&service.demos, learner_cfg.uses_reward_server()) {
        (Some(path), true) => {
            let f = fingerprint_file(path, &service.expert, &service.reward, learner_cfg.seed)?;
            tracing::info!(expert = %f, "rewarded batches must come from this expert set");
            Some(f)
        }
        _ => None,
    };
    let resolved = config.clone();
    let restored = if service.resume {
        match resume::state(&service.run_dir)? {
            RunState::Fresh => {
                bail!("nothing to resume: {} holds no checkpoint", service.run_dir.display())
            }
            RunState::Finished(p) if service.total_env_steps <= p.config.service.total_env_steps => {
                resume::check_same_settings(&p.config, &resolved)?;
                tracing::info!(env_steps = p.env_steps, "the run is finished; nothing to resume");
                return read_summary(&service.run_dir);
            }
            RunState::Interrupted(p) | RunState::Finished(p) => {
                resume::check_same_settings(&p.config, &resolved)?;
                let r =
                    resume::load(&service.run_dir, spec.obs_dim, spec.act_dim, learner_cfg.replay_capacity)?;
                tracing::info!(env_steps = r.progress.env_steps, updates = r.progress.updates, "resuming");
                Some(r)
            }
        }
    } else {
        None
    };
    let config_toml = toml::to_string(&resolved)?;
    let mut run_dir = match &restored {
        Some(r) => RunDir::resume(&service.run_dir, &config_toml, r.progress.csv_rows)?,
        None => RunDir::create(&service.run_dir, &config_toml, false)?,
    };
    let fresh = restored.is_none();
    let (mut learner, mut replay, progress) = match restored {
        Some(r) => (r.learner, r.replay, Some(r.progress)),
        None => (
            Learner::new(&learner_cfg, spec.obs_dim, spec.act_dim)?,
            ReplayBuffer::new(learner_cfg.replay_capacity, spec.obs_dim, spec.act_dim),
            None,
        ),
    };
    let scoring = match &demos {
        Some(d) => {
            learner.set_expert_demos(&d.observations, &d.actions)?;
            let expert = ExpertSet::build(d, &service.expert, learner_cfg.seed)?;
            // A resumed run's replay already holds its prefill.
            let prefill = if fresh { learner_cfg.expert_prefill } else { 0 };
            if learner.method().needs_expert() || prefill > 0 {
                // The baselines learn from the steps the expert set holds (BC-full: from all).
                let selection = if learner_cfg.effective_variant() == crate::Variant::BcFull {
                    Selection::all(d)
                } else {
                    Selection::of_expert_set(&expert, service.expert.subsample)
                };
                let transitions = ExpertTransitions::build(d, &selection, spec.horizon)?;
                tracing::info!(
                    pairs = transitions.num_pairs(),
                    transitions = transitions.num_transitions(),
                    "expert data of the method"
                );
                if prefill > 0 {
                    let alpha = service.reward.alpha as f32;
                    let stored = crate::methods::prefill::prefill(&mut replay, &transitions, prefill, alpha)?;
                    tracing::info!(
                        rows = stored,
                        reward = alpha,
                        "replay prefilled with the expert's transitions"
                    );
                }
                if learner.method().needs_expert() {
                    learner.set_expert_transitions(transitions)?;
                }
            }
            Some(ExpertScoring { expert: Arc::new(expert), reward: service.reward.clone() })
        }
        None => None,
    };
    // BC takes no environment step: its clock is its updates (the evaluation schedule and the end).
    let offline = learner_cfg.effective_variant().is_offline();
    let total_steps = if offline { learner_cfg.bc.updates } else { service.total_env_steps };
    // What the inbox carries: rewarded batches for a CEMD variant, the actors' transitions otherwise.
    let carried = if learner_cfg.uses_reward_server() { RewardSource::Emd } else { RewardSource::Env };

    // The fabric.
    let session = open_session(zenoh)?;
    let inbox = match carried {
        RewardSource::Emd => Inbox::subscribe(&session, &keys.all_rewarded())?,
        RewardSource::Env => Inbox::subscribe(&session, &keys.all_transitions())?,
    };
    let policy_out = Outbox::declare(&session, &keys.policy())?;
    let pace_out = Outbox::declare(&session, &keys.pace())?;
    let metrics_out = Outbox::declare(&session, &keys.metrics(Component::Learner, "0")?)?;
    let latest_policy: Arc<Mutex<Option<Vec<u8>>>> = Arc::new(Mutex::new(None));
    let served = latest_policy.clone();
    let policy_key = keys.policy();
    let _queryable = session
        .declare_queryable(keys.policy())
        .callback(move |query| {
            let latest = served.lock().map(|p| p.clone()).unwrap_or(None);
            if let Some(bytes) = latest {
                let _ = query.reply(policy_key.clone(), bytes).wait();
            }
        })
        .wait()
        .map_err(anyhow::Error::msg)?;

    // Declared after the subscriptions: whoever sees this token knows batches will reach us.
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Learner, "0")?)
        .wait()
        .map_err(anyhow::Error::msg)?;
    let started = Instant::now();
    // A resumed run continues every counter of its checkpoint. Not restored: the per-actor receipt
    // counts (the actors are new incarnations that count from 0) and the running returns of
    // episodes the old actors never finished.
    let earlier_wall_s = progress.as_ref().map_or(0.0, |p| p.wall_s);
    let mut rules = Plausibility::new(service.plausibility.clone())
        .with_action_bounds(&spec.action_low, &spec.action_high)
        .with_horizon(spec.horizon as u64);
    if learner_cfg.uses_reward_server() {
        // The reward server's alpha: `service.reward` must match its reward config.
        rules = rules.with_reward_scale(service.reward.alpha);
    }
    let mut intake = Intake {
        counters: Counters {
            malformed: progress.as_ref().map_or(0, |p| p.malformed),
            implausible: progress.as_ref().map_or(0, |p| p.implausible),
            ..Counters::default()
        },
        rules,
        expert: expert_fingerprint,
        last_mismatch_log: None,
        env_steps: progress.as_ref().map_or(0, |p| p.env_steps),
        by_actor: Default::default(),
        train_returns: progress.as_ref().map_or_else(Vec::new, |p| p.train_returns.clone()),
        episodes: Default::default(),
        scale: Default::default(),
    };
    let mut schedule = match &progress {
        Some(p) => Schedule {
            version: p.policy_version,
            next_eval: p.next_eval,
            last_eval_at: p.last_eval_at,
            last_eval: p.last_eval.clone(),
            best: p.best.clone(),
        },
        None => Schedule {
            version: 0,
            next_eval: service.eval_every,
            last_eval_at: None,
            last_eval: None,
            best: None,
        },
    };
    let mut last_pace = Instant::now() - Duration::from_secs(1);
    let mut last_metrics = Instant::now();
    let mut window_start = (Instant::now(), intake.env_steps, learner.num_updates());
    let wall_s = |started: &Instant| earlier_wall_s + started.elapsed().as_secs_f64();
    let broadcast = |learner: &Learner, version: u64| -> anyhow::Result<()> {
        let message = PolicyWeights {
            run: keys.run().to_string(),
            version,
            learner_step: learner.num_updates(),
            safetensors: learner.export_policy(version)?,
        };
        let bytes = encode(&message);
        policy_out.put_bytes(bytes.clone())?;
        if let Ok(mut slot) = latest_policy.lock() {
            *slot = Some(bytes);
        }
        Ok(())
    };
    let bar = indicatif::ProgressBar::new(total_steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} env steps {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    if std::env::var_os("CEMD_NO_PROGRESS").is_some() {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    if schedule.version > 0 {
        // Resumed: actors (new or waiting) act with the checkpoint's policy at once.
        broadcast(&learner, schedule.version)?;
    }
    let checkpoint = |learner: &Learner,
                      replay: &ReplayBuffer,
                      run_dir: &RunDir,
                      intake: &Intake,
                      schedule: &Schedule,
                      finished: bool|
     -> anyhow::Result<()> {
        let progress = Progress {
            format_version: 1,
            config: resolved.clone(),
            env_steps: intake.env_steps,
            updates: learner.num_updates(),
            policy_version: schedule.version,
            next_eval: schedule.next_eval,
            last_eval_at: schedule.last_eval_at,
            last_eval: schedule.last_eval.clone(),
            best: schedule.best.clone(),
            csv_rows: run_dir.rows().len(),
            wall_s: wall_s(&started),
            malformed: intake.counters.malformed,
            implausible: intake.counters.implausible,
            train_returns: intake.train_returns.clone(),
            finished,
        };
        resume::save(run_dir.root(), learner, replay, &progress).context("writing the checkpoint")
    };

    let mut finished = false;
    // Waiting for data counts for an online learner past its first update and short of its end:
    // from where it would block for data to the first point it may update again.
    let mut data_wait = DataWait::default();
    let counts_waits = |intake: &Intake, learner: &Learner| {
        !offline && learner.num_updates() > 0 && intake.env_steps < total_steps
    };
    loop {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            tracing::info!("stop requested");
            break;
        }
        // 1. Intake: block briefly only when there is nothing else to do.
        let may_update = offline || limiter.can_update(intake.env_steps, learner.num_updates());
        data_wait.observe(counts_waits(&intake, &learner) && !may_update, Instant::now());
        let first = if may_update { inbox.try_recv() } else { inbox.recv_timeout(Duration::from_millis(20)) };
        if let Some(d) = first {
            intake.take(&d, carried, &mut replay);
            while let Some(d) = inbox.try_recv() {
                intake.take(&d, carried, &mut replay);
            }
        }
        // The run's clock: env steps learned from (BC: updates made).
        let clock = |intake: &Intake, learner: &Learner| {
            if offline {
                learner.num_updates()
            } else {
                intake.env_steps
            }
        };
        bar.set_position(clock(&intake, &learner).min(total_steps));

        // 2. Pace the actors.
        if last_pace.elapsed() >= Duration::from_millis(50) {
            let allowed = limiter.inserts_allowed(learner.num_updates()).min(service.total_env_steps);
            pace_out.put(&Pace {
                env_steps_received: intake.env_steps,
                env_steps_allowed: allowed,
                learner_step: learner.num_updates(),
                received_by_actor: intake.by_actor.iter().map(|(a, n)| (*a, *n)).collect(),
            })?;
            last_pace = Instant::now();
        }

        // 3. Learn.
        // A skipped update (its loss exploded) changes nothing: no broadcast, no checkpoint.
        let may_learn = if offline {
            learner.num_updates() < total_steps
        } else {
            limiter.can_update(intake.env_steps, learner.num_updates()) && !replay.is_empty()
        };
        data_wait.observe(counts_waits(&intake, &learner) && !may_learn, Instant::now());
        if may_learn && learner.update(&replay)? {
            // The version is the update count, so it keeps increasing across a --resume and actors
            // (which only take newer versions) follow a resumed learner.
            if schedule.version == 0 || learner.num_updates() % service.broadcast_every == 0 {
                schedule.version = learner.num_updates();
                broadcast(&learner, schedule.version)?;
            }
            if service.checkpoint_every > 0 && learner.num_updates() % service.checkpoint_every == 0 {
                checkpoint(&learner, &replay, &run_dir, &intake, &schedule, false)?;
            }
        }

        // 4. Evaluate and log.
        let now = clock(&intake, &learner);
        let caught_up = offline || !limiter.can_update(intake.env_steps, learner.num_updates());
        finished = now >= total_steps && caught_up;
        // Due once the updates owed to `next_eval` env steps are made, so every evaluation point
        // sits at the same (env steps, updates) however fast the actors run.
        let due = now >= schedule.next_eval
            && (offline || learner.num_updates() >= limiter.updates_allowed(schedule.next_eval));
        // The last evaluation may already stand at the final env-step count.
        let evaluated_here = schedule.last_eval_at == Some(now);
        if due || (finished && !evaluated_here) {
            schedule.last_eval_at = Some(now);
            // A planned evaluation is logged at its planned env-step count: the policy has made
            // exactly the updates owed to it, whatever the actors delivered meanwhile (up to the
            // rate limiter's slack more; `replay_size` shows it), so every run and every resumed
            // run logs the same x values. The last one is logged where the run ended.
            let logged_at = if due { schedule.next_eval } else { now };
            schedule.next_eval =
                if due { schedule.next_eval + service.eval_every } else { logged_at + service.eval_every };
            let report = evaluate(
                eval_env.as_mut(),
                &learner.policy()?,
                service.eval_episodes,
                learner_cfg.seed ^ 0xE7A1,
                service.eval_noise,
                scoring.as_ref(),
            )?;
            let m = learner.metrics()?;
            let (t0, steps0, updates0) = window_start;
            let dt = t0.elapsed().as_secs_f64().max(1e-9);
            let mut row = Row::default();
            // BC logs its (zero) env steps; its schedule's position is the `updates` column.
            row.set("env_steps", if offline { intake.env_steps } else { logged_at } as f64)
                .set("updates", learner.num_updates() as f64)
                .set("wall_s", wall_s(&started))
                .set("updates_per_s", (learner.num_updates() - updates0) as f64 / dt)
                .set("env_steps_per_s", (intake.env_steps - steps0) as f64 / dt)
                .set("replay_size", replay.len() as f64)
                .set("eval_return", report.mean_return)
                .set("eval_return_std", report.std_return)
                .set("eval_progress", report.mean_progress)
                .set("malformed", intake.counters.malformed as f64)
                .set("implausible", intake.counters.implausible as f64)
                .set("skipped_updates", learner.skipped_updates() as f64)
                .set("longest_data_wait_s", data_wait.take_window_s(Instant::now()));
            let optional = [
                ("critic_loss_g", m.loss_g),
                ("critic_loss_ub", m.loss_ub),
                ("critic_loss_lb", m.loss_lb),
                ("actor_loss", m.actor_loss),
                ("mean_q", m.mean_q),
                ("mean_lb_violation", m.lb_gap),
                ("bc_error", m.bc_error),
                ("entropy", m.entropy),
                ("temperature", m.temperature),
            ];
            for (column, value) in optional {
                if let Some(v) = value {
                    row.set(column, v as f64);
                }
            }
            if let Some(v) = report.mean_emd {
                row.set("eval_emd", v);
            }
            if let Some(v) = report.mean_rg_minus_rub {
                row.set("eval_rg_minus_rub", v);
            }
            if let Some(v) = report.mean_imitation_return {
                row.set("eval_imitation_return", v);
            }
            // A baseline makes its TD rewards when it samples: what the intake saw is the env's.
            let stored_rewards_are_td =
                learner_cfg.reward_source == RewardSource::Env || learner_cfg.uses_reward_server();
            if let Some(s) = intake.scale.take().filter(|_| stored_rewards_are_td) {
                row.set("reward_mean", s.mean)
                    .set("reward_p10", s.p10)
                    .set("reward_p50", s.p50)
                    .set("reward_p90", s.p90);
            }
            if !intake.train_returns.is_empty() {
                row.set(
                    "train_return",
                    intake.train_returns.iter().sum::<f64>() / intake.train_returns.len() as f64,
                );
                intake.train_returns.clear();
            }
            run_dir.log(row)?;
            intake.forget_abandoned(ABANDONED_AFTER);
            if let Err(e) = run_dir.plot(&format!("{} ({})", spec.name, service.run)) {
                tracing::warn!(error = %e, "could not draw the learning curves");
            }
            bar.set_message(format!(
                "return {:.1} emd {}",
                report.mean_return,
                report.mean_emd.map(|e| format!("{e:.3}")).unwrap_or_else(|| "-".into())
            ));
            let record = serde_json::json!({
                "kind": "evaluation",
                "env_steps": intake.env_steps,
                "updates": learner.num_updates(),
                "eval": &report,
                "train": &m,
            });
            metrics_out.put_bytes(metrics::encode(Component::Learner, "0", &record))?;
            let score = selection_score(learner_cfg.reward_source, &report);
            if let Some(score) = score.filter(|s| schedule.best.as_ref().is_none_or(|b| *s > b.score)) {
                run_dir.write_file(
                    "best_policy.safetensors",
                    &learner.policy()?.to_safetensors(schedule.version.max(1)),
                )?;
                schedule.best = Some(Best { score, report: report.clone(), env_steps: intake.env_steps });
            }
            if service.stop_at_return.is_some_and(|target| report.mean_return >= target) {
                tracing::info!(
                    env_steps = intake.env_steps,
                    mean_return = report.mean_return,
                    "stop_at_return reached"
                );
                finished = true;
            }
            schedule.last_eval = Some(report);
            window_start = (Instant::now(), intake.env_steps, learner.num_updates());
            // After every logged row, so a resume never logs a row twice nor loses one.
            if !finished {
                checkpoint(&learner, &replay, &run_dir, &intake, &schedule, false)?;
            }
        }
        if last_metrics.elapsed() >= Duration::from_secs(1) {
            let record = serde_json::json!({
                "kind": "progress",
                "env_steps": intake.env_steps,
                "updates": learner.num_updates(),
                "replay": replay.len(),
                "skipped_updates": learner.skipped_updates(),
                "policy_version": schedule.version,
                "received": &intake.counters,
                "last_eval_return": schedule.last_eval.as_ref().map(|e| e.mean_return),
                "last_eval_emd": schedule.last_eval.as_ref().and_then(|e| e.mean_emd),
            });
            metrics_out.put_bytes(metrics::encode(Component::Learner, "0", &record))?;
            last_metrics = Instant::now();
        }
        if finished {
            break;
        }
    }

    // 5. Leave the results: a stopped run its checkpoint, a finished one its summary too.
    bar.finish_and_clear();
    let policy_bytes = learner.policy()?.to_safetensors(schedule.version.max(1));
    run_dir.write_file("policy.safetensors", &policy_bytes)?;
    checkpoint(&learner, &replay, &run_dir, &intake, &schedule, finished)?;
    let wall = wall_s(&started);
    let summary = RunSummary {
        env_steps: intake.env_steps,
        updates: learner.num_updates(),
        wall_s: wall,
        updates_per_s: learner.num_updates() as f64 / wall.max(1e-9),
        final_eval: schedule.last_eval,
        malformed: intake.counters.malformed,
        implausible: intake.counters.implausible,
        skipped_updates: learner.skipped_updates(),
        policy_path: run_dir.root().join("policy.safetensors"),
        best_policy_path: schedule.best.as_ref().map(|_| run_dir.root().join("best_policy.safetensors")),
        best_at_env_steps: schedule.best.as_ref().map(|b| b.env_steps),
        best_eval: schedule.best.map(|b| b.report),
        restarts: Default::default(),
        longest_data_wait_s: data_wait.longest_s(Instant::now()),
    };
    if finished {
        run_dir.write_file("summary.json", serde_json::to_string_pretty(&summary)?.as_bytes())?;
        let done = serde_json::json!({"kind": "finished", "summary": &summary});
        metrics_out.put_bytes(metrics::encode(Component::Learner, "0", &done))?;
    }
    Ok(summary)
}

/// The loop's own state beyond learner, replay and intake: what a checkpoint's progress records.
struct Schedule {
    /// The version of the last broadcast policy (its update count).
    version: u64,
    /// The env-step count of the next planned evaluation.
    next_eval: u64,
    last_eval_at: Option<u64>,
    last_eval: Option<EvalReport>,
    best: Option<Best>,
}

/// The summary a finished run left in `run_dir`.
pub fn read_summary(run_dir: &std::path::Path) -> anyhow::Result<RunSummary> {
    let path = run_dir.join("summary.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a run summary", path.display()))
}

/// `cemd-learner run`: a [`RunConfig`] (`[learner]` and `[service]`) from a file, shorthand flags
/// and `--set` (`cemd_fabric::settings`), e.g. `--set learner.batch_size=512`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub settings: cemd_fabric::settings::SettingsArgs,
    /// `service.run`.
    #[arg(long)]
    pub run: Option<String>,
    /// `service.env`.
    #[arg(long)]
    pub env: Option<String>,
    /// `service.demos`.
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// `learner.variant`.
    #[arg(long, value_enum)]
    pub variant: Option<crate::Variant>,
    /// `learner.reward_source`.
    #[arg(long, value_enum)]
    pub reward_source: Option<RewardSource>,
    /// `service.total_env_steps`: env steps to learn from.
    #[arg(long)]
    pub steps: Option<u64>,
    /// `learner.seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// `service.run_dir`.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// `service.resume=true`: resume from `<run_dir>/checkpoint`.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl RunArgs {
    pub fn resolve(&self) -> anyhow::Result<RunConfig> {
        use cemd_fabric::settings::assign;
        let shorthands = [
            self.run.as_ref().map(|v| assign("service.run", v)),
            self.env.as_ref().map(|v| assign("service.env", v)),
            self.demos.as_ref().map(|v| assign("service.demos", v)),
            self.variant.map(|v| assign("learner.variant", v)),
            self.reward_source.map(|v| assign("learner.reward_source", v)),
            self.steps.map(|v| assign("service.total_env_steps", v)),
            self.seed.map(|v| assign("learner.seed", v)),
            self.run_dir.as_ref().map(|v| assign("service.run_dir", v)),
            self.resume.then(|| assign("service.resume", true)),
        ];
        Ok(self.settings.resolve(RunConfig::default(), shorthands.into_iter().flatten().collect())?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cemd_proto::messages::StreamId;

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
    fn the_task_sets_t_start_steps_and_action_bounds_unless_the_config_does() {
        let spec = |name: &str| cemd_actor::envs::make(name).unwrap().spec().clone();
        let swingup = RunConfig::default().for_task(&spec("pendulum-swingup"));
        assert_eq!(swingup.service.reward.horizon, Some(250));
        assert_eq!(swingup.service.rate.min_inserts, Some(1_000));
        assert_eq!(swingup.learner.action_bounds, ActionBounds::Symmetric(1.0));
        let hopper = RunConfig::default().for_task(&spec("hopper"));
        assert_eq!(
            (hopper.service.reward.horizon, hopper.service.rate.min_inserts),
            (Some(1000), Some(25_000))
        );
        let mut explicit = RunConfig::default();
        explicit.service.reward.horizon = Some(400);
        explicit.service.rate.min_inserts = Some(5_000);
        let explicit = explicit.for_task(&spec("hopper"));
        assert_eq!(
            (explicit.service.reward.horizon, explicit.service.rate.min_inserts),
            (Some(400), Some(5_000))
        );
        assert!(RunConfig::default().check().is_err(), "an unresolved T cannot run");
        assert!(hopper.check().is_ok());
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

    #[test]
    fn check_refuses_what_cannot_run_and_names_it() {
        let expert = |service: ServiceConfig| RunConfig {
            learner: LearnerConfig { reward_source: RewardSource::Env, ..Default::default() },
            service,
        };
        assert!(expert(ServiceConfig { stop_at_return: Some(1000.0), ..Default::default() }).check().is_ok());
        let task_t = RewardConfig::default().with_task_horizon(1000);
        let imitator = RunConfig {
            learner: LearnerConfig { reward_source: RewardSource::Emd, ..Default::default() },
            service: ServiceConfig {
                stop_at_return: Some(1000.0),
                reward: task_t.clone(),
                ..Default::default()
            },
        };
        assert!(imitator.check().unwrap_err().to_string().contains("stop_at_return"));
        for noise in [-0.1, f32::NAN] {
            let err = expert(ServiceConfig { eval_noise: noise, ..Default::default() }).check().unwrap_err();
            assert!(err.to_string().contains("eval_noise"), "{err}");
        }
        let err = expert(ServiceConfig { eval_every: 0, ..Default::default() }).check().unwrap_err();
        assert!(err.to_string().contains("eval_every"), "{err}");
        let sharpness = RewardConfig { beta: -1.0, ..task_t };
        let imitator = RunConfig {
            learner: LearnerConfig { reward_source: RewardSource::Emd, ..Default::default() },
            service: ServiceConfig { reward: sharpness, ..Default::default() },
        };
        assert!(imitator.check().unwrap_err().to_string().contains("beta"));
    }

    #[test]
    fn an_expert_is_selected_by_its_return_an_imitator_not_at_all() {
        let report = EvalReport {
            episodes: 5,
            mean_return: 700.0,
            std_return: 0.0,
            mean_steps: 700.0,
            mean_progress: 0.0,
            mean_emd: Some(0.2),
            mean_rg_minus_rub: Some(-0.1),
            mean_imitation_return: Some(1600.0),
        };
        assert_eq!(selection_score(RewardSource::Env, &report), Some(700.0));
        assert_eq!(selection_score(RewardSource::Emd, &report), None);
        let summary = RunSummary {
            env_steps: 1,
            updates: 1,
            wall_s: 1.0,
            updates_per_s: 1.0,
            final_eval: None,
            malformed: 0,
            implausible: 0,
            skipped_updates: 0,
            policy_path: "run/policy.safetensors".into(),
            best_policy_path: None,
            best_eval: None,
            best_at_env_steps: None,
            restarts: Default::default(),
            longest_data_wait_s: 0.0,
        };
        assert_eq!(summary.selected_policy(), std::path::Path::new("run/policy.safetensors"));
        let best = RunSummary { best_policy_path: Some("run/best_policy.safetensors".into()), ..summary };
        assert_eq!(best.selected_policy(), std::path::Path::new("run/best_policy.safetensors"));
    }
}
