//! `cemd-learner`: the learner's command line.

use anyhow::Context;
use cemd_learner::bench::{self, BenchOptions};
use cemd_learner::Variant;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "cemd-learner", about = "cemd learner: TD3 with the CEMD losses on candle")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Measure full CEMD updates per second on random replay data.
    Bench(BenchArgs),
    /// Learn on the Zenoh fabric: rewarded batches in, policy broadcasts out, a run directory.
    Run(Box<cemd_learner::service::RunArgs>),
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Observation dimension.
    #[arg(long = "obs", default_value_t = 15)]
    obs_dim: usize,
    /// Action dimension.
    #[arg(long = "act", default_value_t = 3)]
    act_dim: usize,
    /// Compute threads (candle's matmul threads); sets RAYON_NUM_THREADS for this process.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Timed updates.
    #[arg(long, default_value_t = 2000)]
    updates: u64,
    /// Untimed warm-up updates.
    #[arg(long, default_value_t = 50)]
    warmup: u64,
    /// Method (a CEMD variant or a baseline; the baselines sample random expert transitions).
    #[arg(long, value_enum, default_value_t = Variant::Cemd4)]
    variant: Variant,
    /// The RL base: td3 (the paper's) or sac.
    #[arg(long, value_enum, default_value_t = cemd_learner::Algo::Td3)]
    algo: cemd_learner::Algo,
    /// Random transitions in replay.
    #[arg(long, default_value_t = 100_000)]
    replay: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start from a trained learner: a run's `checkpoint/` directory (its dimensions and variant
    /// replace --obs, --act and --variant).
    #[arg(long, value_name = "DIR")]
    checkpoint: Option<std::path::PathBuf>,
    /// Leave subnormal floats to the CPU's slow path instead of flushing them to zero.
    #[arg(long)]
    keep_denormals: bool,
}

fn bench(args: &BenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.threads >= 1, "--threads must be at least 1");
    // Candle's matmul, its rayon pool and its barrier pool (the AVX-512 kernel's threads) read this
    // variable; set it before any tensor work.
    std::env::set_var("RAYON_NUM_THREADS", args.threads.to_string());
    let opts = BenchOptions {
        obs_dim: args.obs_dim,
        act_dim: args.act_dim,
        updates: args.updates,
        warmup: args.warmup,
        variant: args.variant,
        algo: args.algo,
        replay_size: args.replay,
        seed: args.seed,
        checkpoint: args.checkpoint.clone(),
        keep_denormals: args.keep_denormals,
    };
    let load_before = bench::load_average();
    let report = bench::run(&opts).context("benchmark failed")?;
    let variant = args.variant.name();
    let fmt = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2}"));
    let from = match &args.checkpoint {
        Some(dir) => format!("trained networks of {}", dir.display()),
        None => format!(
            "fresh networks, obs {} act {} variant {variant} on {}",
            args.obs_dim,
            args.act_dim,
            args.algo.name()
        ),
    };
    let denormals = if args.keep_denormals { "kept" } else { "flushed" };
    println!(
        "cemd-learner bench {from}, threads {} batch {}, subnormals {denormals} (load avg {} before; {} cpu-s): \
         {} updates in {:.2} s, updates/s: {:.1}",
        args.threads,
        report.batch_size,
        fmt(load_before),
        fmt(report.cpu_seconds),
        report.updates,
        report.seconds,
        report.updates_per_s
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    cemd_fabric::logging::init("error");
    match Cli::parse().command {
        Command::Bench(args) => bench(&args),
        Command::Run(args) => {
            let config = args.resolve()?;
            if args.settings.printed(&config)? {
                return Ok(());
            }
            let stop = cemd_fabric::stop_flag()?;
            let summary = cemd_learner::service::run(config, &args.zenoh, stop)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
            Ok(())
        }
    }
}
