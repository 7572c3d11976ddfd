//! `cemd-reward-server run`: subscribes to every actor's transitions, rewards each episode stream with
//! its own greedy coupling ([`crate::streams`]) and publishes the rewarded batches for the learner.

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use cemd_fabric::channel::Delivery;
use cemd_fabric::{open_session, Counters, Inbox, Outbox, ZenohArgs};
use cemd_proto::demos::Demonstrations;
use cemd_proto::keys::{Component, Keys};
use cemd_proto::messages::{metrics, TransitionBatch};
use cemd_proto::plausible::{Plausibility, PlausibilityConfig};
use cemd_proto::wire::decode;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::fingerprint::fingerprint_file;
use crate::streams::{Outcome, StreamTable};
use crate::{ExpertConfig, ExpertSet, RewardConfig};

/// `--shard i/k`: this server rewards the actors whose id is `i` modulo `k`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 0, count: 1 }
    }
}

impl Shard {
    /// `0 <= index < count`, as `--shard i/k` requires (a config file's shard is checked here).
    pub fn validate(&self) -> Result<(), String> {
        if self.count == 0 || self.index >= self.count {
            return Err(format!("shard {}/{}: need 0 <= index < count", self.index, self.count));
        }
        Ok(())
    }

    pub fn owns(&self, actor: u32) -> bool {
        actor % self.count == self.index
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (i, k) = s.split_once('/').ok_or_else(|| format!("shard `{s}` is not of the form i/k"))?;
        let index: u32 = i.trim().parse().map_err(|_| format!("shard index `{i}` is not a number"))?;
        let count: u32 = k.trim().parse().map_err(|_| format!("shard count `{k}` is not a number"))?;
        let shard = Shard { index, count };
        shard.validate()?;
        Ok(shard)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The reward server's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    pub run: String,
    /// The task (`cemd-actor envs`, or `mjcf:<path>`): where `reward.horizon` is unset, T is its
    /// horizon.
    pub env: Option<String>,
    /// Expert demonstrations (NPZ).
    pub demos: PathBuf,
    pub expert: ExpertConfig,
    pub reward: RewardConfig,
    pub shard: Shard,
    /// Seed of the expert-set selection and subsampling. Part of the expert-set fingerprint on every
    /// rewarded batch: a learner with another seed refuses the batches.
    pub seed: u64,
    /// Bounds beyond which transitions hold values no actor makes: they are refused and counted
    /// (`implausible`), never rewarded. With `env` set, the task's action bounds and horizon are
    /// checked too; without, the observation bound only (the learner checks them all).
    pub plausibility: PlausibilityConfig,
    /// An open episode no batch continued for this many seconds belongs to a dead actor (killed,
    /// or restarted as a new incarnation): it is dropped (`episodes_abandoned`).
    pub abandoned_after_s: f64,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            run: "default".into(),
            env: None,
            demos: PathBuf::from("demos.npz"),
            expert: ExpertConfig::default(),
            reward: RewardConfig::default(),
            shard: Shard::default(),
            seed: 0,
            plausibility: PlausibilityConfig::default(),
            abandoned_after_s: ABANDONED_AFTER.as_secs_f64(),
        }
    }
}

impl ServerConfig {
    /// `abandoned_after_s` as a duration, refused unless positive and finite.
    pub fn abandoned_after(&self) -> anyhow::Result<Duration> {
        let s = self.abandoned_after_s;
        anyhow::ensure!(s.is_finite() && s > 0.0, "abandoned_after_s must be positive and finite, got {s}");
        Ok(Duration::from_secs_f64(s))
    }

    /// The reward mapping with its horizon T: `reward.horizon` where set, else the task's.
    pub fn task_reward(&self) -> anyhow::Result<RewardConfig> {
        if self.reward.horizon.is_some() {
            return Ok(self.reward.clone());
        }
        let Some(env) = &self.env else {
            anyhow::bail!(
                "the horizon T is unset: name the task (--env, whose horizon is T) or set it (--horizon)"
            );
        };
        let task =
            cemd_actor::envs::make(env).with_context(|| format!("the task `{env}`, whose horizon is T"))?;
        Ok(self.reward.with_task_horizon(task.spec().horizon))
    }

    /// The rules transitions must pass to be rewarded: the task's, where `env` names it.
    pub fn plausibility_rules(&self) -> anyhow::Result<Plausibility> {
        self.plausibility.validate().map_err(anyhow::Error::msg)?;
        let rules = Plausibility::new(self.plausibility.clone());
        let Some(env) = &self.env else { return Ok(rules) };
        let task = cemd_actor::envs::make(env).with_context(|| format!("the task `{env}`"))?;
        let spec = task.spec();
        Ok(rules.with_action_bounds(&spec.action_low, &spec.action_high).with_horizon(spec.horizon as u64))
    }
}

/// The default of `abandoned_after_s`.
pub const ABANDONED_AFTER: Duration = Duration::from_secs(120);

/// Rewards below this fraction of alpha (at the 90th percentile) count as vanished.
pub const VANISHED_FRACTION: f64 = 1e-3;

/// Serves until `stop` is set.
pub fn run(config: &ServerConfig, zenoh: &ZenohArgs, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let keys = Keys::new(&config.run)?;
    config.shard.validate().map_err(anyhow::Error::msg)?;
    let abandoned_after = config.abandoned_after()?;
    // Refuse bad files and constants before joining the network.
    let demos = Demonstrations::read_npz(&config.demos)?;
    let expert = Arc::new(ExpertSet::build(&demos, &config.expert, config.seed)?);
    let reward = config.task_reward()?;
    let fingerprint = fingerprint_file(&config.demos, &config.expert, &reward, config.seed)?;
    let mut table = StreamTable::new(expert.clone(), reward.clone(), fingerprint.clone())?;
    let rules = config.plausibility_rules()?;
    tracing::info!(atoms = expert.len(), dim = expert.dim(), shard = %config.shard, %fingerprint, "expert set ready");

    let session = open_session(zenoh)?;
    let id = config.shard.index.to_string();
    let inbox = Inbox::subscribe(&session, &keys.all_transitions())?;
    // Declared after the subscriber: whoever sees this token knows transitions will reach us.
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::RewardServer, &id)?)
        .wait()
        .map_err(anyhow::Error::msg)?;
    let metrics_out = Outbox::declare(&session, &keys.metrics(Component::RewardServer, &id)?)?;
    // Shard 0 scores rollouts for anyone who asks (`crate::score_query`); queries wait in a
    // channel and are answered in this loop, never in a zenoh callback.
    let scorer = match config.shard.index {
        0 => Some(session.declare_queryable(keys.score()).wait().map_err(anyhow::Error::msg)?),
        _ => None,
    };
    let mut outboxes: std::collections::HashMap<u32, Outbox> = Default::default();
    let mut counters = Counters::default();
    let mut last_metrics = Instant::now();
    let mut window = (Instant::now(), 0u64);
    let mut scale = crate::RewardScale::default();
    let mut last_vanish_warning: Option<Instant> = None;
    let mut score_queries = Counters::default();

    while !stop.load(Ordering::Relaxed) {
        while let Some(query) = scorer.as_ref().and_then(|q| q.try_recv().ok().flatten()) {
            answer_score_query(&query, &expert, &reward, &fingerprint, &mut score_queries);
        }
        if let Some(delivery) = inbox.recv_timeout(Duration::from_millis(100)) {
            if let Some(batch) = admit(&delivery, config.shard, &rules, &mut counters) {
                let actor = batch.stream.actor;
                let stream = batch.stream;
                let offered = match table.offer(batch) {
                    Ok(outcome) => outcome,
                    Err(e) => {
                        // One bad batch drops its episode, not the server.
                        tracing::warn!(actor, error = %e, "the rewarder failed on a batch; dropping its episode");
                        table.drop_failed(stream);
                        continue;
                    }
                };
                match offered {
                    Outcome::Rewarded(rewarded) => {
                        scale.extend(&rewarded.r_g);
                        if let std::collections::hash_map::Entry::Vacant(e) = outboxes.entry(actor) {
                            e.insert(Outbox::declare(&session, &keys.rewarded(actor))?);
                        }
                        outboxes[&actor].put(rewarded.as_ref())?;
                    }
                    Outcome::Dropped(reason) => {
                        tracing::warn!(actor, ?reason, "dropping an episode stream");
                    }
                }
            }
        }
        if last_metrics.elapsed() >= Duration::from_secs(1) {
            table.expire_idle(abandoned_after);
            let stats = table.stats();
            let dt = window.0.elapsed().as_secs_f64().max(1e-9);
            let reward_scale = scale.take();
            if let Some(s) = reward_scale.filter(|s| s.vanished(config.reward.alpha, VANISHED_FRACTION)) {
                if last_vanish_warning.is_none_or(|t| t.elapsed() >= Duration::from_secs(60)) {
                    tracing::warn!(
                        p90 = s.p90,
                        alpha = config.reward.alpha,
                        "the EMD reward has vanished: 9 in 10 rewards are below {VANISHED_FRACTION} alpha, so the agent sits \
                         far from every expert atom (near-constant standardised dimensions, a sharp beta) and learns \
                         survival, not imitation"
                    );
                    last_vanish_warning = Some(Instant::now());
                }
            }
            let record = serde_json::json!({
                "kind": "progress",
                "shard": config.shard.to_string(),
                "received": &counters,
                "streams_active": table.active_streams(),
                "streams": stats,
                "rewarded_steps_per_s": (stats.rewarded_steps - window.1) as f64 / dt,
                "reward_scale": reward_scale,
                "score_queries": &score_queries,
                "expert": &fingerprint,
            });
            window = (Instant::now(), stats.rewarded_steps);
            metrics_out.put_bytes(metrics::encode(Component::RewardServer, &id, &record))?;
            last_metrics = Instant::now();
        }
    }
    Ok(())
}

/// Answers one `score` query: its score, or an error reply naming what was wrong (counted as
/// malformed); a reply that cannot be sent is only logged.
fn answer_score_query(
    query: &zenoh::query::Query,
    expert: &Arc<ExpertSet>,
    reward: &RewardConfig,
    fingerprint: &cemd_proto::expert_fingerprint::ExpertFingerprint,
    counters: &mut Counters,
) {
    let payload = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let sent = match crate::score_query::answer(expert, reward, fingerprint, &payload) {
        Ok(reply) => {
            counters.accept();
            let json = serde_json::to_vec(&reply).expect("a score reply serialises");
            query.reply(query.key_expr().clone(), json).wait()
        }
        Err(e) => {
            tracing::warn!(error = %e, "refusing a score query");
            counters.refuse(&e);
            query.reply_err(crate::score_query::error_json(&e)).wait()
        }
    };
    if let Err(e) = sent {
        tracing::warn!(error = %e, "a score reply could not be sent");
    }
}

/// Decodes one delivery into a batch this shard rewards; a malformed or implausible one is counted
/// and dropped (not offered, so its stream stays where it was, for its real next batch).
fn admit(
    delivery: &Delivery,
    shard: Shard,
    rules: &Plausibility,
    counters: &mut Counters,
) -> Option<TransitionBatch> {
    match decode::<TransitionBatch>(&delivery.payload) {
        Err(e) => {
            tracing::warn!(key = %delivery.key, error = %e, "dropping malformed transitions");
            counters.refuse(&e);
            None
        }
        Ok(batch) if !shard.owns(batch.stream.actor) => None,
        Ok(batch) => match rules.check_transitions(&batch) {
            Err(e) => {
                tracing::warn!(key = %delivery.key, error = %e, "dropping implausible transitions");
                counters.refuse_implausible(&e);
                None
            }
            Ok(()) => {
                counters.accept();
                Some(batch)
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use cemd_proto::messages::StreamId;
    use cemd_proto::wire::encode;

    use super::*;

    fn delivery(actor: u32, observation: f32) -> Delivery {
        let batch = TransitionBatch {
            run: "r".into(),
            stream: StreamId { actor, incarnation: 1, episode: 0 },
            first_step: 0,
            policy_version: 0,
            obs_dim: 2,
            act_dim: 1,
            observations: vec![observation, 0.0],
            actions: vec![0.5],
            next_observations: vec![0.0, 0.0],
            env_rewards: vec![1.0],
            terminated: false,
            truncated: false,
        };
        Delivery { key: "cemd/r/transitions/0".into(), payload: encode(&batch) }
    }

    #[test]
    fn a_shard_from_a_file_is_checked_as_the_flag_is() {
        for (index, count) in [(0, 0), (3, 2), (2, 2)] {
            let err = Shard { index, count }.validate().unwrap_err();
            assert!(err.contains(&format!("{index}/{count}")), "{err}");
            assert!(format!("{index}/{count}").parse::<Shard>().is_err());
        }
        assert!(Shard { index: 1, count: 2 }.validate().is_ok());
    }

    #[test]
    fn the_abandoned_episode_limit_must_be_a_positive_finite_time() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let config = ServerConfig { abandoned_after_s: bad, ..Default::default() };
            assert!(config.abandoned_after().unwrap_err().to_string().contains("abandoned_after_s"), "{bad}");
        }
        let config = ServerConfig { abandoned_after_s: 20.0, ..Default::default() };
        assert_eq!(config.abandoned_after().unwrap(), Duration::from_secs(20));
    }

    #[test]
    fn implausible_transitions_are_counted_by_rule_and_never_offered() {
        let rules = Plausibility::new(PlausibilityConfig::default());
        let mut counters = Counters::default();
        let shard = Shard { index: 0, count: 2 };
        assert!(admit(&delivery(0, 3.0), shard, &rules, &mut counters).is_some());
        assert!(admit(&delivery(0, 2e4), shard, &rules, &mut counters).is_none(), "|obs| beyond 1e4");
        assert!(admit(&delivery(1, 2e4), shard, &rules, &mut counters).is_none(), "another shard's");
        let garbage = Delivery { key: "k".into(), payload: vec![7; 9] };
        assert!(admit(&garbage, shard, &rules, &mut counters).is_none());
        assert_eq!(
            (counters.received, counters.accepted, counters.malformed, counters.implausible),
            (3, 1, 1, 1),
            "another shard's batch is not this server's to count"
        );
        assert_eq!(counters.implausible_by_reason.get("observations_out_of_bounds"), Some(&1));
    }

    #[test]
    fn with_its_task_named_the_server_checks_its_action_bounds_and_horizon() {
        let task = ServerConfig { env: Some("pendulum-swingup".into()), ..Default::default() };
        let rules = task.plausibility_rules().unwrap();
        let mut counters = Counters::default();
        let mut wide = decode::<TransitionBatch>(&delivery(0, 0.0).payload).unwrap();
        wide.actions[0] = 1e3;
        let wide = Delivery { key: "k".into(), payload: encode(&wide) };
        assert!(admit(&wide, Shard::default(), &rules, &mut counters).is_none());
        let mut late = decode::<TransitionBatch>(&delivery(0, 0.0).payload).unwrap();
        late.first_step = 250;
        let d = Delivery { key: "k".into(), payload: encode(&late) };
        assert!(admit(&d, Shard::default(), &rules, &mut counters).is_none(), "step 250 of a 250-step task");
        let reasons: Vec<&str> = counters.implausible_by_reason.keys().map(String::as_str).collect();
        assert_eq!(reasons, ["actions_out_of_bounds", "past_horizon"]);
        let no_task = ServerConfig::default().plausibility_rules().unwrap();
        assert!(admit(&wide, Shard::default(), &no_task, &mut counters).is_some(), "no task, no bounds");
        let bad = ServerConfig {
            plausibility: PlausibilityConfig { max_version_jump: 0, ..Default::default() },
            ..task
        };
        assert!(bad.plausibility_rules().unwrap_err().to_string().contains("max_version_jump"));
    }

    #[test]
    fn shards_parse_and_split_actors() {
        let s: Shard = "1/3".parse().unwrap();
        assert!(s.owns(1) && s.owns(4) && !s.owns(0));
        for bad in ["3/3", "1", "a/2", "0/0"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn the_horizon_is_the_tasks_unless_set() {
        let swingup = ServerConfig { env: Some("pendulum-swingup".into()), ..Default::default() };
        assert_eq!(swingup.task_reward().unwrap().horizon, Some(250));
        let explicit =
            ServerConfig { reward: RewardConfig { horizon: Some(400), ..Default::default() }, ..swingup };
        assert_eq!(explicit.task_reward().unwrap().horizon, Some(400), "an explicit T wins");
        let err = ServerConfig::default().task_reward().unwrap_err().to_string();
        assert!(err.contains("horizon T is unset") && err.contains("--env"), "{err}");
        let err = ServerConfig { env: Some("no-such-task".into()), ..Default::default() }
            .task_reward()
            .unwrap_err();
        assert!(format!("{err:#}").contains("no-such-task"), "{err:#}");
    }
}

/// `cemd-reward-server run`: a [`ServerConfig`] from a file, shorthand flags and `--set`
/// (`cemd_fabric::settings`), e.g. `--set reward.alpha=5 --set expert.state_only=true`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub settings: cemd_fabric::settings::SettingsArgs,
    /// `run`.
    #[arg(long)]
    pub run: Option<String>,
    /// `env`: the task; T is its horizon unless `reward.horizon` sets it.
    #[arg(long)]
    pub env: Option<String>,
    /// `demos`: expert demonstrations (NPZ).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// `shard`: serve the actors whose id is i modulo k (`i/k`).
    #[arg(long)]
    pub shard: Option<Shard>,
    /// `reward.horizon`: T (agent mass 1/T); default: the task's.
    #[arg(long)]
    pub horizon: Option<usize>,
    /// `expert.subsample`: keep every k-th demonstration step.
    #[arg(long)]
    pub subsample: Option<usize>,
    /// `seed`: of the expert set's subsampling offsets (the learner's run seed).
    #[arg(long)]
    pub seed: Option<u64>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl RunArgs {
    pub fn resolve(&self) -> anyhow::Result<ServerConfig> {
        use cemd_fabric::settings::assign;
        let shorthands = [
            self.run.as_ref().map(|v| assign("run", v)),
            self.env.as_ref().map(|v| assign("env", v)),
            self.demos.as_ref().map(|v| assign("demos", v)),
            self.shard.map(|v| assign("shard", v)),
            self.horizon.map(|v| assign("reward.horizon", v)),
            self.subsample.map(|v| assign("expert.subsample", v)),
            self.seed.map(|v| assign("seed", v)),
        ];
        Ok(self.settings.resolve(ServerConfig::default(), shorthands.into_iter().flatten().collect())?)
    }
}
