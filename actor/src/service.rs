//! `cemd-actor run`: one actor process on the Zenoh fabric. It steps K environments with the newest
//! policy it holds (uniform random until the first broadcast), publishes each episode's batches in
//! order, and pauses while the learner's rate limiter says the actors are far enough ahead.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use cemd_fabric::channel::Delivery;
use cemd_fabric::{open_session, Counters, Inbox, Outbox, ZenohArgs};
use cemd_proto::keys::{Component, Keys};
use cemd_proto::messages::{metrics, Pace, PolicyWeights};
use cemd_proto::policy::PolicyNet;
use cemd_proto::wire::decode;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::rollout::{check_policy_fits, Rollout, RolloutConfig};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    pub run: String,
    /// This actor's id: its key is `cemd/<run>/transitions/<id>`.
    pub id: u32,
    pub rollout: RolloutConfig,
    /// Stop after this many env steps (0: run until stopped).
    pub max_env_steps: u64,
    /// Wait for the learner's first pace message before stepping (off only for tests of the
    /// reward server alone).
    pub wait_for_learner: bool,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            run: "default".into(),
            id: 0,
            rollout: RolloutConfig::default(),
            max_env_steps: 0,
            wait_for_learner: true,
        }
    }
}

/// The newest policy this actor holds (Acme's variable client).
struct PolicySlot {
    net: Option<PolicyNet>,
    version: u64,
    counters: Counters,
}

impl PolicySlot {
    /// Keeps the payload if it is a valid, newer policy that fits the environment.
    fn offer(&mut self, payload: &[u8], spec: &crate::env::EnvSpec) {
        let parsed = decode::<PolicyWeights>(payload).map_err(|e| e.to_string()).and_then(|w| {
            let (net, _) = PolicyNet::from_safetensors(&w.safetensors).map_err(|e| e.to_string())?;
            check_policy_fits(spec, &net).map_err(|e| e.to_string())?;
            Ok((w.version, net))
        });
        match parsed {
            Ok((version, net)) => {
                self.counters.accept();
                if version > self.version {
                    self.net = Some(net);
                    self.version = version;
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "dropping malformed policy");
                self.counters.refuse(&e);
            }
        }
    }
}

/// The newest pace message queued, if any arrived since the last call; refused ones are counted.
fn newest_pace(inbox: &Inbox, counters: &mut Counters) -> Option<Pace> {
    let mut pace = None;
    while let Some(Delivery { key, payload }) = inbox.try_recv() {
        match decode::<Pace>(&payload) {
            Ok(p) => {
                counters.accept();
                pace = Some(p);
            }
            Err(e) => {
                tracing::warn!(%key, error = %e, "dropping malformed pace message");
                counters.refuse(&e);
            }
        }
    }
    pace
}

/// Runs the actor until `stop` is set or `max_env_steps` are done.
pub fn run(config: &ActorConfig, zenoh: &ZenohArgs, stop: Arc<AtomicBool>) -> anyhow::Result<u64> {
    let keys = Keys::new(&config.run)?;
    let incarnation = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0);
    let mut rollout = Rollout::new(config.rollout.clone(), &config.run, config.id, incarnation)?;
    let spec = rollout.spec().clone();

    let session = open_session(zenoh)?;
    let id = config.id.to_string();
    let policy_inbox = Inbox::subscribe(&session, &keys.policy())?;
    let pace_inbox = Inbox::subscribe(&session, &keys.pace())?;
    let out = Outbox::declare(&session, &keys.transitions(config.id))?;
    let metrics_out = Outbox::declare(&session, &keys.metrics(Component::Actor, &id)?)?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Actor, &id)?)
        .wait()
        .map_err(anyhow::Error::msg)?;

    let mut policy = PolicySlot { net: None, version: 0, counters: Counters::default() };
    // A late joiner fetches the newest weights instead of waiting for the next broadcast.
    if let Ok(replies) = session.get(keys.policy()).timeout(Duration::from_secs(2)).wait() {
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                policy.offer(&sample.payload().to_bytes(), &spec);
            }
        }
    }
    tracing::info!(actor = config.id, env = %spec.name, policy_version = policy.version, "actor started");

    let mut pace = None::<Pace>;
    let mut pace_counters = Counters::default();
    // Steps sent before the learner's present life: a restarted learner counts receipts from 0,
    // so this actor counts its steps in flight from when it saw that.
    let (mut sent_before_learner, mut last_received) = (0u64, 0u64);
    let (mut batches, mut finished) = (Vec::new(), Vec::new());
    let mut env_steps = 0u64;
    let mut returns = Vec::new();
    let (mut last_metrics, mut window_steps) = (Instant::now(), 0u64);
    while !stop.load(Ordering::Relaxed) && (config.max_env_steps == 0 || env_steps < config.max_env_steps) {
        while let Some(d) = policy_inbox.try_recv() {
            policy.offer(&d.payload, &spec);
        }
        if let Some(p) = newest_pace(&pace_inbox, &mut pace_counters) {
            let received = p.received_of(config.id);
            if received < last_received {
                tracing::info!(actor = config.id, "the learner restarted; counting steps in flight afresh");
                sent_before_learner = env_steps;
            }
            last_received = received;
            pace = Some(p);
        }
        let paused = match &pace {
            None => config.wait_for_learner,
            Some(p) => p.holds_back(config.id, env_steps - sent_before_learner),
        };
        if paused {
            rollout.flush_partial(&mut batches);
            for batch in batches.drain(..) {
                out.put(&batch)?;
            }
            std::thread::sleep(Duration::from_millis(2));
        } else {
            rollout.step_all(policy.net.as_ref(), policy.version, &mut batches, &mut finished)?;
            let stepped = config.rollout.num_envs as u64;
            env_steps += stepped;
            window_steps += stepped;
            for batch in batches.drain(..) {
                out.put(&batch)?;
            }
            returns.extend(finished.drain(..).map(|e| e.env_return));
        }
        if last_metrics.elapsed() >= Duration::from_secs(1) {
            let dt = last_metrics.elapsed().as_secs_f64();
            let mean_return =
                (!returns.is_empty()).then(|| returns.iter().sum::<f64>() / returns.len() as f64);
            let record = serde_json::json!({
                "kind": "progress",
                "env_steps": env_steps,
                "env_steps_per_s": window_steps as f64 / dt,
                "episodes": returns.len(),
                "mean_return": mean_return,
                "policy_version": policy.version,
                "paused": paused,
                "policy_messages": &policy.counters,
                "pace_messages": &pace_counters,
            });
            metrics_out.put_bytes(metrics::encode(Component::Actor, &id, &record))?;
            returns.clear();
            (last_metrics, window_steps) = (Instant::now(), 0);
        }
    }
    Ok(env_steps)
}

/// `cemd-actor run`: a config file and flags that override it.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// An actor config (TOML) with the fields of [`ActorConfig`].
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    #[arg(long)]
    pub run: Option<String>,
    /// Actor id (unique within the run).
    #[arg(long)]
    pub id: Option<u32>,
    #[arg(long)]
    pub env: Option<String>,
    /// Environments stepped by this process.
    #[arg(long)]
    pub envs: Option<usize>,
    /// Exploration noise (times the action bound).
    #[arg(long)]
    pub noise: Option<f32>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Stop after this many env steps.
    #[arg(long)]
    pub max_steps: Option<u64>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl RunArgs {
    pub fn resolve(&self) -> anyhow::Result<ActorConfig> {
        let mut c: ActorConfig = match &self.config {
            Some(path) => cemd_proto::config_file::load_toml(path)?,
            None => ActorConfig::default(),
        };
        if let Some(v) = &self.run {
            c.run = v.clone();
        }
        if let Some(v) = self.id {
            c.id = v;
        }
        if let Some(v) = &self.env {
            c.rollout.env = v.clone();
        }
        if let Some(v) = self.envs {
            c.rollout.num_envs = v;
        }
        if let Some(v) = self.noise {
            c.rollout.exploration_noise = v;
        }
        if let Some(v) = self.seed {
            c.rollout.seed = v;
        }
        if let Some(v) = self.max_steps {
            c.max_env_steps = v;
        }
        Ok(c)
    }
}
