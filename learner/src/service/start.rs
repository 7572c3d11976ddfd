//! What a run starts from, made before its first loop iteration: the settings checked against the
//! task (everything that can be refused is, before any work starts), the checkpoint of a resumed
//! run, the run directory with the learner and replay, and the expert data of the method.

use std::sync::Arc;

use anyhow::bail;
use cemd_actor::env::{Env, EnvSpec};
use cemd_proto::demos::Demonstrations;
use cemd_proto::expert_fingerprint::ExpertFingerprint;
use cemd_proto::keys::Keys;
use cemd_reward_server::fingerprint::fingerprint_file;
use cemd_reward_server::ExpertSet;

use super::{RunConfig, LOG_TARGET};
use crate::evaluation::ExpertScoring;
use crate::methods::expert::ExpertTransitions;
use crate::rate_limiter::RateLimiter;
use crate::resume::{self, Progress, Restored, RunState};
use crate::run_dir::RunDir;
use crate::{Learner, ReplayBuffer, RewardSource};

/// A run's settings, checked against its task.
pub(super) struct Checked {
    /// The task, for evaluation episodes.
    pub eval_env: Box<dyn Env>,
    pub spec: EnvSpec,
    /// The config resolved for the task: what `<run_dir>/config.toml` and the checkpoint hold.
    pub config: RunConfig,
    pub keys: Keys,
    pub limiter: RateLimiter,
    pub demos: Option<Demonstrations>,
    /// What the reward server's batches must carry: the fingerprint of this learner's expert set.
    pub expert_fingerprint: Option<ExpertFingerprint>,
}

/// Resolves `config` for its task and refuses what cannot run.
pub(super) fn check(config: RunConfig) -> anyhow::Result<Checked> {
    let eval_env = cemd_actor::envs::make(&config.service.env)?;
    let spec = eval_env.spec().clone();
    let config = config.for_task(&spec);
    let RunConfig { learner: learner_cfg, service } = &config;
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
    let expert_fingerprint = match (&service.demos, learner_cfg.uses_reward_server()) {
        (Some(path), true) => {
            let f = fingerprint_file(path, &service.expert, &service.reward, learner_cfg.seed)?;
            tracing::info!(target: LOG_TARGET, expert = %f, "rewarded batches must come from this expert set");
            Some(f)
        }
        _ => None,
    };
    Ok(Checked { eval_env, spec, config, keys, limiter, demos, expert_fingerprint })
}

/// Where a run starts.
pub(super) enum Start {
    Fresh,
    /// From its checkpoint (`service.resume`).
    Resumed(Box<Restored>),
    /// Nowhere: the run to resume is at its end, and its summary stands.
    Finished,
}

/// Reads the checkpoint a resumed run continues from, refusing other settings than its own.
pub(super) fn restore(checked: &Checked) -> anyhow::Result<Start> {
    let Checked { config, spec, .. } = checked;
    let service = &config.service;
    if !service.resume {
        return Ok(Start::Fresh);
    }
    match resume::state(&service.run_dir)? {
        RunState::Fresh => {
            bail!("nothing to resume: {} holds no checkpoint", service.run_dir.display())
        }
        RunState::Finished(p) if service.total_env_steps <= p.config.service.total_env_steps => {
            resume::check_same_settings(&p.config, config)?;
            tracing::info!(target: LOG_TARGET, env_steps = p.env_steps, "the run is finished; nothing to resume");
            Ok(Start::Finished)
        }
        RunState::Interrupted(p) | RunState::Finished(p) => {
            resume::check_same_settings(&p.config, config)?;
            let capacity = config.learner.replay_capacity;
            let r = resume::load(&service.run_dir, spec.obs_dim, spec.act_dim, capacity)?;
            tracing::info!(target: LOG_TARGET, env_steps = r.progress.env_steps, updates = r.progress.updates, "resuming");
            Ok(Start::Resumed(Box::new(r)))
        }
    }
}

/// The run directory, learner and replay a run starts from: new ones, or those of its checkpoint
/// (`restored`), with the checkpoint's progress.
pub(super) fn open(
    config: &RunConfig,
    spec: &EnvSpec,
    restored: Option<Restored>,
) -> anyhow::Result<(RunDir, Learner, ReplayBuffer, Option<Progress>)> {
    let config_toml = toml::to_string(config)?;
    let run_dir = match &restored {
        Some(r) => RunDir::resume(&config.service.run_dir, &config_toml, r.progress.csv_rows)?,
        None => RunDir::create(&config.service.run_dir, &config_toml, false)?,
    };
    Ok(match restored {
        Some(r) => (run_dir, r.learner, r.replay, Some(r.progress)),
        None => (
            run_dir,
            Learner::new(&config.learner, spec.obs_dim, spec.act_dim)?,
            ReplayBuffer::new(config.learner.replay_capacity, spec.obs_dim, spec.act_dim),
            None,
        ),
    })
}

/// Gives the learner the demonstrations (for its BC error) and the expert data its method learns
/// from, and prefills a fresh run's replay with it; returns the true EMD's scoring of evaluations.
pub(super) fn expert_data(
    checked: &Checked,
    learner: &mut Learner,
    replay: &mut ReplayBuffer,
    fresh: bool,
) -> anyhow::Result<Option<ExpertScoring>> {
    let Checked { config, spec, demos, .. } = checked;
    let (learner_cfg, service) = (&config.learner, &config.service);
    let Some(d) = demos else { return Ok(None) };
    learner.set_expert_demos(&d.observations, &d.actions)?;
    let expert = ExpertSet::build(d, &service.expert, learner_cfg.seed)?;
    // A resumed run's replay already holds its prefill.
    let prefill = if fresh { learner_cfg.expert_prefill } else { 0 };
    if learner.method().needs_expert() || prefill > 0 {
        let selection = crate::methods::expert_selection(
            learner_cfg.effective_variant(),
            d,
            &expert,
            service.expert.subsample,
        );
        let transitions = ExpertTransitions::build(d, &selection, spec.horizon)?;
        tracing::info!(
            target: LOG_TARGET,
            pairs = transitions.num_pairs(),
            transitions = transitions.num_transitions(),
            "expert data of the method"
        );
        if prefill > 0 {
            let alpha = service.reward.alpha as f32;
            let stored = crate::methods::prefill::prefill(replay, &transitions, prefill, alpha)?;
            tracing::info!(target: LOG_TARGET, rows = stored, reward = alpha, "replay prefilled with the expert's transitions");
        }
        if learner.method().needs_expert() {
            learner.set_expert_transitions(transitions)?;
        }
    }
    Ok(Some(ExpertScoring { expert: Arc::new(expert), reward: service.reward.clone() }))
}
