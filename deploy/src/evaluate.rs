//! `cemd evaluate`: how well a policy file does on a task, on seeded episodes anyone can rerun.
//!
//! The episodes are the learner's evaluation episodes (`cemd_learner::evaluation::evaluate`:
//! episode `i` resets with `derive_seed(seed, i, 7)`), so with the same seed the figures are the
//! ones a run directory or an expert card reports. The env and the policy are deterministic: the
//! same seed on the same build gives the same numbers to the last bit.
//!
//! The true EMD (`--demos`) is the exact optimal-transport distance between each episode's
//! `[observation, action]` steps and the expert set a learner with seed `--seed` would build from
//! those demonstrations (`ExpertConfig` defaults: every episode, every 20th step from a seeded
//! offset, atoms standardised with the expert atoms' mean and std; `--subsample`, `--state-only`
//! change that), averaged over the episodes.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use cemd_learner::evaluation::{evaluate, EvalReport, ExpertScoring};
use cemd_proto::demos::Demonstrations;
use cemd_reward_server::{ExpertConfig, ExpertSet, RewardConfig};
use serde::{Deserialize, Serialize};

use crate::demos::{fit_problems, load_policy};

#[derive(Debug, Clone, clap::Args)]
pub struct EvaluateArgs {
    /// Task name (`cemd-actor envs`) or `mjcf:<path>`.
    #[arg(long)]
    pub env: String,
    /// Policy weights (safetensors, `cemd_proto::policy`).
    #[arg(long)]
    pub policy: PathBuf,
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Episode i resets with derive_seed(seed, i, 7), as the learner's evaluation does; also
    /// seeds the expert set of the EMD.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Gaussian action noise, times the action bound (0: the deterministic policy).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// Demonstrations (NPZ) to report the true EMD against.
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// Expert atoms keep every K-th demonstration step (default: ExpertConfig's, 20).
    #[arg(long)]
    pub subsample: Option<usize>,
    /// Expert and agent atoms are observations only.
    #[arg(long)]
    pub state_only: bool,
    /// Dimensions whose expert std is at most this are not standardised (`expert.min_std`; 0 is
    /// PWIL's guard only, what paper-lite's hopper and halfcheetah rows ran with).
    #[arg(long, default_value_t = ExpertConfig::default().min_std)]
    pub min_std: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// What `cemd evaluate` reports: the inputs that fix the episodes, and the learner's report
/// (flattened: `mean_return`, `std_return`, `episodes`, `mean_progress`, `mean_steps`, `mean_emd`...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub env: String,
    pub policy: PathBuf,
    pub seed: u64,
    pub noise: f32,
    pub demos: Option<PathBuf>,
    /// How the EMD's expert set was built (null without demonstrations).
    pub expert: Option<ExpertConfig>,
    #[serde(flatten)]
    pub report: EvalReport,
}

/// Evaluates a policy file on `episodes` seeded episodes; with `demos`, also the true EMD against
/// the expert set built from them with `expert` and `seed`.
pub fn evaluate_file(
    env: &str,
    policy: &Path,
    episodes: usize,
    seed: u64,
    noise: f32,
    demos: Option<(&Path, &ExpertConfig)>,
) -> anyhow::Result<Evaluation> {
    anyhow::ensure!(episodes >= 1, "--episodes must be at least 1");
    anyhow::ensure!(noise.is_finite() && noise >= 0.0, "--noise must be finite and >= 0, got {noise}");
    let net = load_policy(policy)?;
    let mut task = cemd_actor::envs::make(env)?;
    let scoring = match demos {
        Some((path, config)) => {
            let demos = Demonstrations::read_npz(path)?;
            let problems = fit_problems(&demos, task.spec());
            anyhow::ensure!(
                problems.is_empty(),
                "demonstrations {} do not fit task {env}: {}",
                path.display(),
                problems.join("; ")
            );
            let expert = ExpertSet::build(&demos, config, seed)?;
            let reward = RewardConfig::default().with_task_horizon(task.spec().horizon);
            Some(ExpertScoring { expert: Arc::new(expert), reward })
        }
        None => None,
    };
    let report = evaluate(task.as_mut(), &net, episodes, seed, noise, scoring.as_ref())
        .map_err(|e| e.context(format!("evaluating {} on {env}", policy.display())))?;
    Ok(Evaluation {
        env: env.to_string(),
        policy: policy.to_path_buf(),
        seed,
        noise,
        demos: demos.map(|(p, _)| p.to_path_buf()),
        expert: demos.map(|(_, c)| c.clone()),
        report,
    })
}

/// `cemd evaluate`: evaluates and prints a table, or one JSON object with `--json`.
pub fn run(args: &EvaluateArgs) -> anyhow::Result<Evaluation> {
    let mut expert =
        ExpertConfig { state_only: args.state_only, min_std: args.min_std, ..Default::default() };
    if let Some(k) = args.subsample {
        expert.subsample = k;
    }
    let demos = args.demos.as_deref().map(|p| (p, &expert));
    let evaluation = evaluate_file(&args.env, &args.policy, args.episodes, args.seed, args.noise, demos)?;
    if args.json {
        println!("{}", serde_json::to_string(&evaluation)?);
    } else {
        print!("{}", table(&evaluation));
    }
    Ok(evaluation)
}

/// The human form: one `| key | value |` row per figure, like the quickstart's table.
pub fn table(e: &Evaluation) -> String {
    let r = &e.report;
    let mut rows = vec![
        ("evaluate", e.env.clone()),
        ("policy", e.policy.display().to_string()),
        ("episodes", format!("{} (seed {}, noise {})", r.episodes, e.seed, e.noise)),
        ("mean return", format!("{:.3}", r.mean_return)),
        ("std return", format!("{:.3}", r.std_return)),
        ("forward distance", format!("{:.3} m", r.mean_progress)),
        ("mean steps", format!("{:.1}", r.mean_steps)),
    ];
    if let (Some(emd), Some(demos)) = (r.mean_emd, &e.demos) {
        rows.push(("true EMD", format!("{emd:.4} (to {})", demos.display())));
    }
    let width = rows.iter().map(|(k, _)| k.len()).max().unwrap_or(0);
    rows.iter().map(|(k, v)| format!("| {k:<width$} | {v} |\n")).collect()
}
