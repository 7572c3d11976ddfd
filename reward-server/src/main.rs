//! `cemd-reward-server`: the reward server's command line.

use std::path::PathBuf;

use anyhow::Context;
use cemd_proto::demos::Demonstrations;
use std::sync::Arc;

use cemd_reward_server::{score_with, ExpertConfig, ExpertSet, RewardConfig, ScoreConfig};
use clap::{Args, Parser, Subcommand};

#[derive(Parser)]
#[command(name = "cemd-reward-server", version, about = "cemd reward server: greedy and exact EMD rewards")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Score a rollout's first episode offline against demonstrations.
    Score(ScoreArgs),
    /// Exact EMD between all atoms ([observation, action] rows) of two NPZ files, as they are: no
    /// subsampling, no standardisation. `--repeat` times it (for `bench/pot_emd.py`).
    ExactEmd(ExactEmdArgs),
    /// Serve rewards over Zenoh: one greedy coupling per (actor, episode) stream.
    Run(cemd_reward_server::service::RunArgs),
}

#[derive(Args)]
struct ExactEmdArgs {
    /// First atom set (NPZ in the demonstrations format; all episodes).
    #[arg(long)]
    agent: PathBuf,
    /// Second atom set (NPZ in the demonstrations format; all episodes).
    #[arg(long)]
    expert: PathBuf,
    /// Solve this many times and report the median and minimum wall time.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
}

#[derive(Args)]
struct ScoreArgs {
    /// Demonstrations (NPZ).
    #[arg(long)]
    demos: PathBuf,
    /// Rollout to score (NPZ, same format); its first episode is scored.
    #[arg(long)]
    rollout: PathBuf,
    /// Keep every K-th demonstration step (1: no subsampling).
    #[arg(long, default_value_t = ExpertConfig::default().subsample)]
    subsample: usize,
    /// Number of demonstration episodes to use (seeded shuffle); default all.
    #[arg(long)]
    demos_count: Option<usize>,
    /// Seed of the episode shuffle and the subsampling offsets.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Horizon T: each agent atom has mass 1/T - mass_epsilon (PWIL's 1000; a task's own horizon
    /// is what `run --env` uses).
    #[arg(long, default_value_t = 1000)]
    horizon: usize,
    /// Atoms are observations only.
    #[arg(long)]
    state_only: bool,
    /// Do not standardise atoms.
    #[arg(long)]
    no_standardize: bool,
    /// Dimensions whose expert std is at most this are not standardised (0: PWIL's guard only).
    #[arg(long, default_value_t = ExpertConfig::default().min_std)]
    min_std: f64,
    /// Reward scale alpha.
    #[arg(long, default_value_t = RewardConfig::default().alpha)]
    alpha: f64,
    /// Reward sharpness beta (sigma = beta * T / sqrt(D)).
    #[arg(long, default_value_t = RewardConfig::default().beta)]
    beta: f64,
    /// Subtracted from the agent mass 1/T (PWIL's float-safety 1e-6; 0 for the exact 1/T).
    #[arg(long, default_value_t = RewardConfig::default().mass_epsilon)]
    mass_epsilon: f64,
    /// The upper-bound reward's atom: `nearest` (the paper's) or `nearest-open`.
    #[arg(long, value_enum, default_value = "nearest")]
    upper_bound: cemd_reward_server::UpperBound,
    /// Print one JSON object (greedy_cost, lb_cost, r_g, r_ub, emd_greedy, emd_exact).
    #[arg(long)]
    json: bool,
    /// Also write which demonstration episodes and subsampling offsets formed the expert set (JSON),
    /// so that an independent implementation can rebuild the same set.
    #[arg(long)]
    expert_out: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    cemd_fabric::logging::init("warn");
    match Cli::parse().command {
        Command::Score(args) => run_score(args),
        Command::ExactEmd(args) => run_exact_emd(args),
        Command::Run(args) => {
            let config = args.resolve()?;
            if args.settings.printed(&config)? {
                return Ok(());
            }
            let stop = cemd_fabric::stop_flag()?;
            cemd_reward_server::service::run(&config, &args.zenoh, stop)
        }
    }
}

/// Rows `[observation, action]` of every step, in f64.
fn atoms_of(demos: &Demonstrations<f64>) -> Vec<f64> {
    (0..demos.num_steps()).flat_map(|t| demos.observation(t).iter().chain(demos.action(t)).copied()).collect()
}

fn run_exact_emd(args: ExactEmdArgs) -> anyhow::Result<()> {
    let agent = Demonstrations::read_npz_f64(&args.agent)?;
    let expert = Demonstrations::read_npz_f64(&args.expert)?;
    let dim = agent.obs_dim + agent.act_dim;
    anyhow::ensure!(
        dim == expert.obs_dim + expert.act_dim,
        "atom dimensions differ: {} has {dim}, {} has {}",
        args.agent.display(),
        args.expert.display(),
        expert.obs_dim + expert.act_dim
    );
    let (a, b) = (atoms_of(&agent), atoms_of(&expert));
    let mut seconds = Vec::with_capacity(args.repeat.max(1));
    let mut value = 0.0;
    for _ in 0..args.repeat.max(1) {
        let start = std::time::Instant::now();
        value = cemd_reward_server::exact_emd(&a, &b, dim)?;
        seconds.push(start.elapsed().as_secs_f64());
    }
    seconds.sort_by(f64::total_cmp);
    let report = serde_json::json!({
        "emd": value,
        "agent_atoms": agent.num_steps(),
        "expert_atoms": expert.num_steps(),
        "dim": dim,
        "repeat": seconds.len(),
        "seconds_median": seconds[seconds.len() / 2],
        "seconds_min": seconds[0],
    });
    println!("{report}");
    Ok(())
}

fn run_score(args: ScoreArgs) -> anyhow::Result<()> {
    let config = ScoreConfig {
        expert: ExpertConfig {
            demos_count: args.demos_count,
            subsample: args.subsample,
            state_only: args.state_only,
            standardize: !args.no_standardize,
            min_std: args.min_std,
        },
        reward: RewardConfig {
            alpha: args.alpha,
            beta: args.beta,
            horizon: Some(args.horizon),
            mass_epsilon: args.mass_epsilon,
            upper_bound: args.upper_bound,
        },
        seed: args.seed,
    };
    // f64: float64 files are scored at full precision (float32 ones convert exactly).
    let demos = Demonstrations::read_npz_f64(&args.demos)?;
    let rollout = Demonstrations::read_npz_f64(&args.rollout)?;
    let experts = Arc::new(ExpertSet::build(&demos, &config.expert, config.seed)?);
    if let Some(path) = &args.expert_out {
        let description = serde_json::json!({
            "episodes": experts.episodes(),
            "offsets": experts.offsets(),
            "atoms": experts.len(),
            "dim": experts.dim(),
        });
        std::fs::write(path, description.to_string())
            .with_context(|| format!("writing the expert set description to {}", path.display()))?;
    }
    let report = score_with(&experts, &rollout, &config.reward)
        .with_context(|| format!("scoring {} against {}", args.rollout.display(), args.demos.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let steps = report.greedy_cost.len() as f64;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / steps;
    println!("steps scored      {}", report.greedy_cost.len());
    println!("greedy EMD        {:.6}", report.emd_greedy);
    println!("lower-bound EMD   {:.6}", report.lb_cost.iter().sum::<f64>());
    println!("exact EMD         {:.6}", report.emd_exact);
    println!("mean r_g          {:.6}", mean(&report.r_g));
    println!("mean r_ub         {:.6}", mean(&report.r_ub));
    println!("mean r_g - r_ub   {:.6}", mean(&report.r_g) - mean(&report.r_ub));
    Ok(())
}
