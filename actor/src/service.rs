//! `cemd-actor run`: one actor process on the Zenoh fabric. It steps K environments with the newest
//! policy it holds (uniform random until the first broadcast), publishes each episode's batches in
//! order, and pauses while the learner's rate limiter says the actors are far enough ahead.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use cemd_fabric::channel::Delivery;
use cemd_fabric::{open_session, Counters, Inbox, Outbox, ZenohArgs};
use cemd_proto::keys::{Component, Keys};
use cemd_proto::messages::{metrics, Pace, PolicyWeights};
use cemd_proto::plausible::{check_policy_version, PlausibilityConfig};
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
    /// Policy messages whose version jumps (`max_version_jump`), goes back without a learner
    /// restart, or disagrees with its weights are refused and counted, never acted with.
    pub plausibility: PlausibilityConfig,
    /// Steps still not received this long after the learner last took one of this actor's (while
    /// its pace messages keep coming and the actor is held back) are written off as lost: a reward
    /// server or router that died, or a dropped episode, lost them, and counting them in flight for
    /// ever would hold the actor back for ever (`steps_written_off` in its metrics).
    pub lost_after_s: f64,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            run: "default".into(),
            id: 0,
            rollout: RolloutConfig::default(),
            max_env_steps: 0,
            wait_for_learner: true,
            plausibility: PlausibilityConfig::default(),
            lost_after_s: 5.0,
        }
    }
}

/// The newest policy this actor holds (Acme's variable client).
struct PolicySlot {
    net: Option<PolicyNet>,
    version: u64,
    /// Policies dropped because they gave a non-finite action.
    dropped_nonfinite: u64,
    /// The version new policies are checked against: `None` before the first one and after the
    /// learner restarted.
    anchor: Option<u64>,
    plausibility: PlausibilityConfig,
    counters: Counters,
}

impl PolicySlot {
    fn new(plausibility: PlausibilityConfig) -> Self {
        PolicySlot {
            net: None,
            version: 0,
            dropped_nonfinite: 0,
            anchor: None,
            plausibility,
            counters: Counters::default(),
        }
    }

    /// Keeps the payload if it is a valid, plausible, newer policy that fits the environment.
    fn offer(&mut self, payload: &[u8], spec: &crate::env::EnvSpec) {
        let parsed = decode::<PolicyWeights>(payload).map_err(|e| e.to_string()).and_then(|w| {
            let (net, embedded) = PolicyNet::from_safetensors(&w.safetensors).map_err(|e| e.to_string())?;
            check_policy_fits(spec, &net).map_err(|e| e.to_string())?;
            Ok((w, embedded, net))
        });
        let (weights, embedded, net) = match parsed {
            Ok(parsed) => parsed,
            Err(e) => {
                tracing::warn!(error = %e, "dropping malformed policy");
                self.counters.refuse(&e);
                return;
            }
        };
        if let Err(e) = check_policy_version(&self.plausibility, self.anchor, &weights, embedded) {
            tracing::warn!(error = %e, "dropping implausible policy");
            self.counters.refuse_implausible(&e);
            return;
        }
        self.counters.accept();
        if self.anchor.is_none_or(|held| weights.version > held) {
            self.net = Some(net);
            self.version = weights.version;
            self.anchor = Some(weights.version);
        }
    }

    /// The policy held gave a non-finite action: it is dropped, and the actor acts at random
    /// (version 0) until a newer one comes.
    fn drop_nonfinite(&mut self) {
        if self.net.take().is_some() {
            tracing::warn!(version = self.version, "the policy gave a non-finite action; dropping it");
            self.dropped_nonfinite += 1;
            self.version = 0;
        }
    }

    /// The learner restarted: it goes on from its checkpoint's version, which may be older than the
    /// one held, so the next policy is taken whatever its version (the one held is kept till then).
    fn follow_restarted_learner(&mut self) {
        self.anchor = None;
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

/// This actor's steps as the learner counts them, so that it knows how many are still in flight
/// (sent, not yet received) and pauses when the learner's pace says so.
///
/// The learner counts receipts per actor id over its own life, so the count starts where the
/// learner's stands when the actor first hears it (a restarted actor's predecessor's steps are not
/// this one's), starts again where a restarted learner's stands, and drops steps that will never
/// arrive: lost on the way (a dead reward server or router) or dropped with their episode.
#[derive(Debug)]
struct InFlight {
    /// Steps sent in the learner's present count; `None` before the first pace message.
    sent: Option<u64>,
    /// Steps sent before the first pace message.
    unpaced: u64,
    /// What the newest pace message said the learner had received of this actor.
    received: u64,
    /// When the learner last took one of this actor's steps (or nothing was in flight).
    progress_at: Instant,
    /// When the newest pace message arrived.
    pace_at: Instant,
    lost_after: Duration,
    /// Steps given up as lost, over the actor's life.
    written_off: u64,
}

/// What a pace message told the actor.
#[derive(Debug, PartialEq)]
enum PaceNews {
    Nothing,
    /// The learner restarted: its receipts went back.
    LearnerRestarted,
}

impl InFlight {
    fn new(lost_after: Duration, now: Instant) -> Self {
        InFlight {
            sent: None,
            unpaced: 0,
            received: 0,
            progress_at: now,
            pace_at: now,
            lost_after,
            written_off: 0,
        }
    }

    fn in_flight(&self) -> u64 {
        self.sent.map_or(self.unpaced, |s| s.saturating_sub(self.received))
    }

    fn on_sent(&mut self, steps: u64, now: Instant) {
        if self.in_flight() == 0 {
            self.progress_at = now;
        }
        match &mut self.sent {
            Some(s) => *s += steps,
            None => self.unpaced += steps,
        }
    }

    fn on_pace(&mut self, pace: &Pace, actor: u32, now: Instant) -> PaceNews {
        let received = pace.received_of(actor);
        let news = match self.sent {
            None => {
                self.sent = Some(received.max(self.unpaced));
                PaceNews::Nothing
            }
            Some(_) if received < self.received => {
                self.sent = Some(received);
                PaceNews::LearnerRestarted
            }
            Some(_) => PaceNews::Nothing,
        };
        if received != self.received || self.in_flight_with(received) == 0 {
            self.progress_at = now;
        }
        self.received = received;
        self.pace_at = now;
        news
    }

    fn in_flight_with(&self, received: u64) -> u64 {
        self.sent.map_or(self.unpaced, |s| s.saturating_sub(received))
    }

    fn holds_back(&self, pace: &Pace, actor: u32) -> bool {
        pace.holds_back(actor, self.sent.unwrap_or(self.unpaced))
    }

    /// Writes off the steps in flight if the learner, still pacing, has taken none of them for
    /// `lost_after`; returns how many.
    fn write_off_lost(&mut self) -> Option<u64> {
        let stuck = self.in_flight();
        if stuck == 0 || self.pace_at.saturating_duration_since(self.progress_at) < self.lost_after {
            return None;
        }
        self.sent = Some(self.received);
        self.written_off += stuck;
        self.progress_at = self.pace_at;
        Some(stuck)
    }
}

/// Runs the actor until `stop` is set or `max_env_steps` are done.
pub fn run(config: &ActorConfig, zenoh: &ZenohArgs, stop: Arc<AtomicBool>) -> anyhow::Result<u64> {
    let keys = Keys::new(&config.run)?;
    let lost_after =
        Duration::try_from_secs_f64(config.lost_after_s).ok().filter(|d| !d.is_zero()).with_context(
            || format!("lost_after_s must be a positive number of seconds, got {}", config.lost_after_s),
        )?;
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

    config.plausibility.validate().map_err(anyhow::Error::msg)?;
    let mut policy = PolicySlot::new(config.plausibility.clone());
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
    let mut in_flight = InFlight::new(lost_after, Instant::now());
    let (mut batches, mut finished) = (Vec::new(), Vec::new());
    let mut env_steps = 0u64;
    let mut returns = Vec::new();
    let (mut last_metrics, mut window_steps) = (Instant::now(), 0u64);
    while !stop.load(Ordering::Relaxed) && (config.max_env_steps == 0 || env_steps < config.max_env_steps) {
        // Pace first: a restart it shows must be known before the restarted learner's policies.
        if let Some(p) = newest_pace(&pace_inbox, &mut pace_counters) {
            if in_flight.on_pace(&p, config.id, Instant::now()) == PaceNews::LearnerRestarted {
                tracing::info!(actor = config.id, "the learner restarted; counting steps in flight afresh");
                policy.follow_restarted_learner();
            }
            pace = Some(p);
        }
        while let Some(d) = policy_inbox.try_recv() {
            policy.offer(&d.payload, &spec);
        }
        let paused = match &pace {
            None => config.wait_for_learner,
            Some(p) => in_flight.holds_back(p, config.id),
        };
        if paused {
            if let Some(lost) = in_flight.write_off_lost() {
                tracing::warn!(
                    actor = config.id,
                    lost,
                    "the learner took none of the steps in flight for {} s: writing them off as lost",
                    config.lost_after_s
                );
            }
            rollout.flush_partial(&mut batches);
            for batch in batches.drain(..) {
                out.put(&batch)?;
            }
            std::thread::sleep(Duration::from_millis(2));
        } else {
            let nonfinite = rollout.nonfinite_actions();
            rollout.step_all(policy.net.as_ref(), policy.version, &mut batches, &mut finished)?;
            if rollout.nonfinite_actions() > nonfinite {
                policy.drop_nonfinite();
            }
            let stepped = config.rollout.num_envs as u64;
            env_steps += stepped;
            in_flight.on_sent(stepped, Instant::now());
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
                "policies_dropped_nonfinite": policy.dropped_nonfinite,
                "pace_messages": &pace_counters,
                "steps_in_flight": in_flight.in_flight(),
                "steps_written_off": in_flight.written_off,
            });
            metrics_out.put_bytes(metrics::encode(Component::Actor, &id, &record))?;
            returns.clear();
            (last_metrics, window_steps) = (Instant::now(), 0);
        }
    }
    Ok(env_steps)
}

/// `cemd-actor run`: an [`ActorConfig`] from a file, shorthand flags and `--set`
/// (`cemd_fabric::settings`), e.g. `--set rollout.exploration_noise=0.2`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub settings: cemd_fabric::settings::SettingsArgs,
    /// `run`.
    #[arg(long)]
    pub run: Option<String>,
    /// `id`: the actor's id, unique within the run.
    #[arg(long)]
    pub id: Option<u32>,
    /// `rollout.env`.
    #[arg(long)]
    pub env: Option<String>,
    /// `rollout.num_envs`: environments stepped by this process.
    #[arg(long)]
    pub envs: Option<usize>,
    /// `rollout.seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// `max_env_steps`: stop after this many env steps (0: never).
    #[arg(long)]
    pub max_steps: Option<u64>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl RunArgs {
    pub fn resolve(&self) -> anyhow::Result<ActorConfig> {
        use cemd_fabric::settings::assign;
        let shorthands = [
            self.run.as_ref().map(|v| assign("run", v)),
            self.id.map(|v| assign("id", v)),
            self.env.as_ref().map(|v| assign("rollout.env", v)),
            self.envs.map(|v| assign("rollout.num_envs", v)),
            self.seed.map(|v| assign("rollout.seed", v)),
            self.max_steps.map(|v| assign("max_env_steps", v)),
        ];
        Ok(self.settings.resolve(ActorConfig::default(), shorthands.into_iter().flatten().collect())?)
    }
}

#[cfg(test)]
mod tests {
    use cemd_proto::policy::PolicySpec;
    use cemd_proto::wire::encode;

    use super::*;
    use crate::env::EnvSpec;

    fn spec() -> EnvSpec {
        crate::envs::make("inverted-pendulum").unwrap().spec().clone()
    }

    /// A policy message for `spec` whose safetensors carry `embedded` as their version.
    fn weights(spec: &EnvSpec, version: u64, learner_step: u64, embedded: u64) -> Vec<u8> {
        let shape = PolicySpec { hidden: vec![3], ..PolicySpec::new(spec.obs_dim, spec.act_dim) };
        let layers = shape.layer_dims().iter().map(|&(i, o)| (vec![0.1; i * o], vec![0.0; o])).collect();
        let net = PolicyNet::from_layers(shape, layers).unwrap();
        encode(&PolicyWeights {
            run: "r".into(),
            version,
            learner_step,
            safetensors: net.to_safetensors(embedded),
        })
    }

    #[test]
    fn implausible_policy_versions_are_counted_and_never_acted_with() {
        let spec = spec();
        let mut slot = PolicySlot::new(PlausibilityConfig::default());
        slot.offer(&weights(&spec, 100, 100, 100), &spec);
        slot.offer(&weights(&spec, 200, 230, 200), &spec);
        assert_eq!(slot.version, 200);
        slot.offer(&weights(&spec, 150, 150, 150), &spec);
        slot.offer(&weights(&spec, 200_201, 200_201, 200_201), &spec);
        slot.offer(&weights(&spec, 300, 300, 7), &spec);
        slot.offer(&weights(&spec, 400, 10, 400), &spec);
        assert_eq!(slot.version, 200, "none of the four was taken");
        slot.offer(&weights(&spec, 200, 200, 200), &spec);
        assert_eq!(slot.version, 200, "a repeat changes nothing");
        let c = &slot.counters;
        assert_eq!((c.received, c.accepted, c.malformed, c.implausible), (7, 3, 0, 4), "{c:?}");
        let reasons: Vec<&str> = c.implausible_by_reason.keys().map(String::as_str).collect();
        assert_eq!(
            reasons,
            ["version_ahead_of_learner", "version_jump", "version_mismatch", "version_went_back"]
        );
    }

    #[test]
    fn a_policy_whose_finite_weights_overflow_is_dropped_and_the_actor_goes_on() {
        let spec = spec();
        // Hidden units at 3e38, weighted +3e38 and -3e38: inf - inf, a NaN action for any input.
        let shape = PolicySpec { hidden: vec![2], ..PolicySpec::new(spec.obs_dim, spec.act_dim) };
        let layers = vec![(vec![0.0; spec.obs_dim * 2], vec![3e38, 3e38]), (vec![3e38, -3e38], vec![0.0])];
        let net = PolicyNet::from_layers(shape, layers).unwrap();
        let mut out = [0.0];
        net.act(&vec![0.1; spec.obs_dim], &mut out).unwrap();
        assert!(out[0].is_nan());
        let config = RolloutConfig { env: "inverted-pendulum".into(), ..Default::default() };
        let mut rollout = Rollout::new(config, "r", 0, 1).unwrap();
        let (mut batches, mut finished) = (Vec::new(), Vec::new());
        for _ in 0..3 {
            rollout.step_all(Some(&net), 9, &mut batches, &mut finished).unwrap();
        }
        assert_eq!(rollout.nonfinite_actions(), 3, "each step taken at random instead");

        let mut slot = PolicySlot::new(PlausibilityConfig::default());
        let bytes = |version: u64, net: &PolicyNet| {
            encode(&PolicyWeights {
                run: "r".into(),
                version,
                learner_step: version,
                safetensors: net.to_safetensors(version),
            })
        };
        slot.offer(&bytes(100, &net), &spec);
        assert_eq!(slot.version, 100);
        slot.drop_nonfinite();
        assert!(slot.net.is_none());
        assert_eq!((slot.version, slot.dropped_nonfinite), (0, 1), "random actions are version 0");
        slot.offer(&bytes(100, &net), &spec);
        assert!(slot.net.is_none(), "the dropped version is not taken again");
        slot.offer(&weights(&spec, 200, 200, 200), &spec);
        assert_eq!(slot.version, 200, "a newer one is");
    }

    fn pace(received: u64, allowed: u64, mine: u64) -> Pace {
        Pace {
            env_steps_received: received,
            env_steps_allowed: allowed,
            learner_step: 0,
            received_by_actor: vec![(0, mine)],
        }
    }

    #[test]
    fn steps_the_learner_never_takes_are_written_off_and_the_actor_goes_on() {
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let mut f = InFlight::new(Duration::from_secs(5), t0);
        assert_eq!(f.on_pace(&pace(0, 500, 0), 0, at(0.0)), PaceNews::Nothing);
        f.on_sent(500, at(0.1));
        assert!(f.holds_back(&pace(0, 500, 0), 0), "500 in flight reach the allowance");
        // The learner takes 200 of them; the other 300 were lost (a reward server died).
        f.on_pace(&pace(200, 700, 200), 0, at(1.0));
        f.on_sent(200, at(1.1));
        let stalled = pace(200, 700, 200);
        for s in [2.0, 4.0, 5.9] {
            f.on_pace(&stalled, 0, at(s));
            assert!(f.holds_back(&stalled, 0));
            assert_eq!(f.write_off_lost(), None, "not yet {s} s after the last receipt");
        }
        f.on_pace(&stalled, 0, at(6.1));
        assert_eq!(f.write_off_lost(), Some(500), "5 s with no receipt while the learner still paces");
        assert!(!f.holds_back(&stalled, 0), "nothing in flight: the actor steps again");
        assert_eq!((f.in_flight(), f.written_off), (0, 500));
        f.on_sent(100, at(6.2));
        f.on_pace(&pace(300, 800, 300), 0, at(6.3));
        assert_eq!(f.in_flight(), 0);
    }

    #[test]
    fn steps_in_flight_while_the_learner_is_silent_or_taking_them_are_kept() {
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let mut f = InFlight::new(Duration::from_secs(5), t0);
        f.on_pace(&pace(0, 100, 0), 0, at(0.0));
        f.on_sent(100, at(0.0));
        // No pace for 10 s (the learner writes a checkpoint): nothing is written off.
        assert_eq!(f.write_off_lost(), None);
        // The learner takes a few steps every second: they are on their way, not lost.
        for s in 1..12 {
            f.on_pace(&pace(s * 5, 100, s * 5), 0, at(10.0 + s as f64));
            assert_eq!(f.write_off_lost(), None);
        }
        assert_eq!(f.in_flight(), 45);
    }

    #[test]
    fn a_restarted_actor_counts_from_the_learners_receipts_and_a_restarted_learner_from_its_own() {
        let t0 = Instant::now();
        let mut f = InFlight::new(Duration::from_secs(5), t0);
        // The learner took 3000 steps of this id's previous life: none of them is this life's.
        f.on_pace(&pace(6000, 6500, 3000), 0, t0);
        assert_eq!(f.in_flight(), 0);
        f.on_sent(500, t0);
        assert!(f.holds_back(&pace(6000, 6500, 3000), 0), "its own 500 in flight count at once");
        assert_eq!(f.on_pace(&pace(40, 600, 40), 0, t0), PaceNews::LearnerRestarted);
        assert_eq!(f.in_flight(), 0);
    }

    #[test]
    fn after_a_learner_restart_its_older_versions_are_taken() {
        let spec = spec();
        let mut slot = PolicySlot::new(PlausibilityConfig::default());
        slot.offer(&weights(&spec, 5000, 5000, 5000), &spec);
        slot.offer(&weights(&spec, 4000, 4000, 4000), &spec);
        assert_eq!((slot.version, slot.counters.implausible), (5000, 1), "no restart seen: refused");
        slot.follow_restarted_learner();
        assert_eq!(slot.version, 5000, "the policy held is kept until the restarted learner's comes");
        slot.offer(&weights(&spec, 4100, 4100, 4100), &spec);
        slot.offer(&weights(&spec, 4200, 4200, 4200), &spec);
        assert_eq!((slot.version, slot.counters.accepted), (4200, 3));
    }
}
