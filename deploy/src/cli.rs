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
    /// One component of a cluster (compose services, several machines), from `cemd up`'s config.
    Node(crate::node::NodeArgs),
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

/// The launcher's settings: an [`UpConfig`] from `--config`, these shorthand flags and `--set`
/// (`cemd_fabric::settings`: any key, e.g. `--set reward.alpha=5 --set learner.batch_size=512`).
#[derive(Debug, Clone, clap::Args)]
pub struct RunFlags {
    #[command(flatten)]
    pub settings: cemd_fabric::settings::SettingsArgs,
    /// `run`.
    #[arg(long)]
    pub run: Option<String>,
    /// `env`.
    #[arg(long)]
    pub env: Option<String>,
    /// `actors`.
    #[arg(long)]
    pub actors: Option<usize>,
    /// `demos`.
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// `total_env_steps`: env steps to learn from.
    #[arg(long)]
    pub steps: Option<u64>,
    /// `rate.min_inserts`: TD3's start steps, uniform-random env steps before the first update
    /// (default: the task's, 25000 for the locomotion robots, 1000 for the fast tasks).
    #[arg(long)]
    pub start_steps: Option<u64>,
    /// `learner.variant`.
    #[arg(long, value_enum)]
    pub variant: Option<Variant>,
    /// `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// `run_dir`.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// `router = "tcp/127.0.0.1:PORT"`: the embedded router's port on 127.0.0.1.
    #[arg(long)]
    pub port: Option<u16>,
    /// `resume = true`: continue the run in the run directory from its checkpoint (a finished run
    /// is left as it is).
    #[arg(long)]
    pub resume: bool,
    /// `secure = true`: TLS with a certificate per role, passwords and access control, all made
    /// for this run in `<run_dir>/security/` (the router then listens on `tls/`).
    #[arg(long)]
    pub secure: bool,
    /// `zenoh_configs`: the fabric's Zenoh configs from a directory: `router.json5`,
    /// `learner.json5`, `reward-server.json5`, `actor.json5` (e.g. `deploy/compose/certs.sh
    /// OUTDIR`'s `OUTDIR/local`).
    #[arg(long = "zenoh-config", value_name = "DIR")]
    pub zenoh_configs: Option<PathBuf>,
}

impl RunFlags {
    /// `base` (or the `--config` file), the shorthands, then every `--set`.
    pub fn resolve(&self, base: UpConfig) -> anyhow::Result<UpConfig> {
        use cemd_fabric::settings::assign;
        let shorthands = [
            self.run.as_ref().map(|v| assign("run", v)),
            self.env.as_ref().map(|v| assign("env", v)),
            self.actors.map(|v| assign("actors", v)),
            self.demos.as_ref().map(|v| assign("demos", v)),
            self.steps.map(|v| assign("total_env_steps", v)),
            self.start_steps.map(|v| assign("rate.min_inserts", v)),
            self.variant.map(|v| assign("learner.variant", v)),
            self.seed.map(|v| assign("seed", v)),
            self.run_dir.as_ref().map(|v| assign("run_dir", v)),
            self.port.map(|port| assign("router", format!("tcp/127.0.0.1:{port}"))),
            self.resume.then(|| assign("resume", true)),
            self.secure.then(|| assign("secure", true)),
            self.zenoh_configs.as_ref().map(|v| assign("zenoh_configs", v)),
        ];
        Ok(self.settings.resolve(base, shorthands.into_iter().flatten().collect())?)
    }

    pub fn print_config(&self) -> bool {
        self.settings.print_config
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
    /// The RL algorithm: `td3` (the default) or `sac` (the humanoid's); overrides `learner.algo`.
    #[arg(long, value_enum)]
    pub algo: Option<cemd_learner::Algo>,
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

/// `--print-config`: the config as TOML, then as comments the keys it leaves to its task with the
/// task's values (as values they would stay if the file were run with another task).
pub fn printed_config(config: &UpConfig) -> anyhow::Result<String> {
    let mut text = toml::to_string(config)?;
    if let Ok(task) = cemd_actor::envs::make(&config.env) {
        let left = config.left_to_the_task(task.spec());
        if !left.is_empty() {
            text.push_str(&format!("\n# Left to the task `{}` (set them to override):\n", config.env));
            for key in left {
                text.push_str(&format!("# {key}\n"));
            }
        }
    }
    Ok(text)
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
    cemd_fabric::logging::init("warn,cemd=info");
    let cli = Cli::parse();
    let stop = cemd_fabric::stop_flag().context("installing the signal handler")?;
    match cli.command {
        Command::Up(args) => {
            let config = args.flags.resolve(UpConfig::default())?;
            if args.flags.print_config() {
                print!("{}", printed_config(&config)?);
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
            if let Some(algo) = args.algo {
                config.learner.algo = algo;
            }
            if args.flags.print_config() {
                print!("{}", printed_config(&config)?);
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
        Command::Node(args) => crate::node::run(&args, stop)?,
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
