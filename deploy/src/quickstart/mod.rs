//! `cemd quickstart`: the whole method on a fast task, end to end, on one machine:
//! 1. the expert: by default the shipped one (`experts/<task>/`: its policy and its 5
//!    demonstrations); with `--train-expert`, a TD3 expert trained on the environment's reward
//!    (`cemd expert`) from fresh seeds until an attempt masters the task, and 5 deterministic
//!    episodes of it recorded as demonstrations;
//! 2. train CEMD-4 from those demonstrations alone, with 2 actors, on the task's settings
//!    ([`preset`]: the cart-poles' own, PWIL's on the robots);
//! 3. evaluate both on the same episodes and report return, normalized return and true EMD.

pub mod preset;

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use cemd_actor::rollout::derive_seed;
use cemd_learner::evaluation::{evaluate, ExpertScoring};
use cemd_learner::plots::{compare_returns, read_csv_series, Curve};
use cemd_learner::service::RunSummary;
use cemd_learner::{LearnerConfig, RewardSource, Variant};
use cemd_proto::demos::Demonstrations;
use cemd_reward_server::{ExpertConfig, ExpertSet, RewardConfig};
use serde::Serialize;

use crate::config::UpConfig;
use crate::demos::{load_policy, record};
use crate::up::up;
use preset::Preset;

#[derive(Debug, Clone, clap::Args)]
pub struct QuickstartArgs {
    /// Task: `inverted-pendulum` (default: TD3 masters it in a few thousand steps, so the
    /// whole quickstart fits in minutes on two cores), `pendulum-swingup` (needs far more steps),
    /// or a robot with a shipped expert: `hopper` is the locomotion showcase (125k env steps:
    /// 0.59-0.94 of the expert in our runs, 13-31 minutes on two cores; README), `walker2d`,
    /// `halfcheetah` and `ant` need more steps than that preset gives them (RESULTS.md).
    #[arg(long, default_value = "inverted-pendulum")]
    pub env: String,
    /// The expert: a directory with `policy.safetensors` and `demos.npz` (default: the shipped
    /// `experts/<task>/`). Its demonstrations are used as they are when `--demos` asks for as many
    /// episodes as they hold; otherwise the expert records `--demos` fresh ones.
    #[arg(long, value_name = "DIR", conflicts_with = "train_expert")]
    pub expert: Option<PathBuf>,
    /// Train the expert instead (TD3 on the env reward, `--expert-steps`, `--expert-attempts`):
    /// the whole pipeline from nothing, a few minutes longer, and on the balance task an attempt
    /// sometimes fails to master it (BENCHMARKS.md).
    #[arg(long)]
    pub train_expert: bool,
    /// With `--train-expert`: env steps of one expert attempt, at most: it ends at the first evaluation that reaches the
    /// task's reward threshold (inverted-pendulum: 1000, every step balanced).
    #[arg(long, default_value_t = 8_000)]
    pub expert_steps: u64,
    /// With `--train-expert`: expert attempts, each from a fresh seed, until one reaches the task's reward threshold;
    /// the best-evaluated policy of all attempts is the expert. TD3 on the balance task either
    /// masters it within a few thousand env steps (3.5-6.5k in most of our runs) or settles into
    /// a policy that lets the cart drift into the end of the rail, depending on the seed
    /// (BENCHMARKS.md), so a fresh start beats training on. Tasks without a threshold make one
    /// attempt.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub expert_attempts: u64,
    /// Env steps of CEMD-4 training [default: the task's: 25k on inverted-pendulum from its
    /// shipped expert (every run matched it by 12.5k), at least 50k with `--train-expert` (a
    /// trained expert's imitator matched it after 18-40k in our runs) and on pendulum-swingup,
    /// 125k on the robots].
    #[arg(long)]
    pub imitation_steps: Option<u64>,
    /// Demonstration episodes.
    #[arg(long, default_value_t = 5)]
    pub demos: usize,
    /// Actor processes of the CEMD run.
    #[arg(long, default_value_t = 2)]
    pub actors: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Match states only (PWIL's observation-only atoms), not state-action pairs. On here: a TD3
    /// expert that masters the balance early often chatters (its action switching between the
    /// bounds from step to step), and matching state-action atoms then asks the imitator to
    /// reproduce the chatter rather than where the expert holds the cart and pole; with the same
    /// demonstrations the state-action imitator stalled at a return of 220-340 and the state-only
    /// one reached 1000 (BENCHMARKS.md, quickstart). [default: true on the cart-poles, false
    /// (PWIL's state-action atoms) on the robots]
    #[arg(long, action = clap::ArgAction::Set)]
    pub state_only: Option<bool>,
    /// Standardise EMD atoms by the demonstrations' spread (PWIL's default). Off here: the cart-pole's
    /// observations are all of order 1 in natural units, and a mastered balance keeps cos(th)
    /// within 1e-3 of 1, so dividing by that spread puts every state the agent visits early far
    /// from every expert atom and the EMD reward is zero almost everywhere. [default: false on
    /// the cart-poles, true on the robots]
    #[arg(long, action = clap::ArgAction::Set)]
    pub standardize: Option<bool>,
    /// With standardisation, a dimension whose expert std is at most this keeps its raw units:
    /// the dimensions a planar robot holds at zero up to rapier's rounding (std 3e-6 to 1.4e-5)
    /// would otherwise read a flipped body as millions of standard deviations (RESULTS.md).
    /// [default: 1e-3 on the robots, 0 on the cart-poles]
    #[arg(long)]
    pub min_std: Option<f64>,
    /// Sharpness of the EMD reward `alpha exp(-beta T/sqrt(D) c)`. PWIL's 5 is set for
    /// standardised atoms (unit spread per dimension); a mastered balance spreads 0.01-0.1 in raw
    /// units, where 5 leaves the reward nearly flat. On the same demonstrations 20 held 1000 from
    /// 8k env steps on, 5 reached 1000 once at 20k and fell back to 260-420 (BENCHMARKS.md).
    /// [default: 20 on the cart-poles, PWIL's 5 on the robots' standardised atoms]
    #[arg(long)]
    pub beta: Option<f64>,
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
    /// The expert's policy file (the shipped one, or the best of the trained attempts).
    pub expert_policy: PathBuf,
    /// Expert attempts made (0: the expert was given); `expert_run` is the one whose policy is
    /// the expert.
    pub expert_attempts: u64,
    pub demos_path: PathBuf,
    pub expert_run: Option<PathBuf>,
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

/// The fewest imitation steps by default from a trained expert: a freshly trained balance
/// often chatters, and its imitators matched it only after 18-40k env steps (BENCHMARKS.md).
const TRAINED_EXPERT_IMITATION_STEPS: u64 = 50_000;

impl QuickstartArgs {
    /// The task's preset with every flag given on top.
    pub fn imitation(&self) -> Preset {
        let preset = Preset::for_task(&self.env);
        let steps = if self.train_expert {
            preset.imitation_steps.max(TRAINED_EXPERT_IMITATION_STEPS)
        } else {
            preset.imitation_steps
        };
        Preset {
            imitation_steps: self.imitation_steps.unwrap_or(steps),
            state_only: self.state_only.unwrap_or(preset.state_only),
            standardize: self.standardize.unwrap_or(preset.standardize),
            min_std: self.min_std.unwrap_or(preset.min_std),
            beta: self.beta.unwrap_or(preset.beta),
        }
    }
}

pub fn quickstart(args: &QuickstartArgs, stop: &AtomicBool) -> anyhow::Result<QuickstartSummary> {
    let started = std::time::Instant::now();
    let mut env = cemd_actor::envs::make(&args.env)?;
    let spec = env.spec().clone();
    let demos_path = args.run_dir.join("demos.npz");
    let imitation = args.imitation();
    let agent_cfg = UpConfig {
        actors: args.actors,
        total_env_steps: imitation.imitation_steps,
        demos: Some(demos_path.clone()),
        reward: RewardConfig { beta: imitation.beta, ..Default::default() },
        expert: ExpertConfig {
            standardize: imitation.standardize,
            state_only: imitation.state_only,
            min_std: imitation.min_std,
            ..Default::default()
        },
        learner: LearnerConfig {
            variant: Variant::Cemd4,
            reward_source: RewardSource::Emd,
            ..Default::default()
        },
        ..phase_config(args, "cemd4")
    };
    // The imitation's settings are refused now rather than after minutes of expert training.
    let agent_learner = agent_cfg.learner_config(spec.horizon);
    agent_learner.check()?;
    agent_cfg.expert.check().context("the EMD atoms' settings (--min-std)")?;
    std::fs::create_dir_all(&args.run_dir).with_context(|| format!("creating {}", args.run_dir.display()))?;

    let expert = if args.train_expert {
        let (trained, attempts) = train_expert(args, spec.reward_threshold, stop)?;
        eprintln!("[2/4] recording {} expert demonstrations", args.demos);
        // The expert is the best-evaluated policy of its run (TD3 on this task oscillates).
        let policy = trained.run.selected_policy().to_path_buf();
        let recorded = record(&args.env, &policy, args.demos, args.seed ^ 0xD3, &demos_path)?;
        tracing::info!(mean_return = recorded.mean_return, "demonstrations recorded");
        Expert { policy, attempts, trained: Some(trained) }
    } else {
        let dir = args.expert.clone().unwrap_or_else(|| PathBuf::from("experts").join(&args.env));
        let policy = given_expert(args, &dir, &demos_path)?;
        Expert { policy, attempts: 0, trained: None }
    };
    let (phase, phases) = if args.train_expert { (3, 4) } else { (2, 3) };
    eprintln!(
        "[{phase}/{phases}] training CEMD-4 from the demonstrations with {} actors ({} env steps)",
        args.actors, imitation.imitation_steps
    );
    let agent_run = up(&agent_cfg, stop, true)?;

    eprintln!("[{phases}/{phases}] evaluating expert and agent on the same {} episodes", args.eval_episodes);
    let expert_policy = expert.policy.clone();
    let demos = Demonstrations::read_npz(&demos_path)?;
    let scoring = ExpertScoring {
        expert: Arc::new(ExpertSet::build(&demos, &agent_cfg.expert, args.seed)?),
        reward: agent_learner.service.reward,
    };
    let eval_seed = args.seed ^ 0x5EED;
    let expert_eval = evaluate(
        env.as_mut(),
        &load_policy(&expert_policy)?,
        args.eval_episodes,
        eval_seed,
        0.0,
        Some(&scoring),
    )?;
    // The agent is its last policy (see `selection_score`: it never sees the env reward).
    let agent_policy = agent_run.selected_policy();
    let agent = evaluate(
        env.as_mut(),
        &load_policy(agent_policy)?,
        args.eval_episodes,
        eval_seed,
        0.0,
        Some(&scoring),
    )?;
    let summary = QuickstartSummary {
        env: args.env.clone(),
        expert_return: expert_eval.mean_return,
        agent_return: agent.mean_return,
        normalized_return: agent.mean_return / expert_eval.mean_return,
        emd_exact: agent.mean_emd.unwrap_or(f64::NAN),
        expert_emd_exact: expert_eval.mean_emd.unwrap_or(f64::NAN),
        expert_policy,
        expert_attempts: expert.attempts,
        demos_path,
        expert_run: expert.trained.as_ref().map(|t| t.config.run_dir.clone()),
        agent_run: agent_cfg.run_dir.clone(),
        wall_s: started.elapsed().as_secs_f64(),
    };
    std::fs::write(args.run_dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
    let mut curves = Vec::new();
    if let Some(trained) = &expert.trained {
        curves.push(Curve {
            label: format!("TD3 expert (env reward, attempt {})", trained.attempt),
            points: read_csv_series(&trained.config.run_dir.join("metrics.csv"), "eval_return")
                .map_err(anyhow::Error::msg)?,
        });
    }
    curves.push(Curve {
        label: format!("CEMD-4 ({} demonstrations)", args.demos),
        points: read_csv_series(&agent_cfg.run_dir.join("metrics.csv"), "eval_return")
            .map_err(anyhow::Error::msg)?,
    });
    let title = format!("cemd quickstart on {}", args.env);
    let level = if expert.trained.is_some() { "final expert" } else { "shipped expert" };
    compare_returns(
        &curves,
        Some((level, expert_eval.mean_return)),
        &title,
        &args.run_dir.join("quickstart"),
    )
    .map_err(anyhow::Error::msg)?;
    Ok(summary)
}

/// Where the expert came from.
struct Expert {
    policy: PathBuf,
    /// Attempts trained (0: given).
    attempts: u64,
    trained: Option<ExpertAttempt>,
}

/// Checks a given expert's directory before any training and writes its demonstrations to
/// `demos_path` (its own, or `--demos` fresh ones when it holds another number); its policy file.
fn given_expert(
    args: &QuickstartArgs,
    dir: &std::path::Path,
    demos_path: &std::path::Path,
) -> anyhow::Result<PathBuf> {
    let policy = dir.join("policy.safetensors");
    let shipped = dir.join("demos.npz");
    anyhow::ensure!(
        policy.is_file() && shipped.is_file(),
        "no expert in {}: it needs policy.safetensors and demos.npz (run from the repository root for \
         the shipped experts/, give --expert DIR, or --train-expert)",
        dir.display()
    );
    load_policy(&policy).with_context(|| format!("the expert's policy {}", policy.display()))?;
    let demos = Demonstrations::read_npz(&shipped)?;
    let spec = cemd_actor::envs::make(&args.env)?.spec().clone();
    anyhow::ensure!(
        (demos.obs_dim, demos.act_dim) == (spec.obs_dim, spec.act_dim),
        "{} holds demonstrations of another task than {} ({} observation and {} action dimensions, \
         the task has {} and {})",
        shipped.display(),
        args.env,
        demos.obs_dim,
        demos.act_dim,
        spec.obs_dim,
        spec.act_dim
    );
    if demos.num_episodes() == args.demos {
        eprintln!("[1/3] the expert: {} and its {} demonstrations", policy.display(), args.demos);
        std::fs::copy(&shipped, demos_path).with_context(|| format!("copying {}", shipped.display()))?;
    } else {
        eprintln!("[1/3] the expert {}: recording {} demonstrations", policy.display(), args.demos);
        record(&args.env, &policy, args.demos, args.seed ^ 0xD3, demos_path)?;
    }
    Ok(policy)
}

/// The expert attempt whose policy is the expert.
struct ExpertAttempt {
    config: UpConfig,
    run: RunSummary,
    /// Which attempt, from 1.
    attempt: u64,
}

/// Trains TD3 experts on the env reward, attempt after attempt from fresh seeds, until one reaches
/// the task's reward threshold, and returns the attempt with the best evaluation and how many
/// attempts were made.
fn train_expert(
    args: &QuickstartArgs,
    reward_threshold: Option<f64>,
    stop: &AtomicBool,
) -> anyhow::Result<(ExpertAttempt, u64)> {
    // Each attempt is evaluated often, stops once it has mastered the task, and offers its
    // best-evaluated policy: TD3 can lose a mastered task again as it trains on.
    let attempts = if reward_threshold.is_some() { args.expert_attempts } else { 1 };
    let mut best: Option<(f64, ExpertAttempt)> = None;
    let mut made = 0;
    for attempt in 1..=attempts {
        made = attempt;
        eprintln!(
            "[1/4] training a TD3 expert on {}: attempt {attempt} of at most {attempts} ({} env steps at most)",
            args.env, args.expert_steps
        );
        let cfg = UpConfig {
            actors: 1,
            // Attempt 1 runs on the quickstart's seed, later ones on seeds derived from it.
            seed: if attempt == 1 { args.seed } else { derive_seed(args.seed, attempt, 0xE1) },
            eval_every: 1000,
            // Mastery under the actors' exploration noise: a policy that balances only because
            // its drift happens to stop short of the rail (seen: one holding x = 0.98 of 1.0)
            // loses that under noise, and its demonstrations are hardly imitable.
            eval_noise: UpConfig::default().exploration_noise,
            stop_at_return: reward_threshold,
            total_env_steps: args.expert_steps,
            learner: LearnerConfig { reward_source: RewardSource::Env, ..Default::default() },
            ..phase_config(args, &format!("expert-{attempt}"))
        };
        let run = up(&cfg, stop, true)?;
        let score = run.best_eval.as_ref().map_or(f64::NEG_INFINITY, |e| e.mean_return);
        let mastered = reward_threshold.is_some_and(|t| score >= t);
        tracing::info!(attempt, best_return = score, mastered, "expert attempt finished");
        if best.as_ref().is_none_or(|(b, _)| score > *b) {
            best = Some((score, ExpertAttempt { config: cfg, run, attempt }));
        }
        if mastered || stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
    }
    let (_, chosen) = best.context("no expert attempt was made")?;
    Ok((chosen, made))
}

/// The table the quickstart prints.
pub fn table(s: &QuickstartSummary) -> String {
    format!(
        "| {:<17} | {:>10} |\n|{:-<19}|{:-<12}|\n| expert return     | {:>10.2} |\n| agent return      | {:>10.2} |\n| normalized return | {:>10.3} |\n| true EMD (agent)  | {:>10.4} |\n| true EMD (expert) | {:>10.4} |\n",
        "quickstart", s.env, "", "", s.expert_return, s.agent_return, s.normalized_return, s.emd_exact, s.expert_emd_exact
    )
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: QuickstartArgs,
    }

    fn imitation(flags: &[&str]) -> Preset {
        Cli::try_parse_from(std::iter::once("quickstart").chain(flags.iter().copied()))
            .unwrap()
            .args
            .imitation()
    }

    #[test]
    fn each_flag_overrides_its_field_of_the_tasks_preset_and_only_that() {
        assert_eq!(imitation(&[]), Preset::for_task("inverted-pendulum"));
        assert_eq!(imitation(&["--env", "hopper"]), Preset::for_task("hopper"));
        let hopper = Preset::for_task("hopper");
        assert_eq!(
            imitation(&["--env", "hopper", "--beta", "7", "--imitation-steps", "3000"]),
            Preset { beta: 7.0, imitation_steps: 3000, ..hopper }
        );
        assert_eq!(
            imitation(&["--env", "hopper", "--standardize", "false", "--min-std", "0"]),
            Preset { standardize: false, min_std: 0.0, ..hopper }
        );
        let pendulum = Preset::for_task("inverted-pendulum");
        assert_eq!(imitation(&["--state-only", "false"]), Preset { state_only: false, ..pendulum });
        // A trained expert gets the longer imitation, unless the flag says otherwise.
        assert_eq!(imitation(&["--train-expert"]).imitation_steps, 50_000);
        assert_eq!(imitation(&["--train-expert", "--imitation-steps", "9000"]).imitation_steps, 9000);
        assert_eq!(imitation(&["--env", "hopper", "--train-expert"]).imitation_steps, 125_000);
    }
}
