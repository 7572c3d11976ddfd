//! `cemd-reward-server run`: subscribes to every actor's transitions, rewards each episode stream with
//! its own greedy coupling ([`crate::streams`]) and publishes the rewarded batches for the learner.

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use cemd_fabric::{open_session, Counters, Inbox, Outbox, ZenohArgs};
use cemd_proto::demos::Demonstrations;
use cemd_proto::keys::{Component, Keys};
use cemd_proto::messages::{metrics, TransitionBatch};
use cemd_proto::wire::decode;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::streams::{Outcome, StreamTable};
use crate::{ExpertConfig, ExpertSet, RewardConfig};

/// `--shard i/k`: this server rewards the actors whose id is `i` modulo `k`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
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
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: need 0 <= i < k"));
        }
        Ok(Shard { index, count })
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
    /// Expert demonstrations (NPZ).
    pub demos: PathBuf,
    pub expert: ExpertConfig,
    pub reward: RewardConfig,
    pub shard: Shard,
    /// Seed of the expert-set selection and subsampling (must match the learner's for its metrics).
    pub seed: u64,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            run: "default".into(),
            demos: PathBuf::from("demos.npz"),
            expert: ExpertConfig::default(),
            reward: RewardConfig::default(),
            shard: Shard::default(),
            seed: 0,
        }
    }
}

/// Serves until `stop` is set.
/// An open episode no batch continued for this long belongs to a dead actor: it is dropped.
pub const ABANDONED_AFTER: Duration = Duration::from_secs(120);

/// Rewards below this fraction of alpha (at the 90th percentile) count as vanished.
pub const VANISHED_FRACTION: f64 = 1e-3;

pub fn run(config: &ServerConfig, zenoh: &ZenohArgs, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let keys = Keys::new(&config.run)?;
    // Refuse bad files and constants before joining the network.
    let demos = Demonstrations::read_npz(&config.demos)?;
    let expert = Arc::new(ExpertSet::build(&demos, &config.expert, config.seed)?);
    let mut table = StreamTable::new(expert.clone(), config.reward.clone())?;
    tracing::info!(atoms = expert.len(), dim = expert.dim(), shard = %config.shard, "expert set ready");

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
    let mut outboxes: std::collections::HashMap<u32, Outbox> = Default::default();
    let mut counters = Counters::default();
    let mut last_metrics = Instant::now();
    let mut window = (Instant::now(), 0u64);
    let mut scale = crate::RewardScale::default();
    let mut last_vanish_warning: Option<Instant> = None;

    while !stop.load(Ordering::Relaxed) {
        if let Some(delivery) = inbox.recv_timeout(Duration::from_millis(100)) {
            match decode::<TransitionBatch>(&delivery.payload) {
                Err(e) => {
                    tracing::warn!(key = %delivery.key, error = %e, "dropping malformed transitions");
                    counters.refuse(&e);
                }
                Ok(batch) if !config.shard.owns(batch.stream.actor) => {}
                Ok(batch) => {
                    counters.accept();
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
                        Outcome::Rewarded(rewarded, score) => {
                            if let Some(score) = score {
                                let record = serde_json::json!({"kind": "evaluation", "score": score});
                                metrics_out.put_bytes(metrics::encode(
                                    Component::RewardServer,
                                    &id,
                                    &record,
                                ))?;
                            }
                            if !rewarded.transitions.evaluation {
                                scale.extend(&rewarded.r_g);
                                if let std::collections::hash_map::Entry::Vacant(e) = outboxes.entry(actor) {
                                    e.insert(Outbox::declare(&session, &keys.rewarded(actor))?);
                                }
                                outboxes[&actor].put(rewarded.as_ref())?;
                            }
                        }
                        Outcome::Dropped(reason) => {
                            tracing::warn!(actor, ?reason, "dropping an episode stream");
                        }
                    }
                }
            }
        }
        if last_metrics.elapsed() >= Duration::from_secs(1) {
            table.expire_idle(ABANDONED_AFTER);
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
            });
            window = (Instant::now(), stats.rewarded_steps);
            metrics_out.put_bytes(metrics::encode(Component::RewardServer, &id, &record))?;
            last_metrics = Instant::now();
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_split_actors() {
        let s: Shard = "1/3".parse().unwrap();
        assert!(s.owns(1) && s.owns(4) && !s.owns(0));
        for bad in ["3/3", "1", "a/2", "0/0"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }
}

/// `cemd-reward-server run`: a config file and flags that override it.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// A reward-server config (TOML) with the fields of [`ServerConfig`].
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long)]
    pub run: Option<String>,
    /// Expert demonstrations (NPZ).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// Serve the actors whose id is i modulo k.
    #[arg(long)]
    pub shard: Option<Shard>,
    /// The task's horizon T (agent mass 1/T).
    #[arg(long)]
    pub horizon: Option<usize>,
    #[arg(long)]
    pub subsample: Option<usize>,
    #[arg(long)]
    pub demos_count: Option<usize>,
    #[arg(long)]
    pub state_only: bool,
    #[arg(long)]
    pub seed: Option<u64>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl RunArgs {
    pub fn resolve(&self) -> anyhow::Result<ServerConfig> {
        let mut c: ServerConfig = match &self.config {
            Some(path) => cemd_proto::config_file::load_toml(path)?,
            None => ServerConfig::default(),
        };
        if let Some(v) = &self.run {
            c.run = v.clone();
        }
        if let Some(v) = &self.demos {
            c.demos = v.clone();
        }
        if let Some(v) = self.shard {
            c.shard = v;
        }
        if let Some(v) = self.horizon {
            c.reward.horizon = v;
        }
        if let Some(v) = self.subsample {
            c.expert.subsample = v;
        }
        if let Some(v) = self.demos_count {
            c.expert.demos_count = Some(v);
        }
        if self.state_only {
            c.expert.state_only = true;
        }
        if let Some(v) = self.seed {
            c.seed = v;
        }
        Ok(c)
    }
}
