//! `cemd quickstart`: the whole method on a fast task, end to end, on one machine:
//! 1. train a TD3 expert on the environment's reward (`cemd expert`);
//! 2. record 5 deterministic expert episodes as demonstrations;
//! 3. train CEMD-4 from those demonstrations alone, with 2 actors;
//! 4. evaluate both on the same episodes and report return, normalized return and true EMD.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use cemd_learner::evaluation::{evaluate, ExpertScoring};
use cemd_learner::plots::{compare_returns, read_csv_series, Curve};
use cemd_learner::{LearnerConfig, RewardSource, Variant};
use cemd_proto::demos::Demonstrations;
use cemd_reward_server::{ExpertSet, RewardConfig};
use serde::Serialize;

use crate::config::UpConfig;
use crate::demos::{load_policy, record};
use crate::up::up;

#[derive(Debug, Clone, clap::Args)]
pub struct QuickstartArgs {
    /// Task: `inverted-pendulum` (default: TD3 masters it in a few thousand steps, so the
    /// whole quickstart fits in minutes on two cores) or `pendulum-swingup` (needs far more steps).
    #[arg(long, default_value = "inverted-pendulum")]
    pub env: String,
    /// Env steps of expert training.
    #[arg(long, default_value_t = 10_000)]
    pub expert_steps: u64,
    /// Env steps of CEMD-4 training.
    #[arg(long, default_value_t = 30_000)]
    pub imitation_steps: u64,
    /// Demonstration episodes.
    #[arg(long, default_value_t = 5)]
    pub demos: usize,
    /// Actor processes of the CEMD run.
    #[arg(long, default_value_t = 2)]
    pub actors: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Episodes of the final evaluation.
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    #[arg(long, default_value = "runs/quickstart")]
    pub run_dir: PathBuf,
    /// Port of the embedded Zenoh router on 127.0.0.1.
    #[arg(long, default_value_t = 7447)]
    pub port: u16,
}

/// `summary.json` of the quickstart.
#[derive(Debug, Clone, Serialize)]
pub struct QuickstartSummary {
    pub env: String,
    pub expert_return: f64,
    pub agent_return: f64,
    pub normalized_return: f64,
    pub emd_exact: f64,
    pub expert_emd_exact: f64,
    pub demos_path: PathBuf,
    pub expert_run: PathBuf,
    pub agent_run: PathBuf,
    pub wall_s: f64,
}

fn phase_config(args: &QuickstartArgs, phase: &str) -> UpConfig {
    let small = UpConfig::default();
    UpConfig {
        run: format!("quickstart-{phase}"),
        env: args.env.clone(),
        seed: args.seed,
        run_dir: args.run_dir.join(phase),
        router: format!("tcp/127.0.0.1:{}", args.port),
        eval_every: 2500,
        eval_episodes: 5,
        ..small
    }
}

pub fn quickstart(args: &QuickstartArgs, stop: &AtomicBool) -> anyhow::Result<QuickstartSummary> {
    let started = std::time::Instant::now();
    std::fs::create_dir_all(&args.run_dir).with_context(|| format!("creating {}", args.run_dir.display()))?;

    eprintln!("[1/4] training a TD3 expert on {} ({} env steps)", args.env, args.expert_steps);
    // TD3 masters the task within a few thousand updates and then oscillates, so the expert is
    // evaluated often and its best-evaluated policy records the demonstrations.
    let expert_cfg = UpConfig {
        actors: 1,
        eval_every: 1000,
        total_env_steps: args.expert_steps,
        learner: LearnerConfig { reward_source: RewardSource::Env, ..Default::default() },
        ..phase_config(args, "expert")
    };
    let expert_run = up(&expert_cfg, stop, true)?;

    eprintln!("[2/4] recording {} expert demonstrations", args.demos);
    let demos_path = args.run_dir.join("demos.npz");
    // The expert is the best-evaluated policy of its run (TD3 on this task oscillates).
    let expert_policy = expert_run.best_policy_path.clone().unwrap_or(expert_run.policy_path.clone());
    let recorded = record(&args.env, &expert_policy, args.demos, args.seed ^ 0xD3, &demos_path)?;
    tracing::info!(mean_return = recorded.mean_return, "demonstrations recorded");

    eprintln!(
        "[3/4] training CEMD-4 from the demonstrations with {} actors ({} env steps)",
        args.actors, args.imitation_steps
    );
    let agent_cfg = UpConfig {
        actors: args.actors,
        total_env_steps: args.imitation_steps,
        demos: Some(demos_path.clone()),
        learner: LearnerConfig {
            variant: Variant::Cemd4,
            reward_source: RewardSource::Emd,
            ..Default::default()
        },
        ..phase_config(args, "cemd4")
    };
    let agent_run = up(&agent_cfg, stop, true)?;

    eprintln!("[4/4] evaluating expert and agent on the same {} episodes", args.eval_episodes);
    let demos = Demonstrations::read_npz(&demos_path)?;
    let mut env = cemd_actor::envs::make(&args.env)?;
    let horizon = env.spec().horizon;
    let scoring = ExpertScoring {
        expert: Arc::new(ExpertSet::build(&demos, &agent_cfg.expert, args.seed)?),
        reward: RewardConfig { horizon, ..agent_cfg.reward.clone() },
    };
    let eval_seed = args.seed ^ 0x5EED;
    let expert =
        evaluate(env.as_mut(), &load_policy(&expert_policy)?, args.eval_episodes, eval_seed, Some(&scoring))?;
    // The agent is selected by true EMD to the demonstrations alone (it never sees the env reward).
    let agent_policy = agent_run.best_policy_path.clone().unwrap_or(agent_run.policy_path.clone());
    let agent =
        evaluate(env.as_mut(), &load_policy(&agent_policy)?, args.eval_episodes, eval_seed, Some(&scoring))?;
    let summary = QuickstartSummary {
        env: args.env.clone(),
        expert_return: expert.mean_return,
        agent_return: agent.mean_return,
        normalized_return: agent.mean_return / expert.mean_return,
        emd_exact: agent.mean_emd.unwrap_or(f64::NAN),
        expert_emd_exact: expert.mean_emd.unwrap_or(f64::NAN),
        demos_path,
        expert_run: expert_cfg.run_dir.clone(),
        agent_run: agent_cfg.run_dir.clone(),
        wall_s: started.elapsed().as_secs_f64(),
    };
    std::fs::write(args.run_dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
    let curves = vec![
        Curve {
            label: "TD3 expert (env reward)".into(),
            points: read_csv_series(&expert_cfg.run_dir.join("metrics.csv"), "eval_return")
                .map_err(anyhow::Error::msg)?,
        },
        Curve {
            label: "CEMD-4 (5 demonstrations)".into(),
            points: read_csv_series(&agent_cfg.run_dir.join("metrics.csv"), "eval_return")
                .map_err(anyhow::Error::msg)?,
        },
    ];
    let title = format!("cemd quickstart on {}", args.env);
    compare_returns(
        &curves,
        Some(("final expert", expert.mean_return)),
        &title,
        &args.run_dir.join("quickstart"),
    )
    .map_err(anyhow::Error::msg)?;
    Ok(summary)
}

/// The table the quickstart prints.
pub fn table(s: &QuickstartSummary) -> String {
    format!(
        "| {:<17} | {:>10} |\n|{:-<19}|{:-<12}|\n| expert return     | {:>10.2} |\n| agent return      | {:>10.2} |\n| normalized return | {:>10.3} |\n| true EMD (agent)  | {:>10.4} |\n| true EMD (expert) | {:>10.4} |\n",
        "quickstart", s.env, "", "", s.expert_return, s.agent_return, s.normalized_return, s.emd_exact, s.expert_emd_exact
    )
}
