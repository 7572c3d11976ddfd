//! The `cemd` command line.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use cemd_fabric::ZenohArgs;
use cemd_learner::{RewardSource, Variant};
use clap::{Parser, Subcommand};

use crate::config::UpConfig;
use crate::up::{load_toml, up};

#[derive(Parser)]
#[command(
    name = "cemd",
    version,
    about = "cemd: imitation learning from a handful of demonstrations (CEMD over Zenoh)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run reward server, learner and N actors on this machine around an embedded Zenoh router.
    Up(UpArgs),
    /// Train a TD3 expert on the environment's reward, then record demonstrations with its best-evaluated policy.
    Expert(ExpertArgs),
    /// Demonstrations: record them from a policy, or inspect a file.
    Demos {
        #[command(subcommand)]
        command: DemosCommand,
    },
    /// Mean and std of a policy's return, its forward distance and, with demonstrations, the true EMD.
    Evaluate(crate::evaluate::EvaluateArgs),
    /// The expert zoo (`experts/<task>/`): check the cards against the shipped files.
    Experts {
        #[command(subcommand)]
        command: crate::zoo::ExpertsCommand,
    },
    /// Write an expert directory (policy, demos, card, film strip) from a trained policy.
    #[command(hide = true)]
    ExpertCard(crate::zoo::ExpertCardArgs),
    /// The embedded Zenoh router on its own (for components on several machines).
    Router(crate::router::RouterArgs),
    /// A grid of runs (tasks x methods x seeds) that resumes where it was interrupted.
    Sweep(crate::sweep::SweepArgs),
    /// Tables 1 and 2 and the figures of a sweep's results directory (REPORT.md, PNG, SVG).
    Report(crate::report::ReportArgs),
    /// Expert, 5 demonstrations, CEMD-4 with 2 actors, and a table: the method end to end.
    Quickstart(crate::quickstart::QuickstartArgs),
    /// Rewarded transitions per second through Zenoh and a reward-server process.
    BenchRewards(crate::bench::BenchRewardsArgs),
    /// Run one component in this process (what `cemd up` starts its children with).
    #[command(hide = true)]
    Component(ComponentArgs),
}

/// Flags that override the config file.
#[derive(Debug, Clone, clap::Args)]
pub struct RunFlags {
    /// A launcher config (TOML); `--print-config` shows every key with its default.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long)]
    pub run: Option<String>,
    #[arg(long)]
    pub env: Option<String>,
    #[arg(long)]
    pub actors: Option<usize>,
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// Env steps to learn from.
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long, value_enum)]
    pub variant: Option<Variant>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Port of the embedded router on 127.0.0.1.
    #[arg(long)]
    pub port: Option<u16>,
    /// Continue the run in the run directory from its checkpoint (a finished run is left as it is).
    #[arg(long)]
    pub resume: bool,
    /// Print the resolved config and exit.
    #[arg(long)]
    pub print_config: bool,
}

impl RunFlags {
    pub fn resolve(&self, base: UpConfig) -> anyhow::Result<UpConfig> {
        let mut c = match &self.config {
            Some(path) => load_toml(path)?,
            None => base,
        };
        if let Some(v) = &self.run {
            c.run = v.clone();
        }
        if let Some(v) = &self.env {
            c.env = v.clone();
        }
        if let Some(v) = self.actors {
            c.actors = v;
        }
        if let Some(v) = &self.demos {
            c.demos = Some(v.clone());
        }
        if let Some(v) = self.steps {
            c.total_env_steps = v;
        }
        if let Some(v) = self.variant {
            c.learner.variant = v;
        }
        if let Some(v) = self.seed {
            c.seed = v;
        }
        if let Some(v) = &self.run_dir {
            c.run_dir = v.clone();
        }
        if let Some(port) = self.port {
            c.router = format!("tcp/127.0.0.1:{port}");
        }
        if self.resume {
            c.resume = true;
        }
        Ok(c)
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct UpArgs {
    #[command(flatten)]
    pub flags: RunFlags,
}

#[derive(Debug, Clone, clap::Args)]
pub struct ExpertArgs {
    #[command(flatten)]
    pub flags: RunFlags,
    /// Demonstration episodes to record with the trained expert.
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Where to write them (default: `<run_dir>/demos.npz`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write the expert's zoo directory here (e.g. `experts/hopper`): policy, 5
    /// demonstrations, card and film strip. Training resumes with `--resume` if interrupted.
    #[arg(long)]
    pub zoo: Option<PathBuf>,
}

#[derive(Subcommand)]
pub enum DemosCommand {
    /// Record deterministic episodes of a policy as demonstrations (NPZ).
    Record {
        #[arg(long)]
        policy: PathBuf,
        #[arg(long, default_value = "pendulum-swingup")]
        env: String,
        #[arg(long, default_value_t = 5)]
        episodes: usize,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Episodes, lengths, returns, dimensions and per-dimension ranges of a demonstrations file.
    Inspect {
        file: PathBuf,
        /// Refuse the file unless it fits this task (dimensions, action bounds).
        #[arg(long)]
        env: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Clone, clap::Args)]
pub struct ComponentArgs {
    #[arg(value_parser = ["actor", "reward-server", "learner"])]
    pub kind: String,
    #[arg(long)]
    pub config: PathBuf,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

pub fn run_component(args: &ComponentArgs, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    match args.kind.as_str() {
        "actor" => {
            cemd_actor::service::run(&load_toml(&args.config)?, &args.zenoh, stop)?;
        }
        "reward-server" => cemd_reward_server::service::run(&load_toml(&args.config)?, &args.zenoh, stop)?,
        "learner" => {
            cemd_learner::service::run(load_toml(&args.config)?, &args.zenoh, stop)?;
        }
        other => anyhow::bail!("unknown component {other}"),
    }
    Ok(())
}

pub fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn,cemd=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let stop = cemd_fabric::stop_flag().context("installing the signal handler")?;
    match cli.command {
        Command::Up(args) => {
            let config = args.flags.resolve(UpConfig::default())?;
            if args.flags.print_config {
                print!("{}", toml::to_string(&config)?);
                return Ok(());
            }
            let summary = up(&config, &stop, true)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        Command::Expert(args) => {
            let base = UpConfig {
                actors: 1,
                run: "expert".into(),
                run_dir: "runs/expert".into(),
                ..Default::default()
            };
            let mut config = args.flags.resolve(base)?;
            config.learner.reward_source = RewardSource::Env;
            if args.flags.print_config {
                print!("{}", toml::to_string(&config)?);
                return Ok(());
            }
            let summary = up(&config, &stop, true)?;
            let out = args.out.clone().unwrap_or_else(|| config.run_dir.join("demos.npz"));
            // The best-evaluated policy: TD3 can lose a mastered task again as it trains on.
            let policy = summary.selected_policy();
            let report = crate::demos::record(&config.env, policy, args.episodes, config.seed, &out)?;
            println!("expert policy: {}", policy.display());
            if let Some(zoo) = &args.zoo {
                let command: Vec<String> = std::env::args().collect();
                let request = crate::zoo::ExpertDirRequest::new(
                    &config.env,
                    policy,
                    toml::to_string(&UpConfig { resume: false, ..config.clone() })?,
                    summary.env_steps,
                    config.seed,
                    &command.join(" "),
                    zoo,
                );
                let card = crate::zoo::write_expert_dir(&request)?;
                println!("expert directory: {} ({})", zoo.display(), serde_json::to_string(&card.eval)?);
            }
            println!(
                "demonstrations: {} ({} episodes, mean return {:.2})",
                out.display(),
                report.episodes,
                report.mean_return
            );
        }
        Command::Demos { command: DemosCommand::Record { policy, env, episodes, out, seed } } => {
            let report = crate::demos::record(&env, &policy, episodes, seed, &out)?;
            println!(
                "{}: {} episodes, {} steps, mean return {:.2}",
                out.display(),
                report.episodes,
                report.steps,
                report.mean_return
            );
        }
        Command::Demos { command: DemosCommand::Inspect { file, env, json } } => {
            let report = crate::demos::inspect(&file, env.as_deref())?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", crate::demos::inspect_text(&report));
            }
        }
        Command::Evaluate(args) => {
            crate::evaluate::run(&args)?;
        }
        Command::Experts { command } => crate::zoo::run_experts(&command)?,
        Command::ExpertCard(args) => {
            crate::zoo::run_expert_card(&args)?;
        }
        Command::Quickstart(args) => {
            let summary = crate::quickstart::quickstart(&args, &stop)?;
            print!("{}", crate::quickstart::table(&summary));
            println!("summary: {}", args.run_dir.join("summary.json").display());
            println!("plot:    {}", args.run_dir.join("quickstart.png").display());
        }
        Command::Sweep(args) => crate::sweep::run(&args, &stop)?,
        Command::Router(args) => crate::router::run(&args, &stop)?,
        Command::Report(args) => crate::report::run(&args)?,
        Command::Component(args) => run_component(&args, stop)?,
        Command::BenchRewards(args) => {
            let dir = std::env::temp_dir().join(format!("cemd-bench-{}", std::process::id()));
            let rate = crate::bench::bench_rewards(&args, &dir)?;
            let _ = std::fs::remove_dir_all(&dir);
            println!(
                "cemd bench-rewards obs {} act {} actors {} batch {} horizon {}: rewarded transitions/s: {rate:.0}",
                args.obs, args.act, args.actors, args.batch_steps, args.horizon
            );
        }
    }
    Ok(())
}
