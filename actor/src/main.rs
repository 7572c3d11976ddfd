//! `cemd-actor`: the environments' command line (`envs`, `bench`, `render`).

use anyhow::{Context, Result};
use cemd_actor::{bench, envs, render};
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(name = "cemd-actor", about = "cemd actor: rapier3d environments and the rollout loop")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the registered tasks with their observation and action sizes.
    Envs {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Act on the Zenoh fabric: step K environments with the latest policy and publish transitions.
    Run(Box<cemd_actor::service::RunArgs>),
    /// Step random actions on one thread (resets included) and print env steps/s.
    Bench {
        /// Task name from `envs`, or `mjcf:<path>`.
        #[arg(long)]
        env: String,
        #[arg(long, default_value_t = 100_000)]
        steps: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Draw a side view of one episode: a PNG film strip at --out and an animated GIF beside it.
    Render {
        /// Task name from `envs`, or `mjcf:<path>`.
        #[arg(long)]
        env: String,
        /// Policy weights (safetensors, `cemd_proto::policy`); random actions without it.
        #[arg(long)]
        policy: Option<PathBuf>,
        /// The PNG film strip; the GIF goes to the same path with extension `.gif`.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Stop after this many steps (default: the task's horizon).
        #[arg(long)]
        max_steps: Option<usize>,
        /// Frames in the PNG strip.
        #[arg(long, default_value_t = 8)]
        frames: usize,
    },
}

fn main() -> Result<()> {
    cemd_fabric::logging::init("error");
    match Cli::parse().command {
        Command::Envs { json } => list_envs(json),
        Command::Run(args) => {
            let config = args.resolve()?;
            if args.settings.printed(&config)? {
                return Ok(());
            }
            let stop = cemd_fabric::stop_flag()?;
            let steps = cemd_actor::service::run(&config, &args.zenoh, stop)?;
            tracing::info!(steps, "actor stopped");
            Ok(())
        }
        Command::Bench { env, steps, seed } => {
            let mut env = envs::make(&env)?;
            let report = bench::run(env.as_mut(), steps, seed)?;
            println!("{report}");
            Ok(())
        }
        Command::Render { env, policy, out, seed, max_steps, frames } => {
            let mut env = envs::make(&env)?;
            let policy = match policy {
                Some(path) => {
                    let bytes =
                        std::fs::read(&path).with_context(|| format!("reading policy {}", path.display()))?;
                    let (net, version) = cemd_proto::policy::PolicyNet::from_safetensors(&bytes)
                        .with_context(|| format!("loading policy {}", path.display()))?;
                    tracing::info!(version, "policy loaded");
                    Some(net)
                }
                None => None,
            };
            let config = render::RenderConfig { seed, max_steps, strip_frames: frames, ..Default::default() };
            let film = render::record(env.as_mut(), policy.as_ref(), &config)?;
            render::write_png_strip(&film, config.strip_frames, &out)?;
            let gif = render::gif_path(&out);
            render::write_gif(&film, &gif)?;
            println!(
                "rendered {} steps ({} frames), return {:.2}, progress {:.2} m: {} and {}",
                film.steps,
                film.frames.len(),
                film.episode_return,
                film.progress,
                out.display(),
                gif.display()
            );
            Ok(())
        }
    }
}

fn list_envs(json: bool) -> Result<()> {
    use std::io::Write;
    // Written through a locked handle so a closed pipe (`| head`) is an error, not a panic.
    let mut out = std::io::stdout().lock();
    let all = envs::registry();
    if json {
        writeln!(out, "{}", serde_json::to_string_pretty(&all)?)?;
        return Ok(());
    }
    writeln!(out, "{:<20} {:>4} {:>4}  description", "name", "obs", "act")?;
    for info in &all {
        writeln!(out, "{:<20} {:>4} {:>4}  {}", info.name, info.obs_dim, info.act_dim, info.description)?;
    }
    let byo = "your own MJCF robot, e.g. mjcf:actor/assets/examples/crawler.xml?alive=0.5 (see envs::mjcf)";
    writeln!(out, "{:<20} {:>4} {:>4}  {byo}", "mjcf:<path.xml>", "-", "-")?;
    Ok(())
}
