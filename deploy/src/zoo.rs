//! The expert zoo: `experts/<task>/` holds a trained expert's `policy.safetensors`, its
//! `demos.npz`, a `card.json` saying how it was made and how well it does, and `filmstrip.png`.
//!
//! [`write_expert_dir`] makes such a directory from a trained policy; [`verify_expert_dir`] checks
//! that the card's figures are what the shipped files give. Every figure comes from seeded,
//! deterministic episodes, so anyone can rerun them:
//!
//! - evaluation: `cemd evaluate --env T --policy policy.safetensors --episodes N --seed S` with the
//!   card's `eval.episodes` and `eval.seed` (episode `i` resets with `derive_seed(S, i, 7)`);
//! - demonstrations: `cemd demos record ... --episodes E --seed D` with the card's `demos.seed`
//!   (episode `i` resets with `derive_seed(D, i, 0)`);
//! - film strip: demonstration episode 0 (reset with `derive_seed(D, 0, 0)`).
//!
//! The env and the policy are deterministic, so on the same build the figures repeat to the last
//! bit. Verification passes a mean within the evaluation's noise (`max(1 %, 2 std / sqrt(n))`), in
//! case another CPU or build rounds differently, and says whether every figure was exact.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use cemd_actor::evaluate::record_demonstrations;
use cemd_actor::render;
use cemd_actor::rollout::derive_seed;
use cemd_learner::rate_limiter::RateLimiterConfig;
use cemd_learner::LearnerConfig;
use cemd_proto::demos::Demonstrations;
use serde::{Deserialize, Serialize};

use crate::config::UpConfig;
use crate::demos::{fit_problems, load_policy};
use crate::evaluate::evaluate_file;

pub const CARD: &str = "card.json";
pub const POLICY: &str = "policy.safetensors";
pub const DEMOS: &str = "demos.npz";
pub const FILMSTRIP: &str = "filmstrip.png";

/// What [`write_expert_dir`] needs: the trained policy and how it was made.
#[derive(Debug, Clone)]
pub struct ExpertDirRequest {
    pub task: String,
    /// The trained policy (copied to `OUT/policy.safetensors`).
    pub policy: PathBuf,
    /// The resolved training config (`UpConfig` TOML, e.g. the run directory's `config.toml`).
    pub config_toml: String,
    pub env_steps_trained: u64,
    /// The training run's seed.
    pub seed: u64,
    /// The command line that trained it.
    pub command: String,
    /// The expert directory, e.g. `experts/hopper`.
    pub out: PathBuf,
    /// Evaluation episodes and their seed (10 and 0: `cemd evaluate`'s defaults).
    pub eval_episodes: usize,
    pub eval_seed: u64,
    /// Demonstration episodes and their seed (5 and 0: `cemd demos record`'s defaults).
    pub demo_episodes: usize,
    pub demos_seed: u64,
}

impl ExpertDirRequest {
    /// A request with the zoo's evaluation and demonstration defaults.
    pub fn new(
        task: &str,
        policy: &Path,
        config_toml: String,
        env_steps_trained: u64,
        seed: u64,
        command: &str,
        out: &Path,
    ) -> Self {
        Self {
            task: task.into(),
            policy: policy.into(),
            config_toml,
            env_steps_trained,
            seed,
            command: command.into(),
            out: out.into(),
            eval_episodes: 10,
            eval_seed: 0,
            demo_episodes: 5,
            demos_seed: 0,
        }
    }
}

/// `card.json`: how the expert was made and what it does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExpertCard {
    pub task: String,
    /// `td3` (TD3 on the env's reward), or the CEMD variant for an imitator.
    pub algorithm: String,
    /// The learner's settings, its seed the run's.
    pub td3: LearnerConfig,
    /// Exploration noise of the actors and the rate limiter (`min_inserts`: random start steps).
    pub exploration_noise: f32,
    pub rate: RateLimiterConfig,
    pub env_steps_trained: u64,
    pub seed: u64,
    /// `git rev-parse HEAD` where the card was written (null outside a git checkout).
    pub commit: Option<String>,
    /// Whether tracked files differed from that commit (`git status --porcelain --untracked-files=no`).
    pub dirty: Option<bool>,
    pub command: String,
    pub eval: CardEval,
    pub demos: CardDemos,
    pub filmstrip: CardFilm,
    /// UTC date the card was written, `YYYY-MM-DD`.
    pub created: String,
}

/// Deterministic evaluation (noise 0) of `policy.safetensors`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CardEval {
    pub episodes: usize,
    pub seed: u64,
    pub mean_return: f64,
    pub std_return: f64,
    /// Mean forward distance, metres.
    pub mean_progress: f64,
    pub mean_steps: f64,
}

/// `demos.npz`: deterministic full episodes with their rewards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CardDemos {
    pub file: String,
    pub episodes: usize,
    pub seed: u64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
}

/// `filmstrip.png`: demonstration episode 0, drawn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CardFilm {
    pub file: String,
    /// The reset seed (`derive_seed(demos.seed, 0, 0)`).
    pub seed: u64,
    pub steps: usize,
    pub episode_return: f64,
    pub progress: f64,
}

/// Makes `req.out` an expert directory: copies the policy, evaluates it, records demonstrations,
/// draws the film strip, and writes the card last, so a card means a complete directory.
pub fn write_expert_dir(req: &ExpertDirRequest) -> anyhow::Result<ExpertCard> {
    let config: UpConfig = toml::from_str(&req.config_toml).context("the training config (UpConfig TOML)")?;
    anyhow::ensure!(
        config.env == req.task,
        "the training config is for task {}, not {}",
        config.env,
        req.task
    );
    anyhow::ensure!(
        config.seed == req.seed,
        "the training config's seed is {}, the request says {}",
        config.seed,
        req.seed
    );
    anyhow::ensure!(req.eval_episodes >= 1 && req.demo_episodes >= 1, "episode counts must be at least 1");
    let net = load_policy(&req.policy)?;
    let mut env = cemd_actor::envs::make(&req.task)?;
    let spec = env.spec().clone();
    net.check_fits(spec.obs_dim, spec.act_dim).with_context(|| format!("policy {}", req.policy.display()))?;
    // The card records what the run used: the task's settings where the config left them unset.
    let config = config.for_task(&spec);

    std::fs::create_dir_all(&req.out).with_context(|| format!("creating {}", req.out.display()))?;
    let policy = req.out.join(POLICY);
    // Copying a file onto itself would truncate it.
    if !same_file(&req.policy, &policy) {
        std::fs::copy(&req.policy, &policy)
            .with_context(|| format!("copying {} to {}", req.policy.display(), policy.display()))?;
    }

    let eval = evaluate_file(&req.task, &policy, req.eval_episodes, req.eval_seed, 0.0, None)?.report;
    let demos_path = req.out.join(DEMOS);
    crate::demos::record(&req.task, &policy, req.demo_episodes, req.demos_seed, &demos_path)?;
    // The card's figures are read back from the file as written.
    let (lengths, returns) = episode_lengths_and_returns(&demos_path)?;

    let film_seed = derive_seed(req.demos_seed, 0, 0);
    let film_config = render::RenderConfig { seed: film_seed, ..Default::default() };
    let film = render::record(env.as_mut(), Some(&net), &film_config)?;
    render::write_png_strip(&film, film_config.strip_frames, &req.out.join(FILMSTRIP))?;

    let (commit, dirty) = git_state();
    let card = ExpertCard {
        task: req.task.clone(),
        algorithm: algorithm(&config.learner),
        // The run's seed is the learner's (`UpConfig::learner_config`).
        td3: LearnerConfig { seed: config.seed, ..config.learner.clone() },
        exploration_noise: config.exploration_noise,
        rate: config.rate,
        env_steps_trained: req.env_steps_trained,
        seed: req.seed,
        commit,
        dirty,
        command: req.command.clone(),
        eval: CardEval {
            episodes: eval.episodes,
            seed: req.eval_seed,
            mean_return: eval.mean_return,
            std_return: eval.std_return,
            mean_progress: eval.mean_progress,
            mean_steps: eval.mean_steps,
        },
        demos: CardDemos {
            file: DEMOS.into(),
            episodes: lengths.len(),
            seed: req.demos_seed,
            returns,
            lengths,
        },
        filmstrip: CardFilm {
            file: FILMSTRIP.into(),
            seed: film_seed,
            steps: film.steps,
            episode_return: f64::from(film.episode_return),
            progress: f64::from(film.progress),
        },
        created: utc_date(),
    };
    let card_path = req.out.join(CARD);
    let temporary = req.out.join(format!("{CARD}.tmp"));
    std::fs::write(&temporary, serde_json::to_string_pretty(&card)? + "\n")
        .with_context(|| format!("writing {}", temporary.display()))?;
    std::fs::rename(&temporary, &card_path).with_context(|| format!("writing {}", card_path.display()))?;
    Ok(card)
}

/// `td3` or `sac` for an expert (the env's reward); the variant's name (a CEMD preset, a baseline) for an imitator.
fn algorithm(learner: &LearnerConfig) -> String {
    learner.method_name().into()
}

/// One figure of the card against what the files give now.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// The card's field, e.g. `eval.mean_return`.
    pub name: String,
    pub card: String,
    pub measured: String,
    pub ok: bool,
    /// Equal to float precision (relative 1e-9), not only within the tolerance.
    pub exact: bool,
}

/// Every check of one expert directory.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerifyReport {
    pub dir: PathBuf,
    pub task: String,
    pub checks: Vec<Check>,
}

impl VerifyReport {
    pub fn passed(&self) -> bool {
        self.checks.iter().all(|c| c.ok)
    }

    /// Every figure reproduced to float precision.
    pub fn exact(&self) -> bool {
        self.checks.iter().all(|c| c.exact)
    }

    pub fn failures(&self) -> Vec<&Check> {
        self.checks.iter().filter(|c| !c.ok).collect()
    }
}

/// Checks an expert directory and fails, naming every figure that differs, unless all agree.
pub fn verify_expert_dir(dir: &Path) -> anyhow::Result<VerifyReport> {
    let report = check_expert_dir(dir)?;
    let failures: Vec<String> = report
        .failures()
        .iter()
        .map(|c| format!("{}: card {}, measured {}", c.name, c.card, c.measured))
        .collect();
    anyhow::ensure!(
        failures.is_empty(),
        "expert {} does not match its card: {}",
        dir.display(),
        failures.join("; ")
    );
    Ok(report)
}

/// Re-evaluates `policy.safetensors` with the card's episodes and seed, re-reads `demos.npz` and
/// re-records the demonstrations, and compares each figure with the card (errors only for files
/// that cannot be read).
pub fn check_expert_dir(dir: &Path) -> anyhow::Result<VerifyReport> {
    let card_path = dir.join(CARD);
    let text =
        std::fs::read_to_string(&card_path).with_context(|| format!("reading {}", card_path.display()))?;
    let card: ExpertCard =
        serde_json::from_str(&text).with_context(|| format!("card {}", card_path.display()))?;
    let policy = dir.join(POLICY);
    let mut checks = Vec::new();

    // Evaluation: the mean within the evaluation's noise, the other figures within 1 %.
    let e = evaluate_file(&card.task, &policy, card.eval.episodes, card.eval.seed, 0.0, None)?.report;
    checks.push(count("eval.episodes", card.eval.episodes, e.episodes));
    let noise = 2.0 * card.eval.std_return / (card.eval.episodes as f64).sqrt();
    checks.push(close("eval.mean_return", card.eval.mean_return, e.mean_return, noise));
    checks.push(close("eval.std_return", card.eval.std_return, e.std_return, 0.0));
    checks.push(close("eval.mean_progress", card.eval.mean_progress, e.mean_progress, 0.0));
    checks.push(close("eval.mean_steps", card.eval.mean_steps, e.mean_steps, 0.0));

    // The demonstrations file: what the card says it holds, exactly, and fit for the task.
    let demos_path = dir.join(&card.demos.file);
    let demos = Demonstrations::read_npz(&demos_path)?;
    let env = cemd_actor::envs::make(&card.task)?;
    let problems = fit_problems(&demos, env.spec());
    checks.push(Check {
        name: "demos fit the task".into(),
        card: card.task.clone(),
        measured: if problems.is_empty() { "fits".into() } else { problems.join("; ") },
        ok: problems.is_empty(),
        exact: problems.is_empty(),
    });
    let (lengths, returns) = episode_lengths_and_returns(&demos_path)?;
    checks.push(count("demos.episodes", card.demos.episodes, lengths.len()));
    checks.push(list("demos.lengths", &card.demos.lengths, &lengths, |a, b| a == b));
    checks.push(list("demos.returns", &card.demos.returns, &returns, |a, b| nearly_equal(*a, *b)));

    // The demonstrations are the policy's: recording them again gives the same mean return.
    let net = load_policy(&policy)?;
    let mut env = env;
    let (_, records) = record_demonstrations(env.as_mut(), &net, card.demos.episodes, card.demos.seed)?;
    let again: Vec<f64> = records.iter().map(|r| r.env_return).collect();
    let (card_mean, card_std) = mean_std(&card.demos.returns);
    let mut check = close(
        "demos.returns (recorded again)",
        card_mean,
        mean_std(&again).0,
        2.0 * card_std / (card.demos.returns.len().max(1) as f64).sqrt(),
    );
    check.exact = again.len() == card.demos.returns.len()
        && again.iter().zip(&card.demos.returns).all(|(a, b)| nearly_equal(*a, *b));
    checks.push(check);

    let film = dir.join(&card.filmstrip.file);
    let is_png = std::fs::read(&film).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n"));
    checks.push(Check {
        name: "filmstrip".into(),
        card: card.filmstrip.file.clone(),
        measured: if is_png { "a PNG".into() } else { "missing or not a PNG".into() },
        ok: is_png,
        exact: is_png,
    });
    Ok(VerifyReport { dir: dir.to_path_buf(), task: card.task, checks })
}

/// Every `experts/<task>/` (under `root`) that has a card, sorted.
pub fn expert_dirs(root: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(root).with_context(|| format!("listing {}", root.display()))?;
    let mut dirs: Vec<PathBuf> =
        entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.join(CARD).is_file()).collect();
    dirs.sort();
    Ok(dirs)
}

/// Lengths and returns (f64 sums of the f32 rewards, in order) of a demonstrations file's episodes.
fn episode_lengths_and_returns(path: &Path) -> anyhow::Result<(Vec<usize>, Vec<f64>)> {
    let demos = Demonstrations::read_npz(path)?;
    let rewards = demos.rewards.as_ref().with_context(|| format!("{} has no `rewards`", path.display()))?;
    Ok((0..demos.num_episodes())
        .map(|i| {
            let range = demos.episode_range(i);
            (range.len(), rewards[range].iter().map(|&r| f64::from(r)).sum::<f64>())
        })
        .unzip())
}

/// Equal to float precision: what a deterministic rerun on the same build gives.
fn nearly_equal(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
}

/// `measured` within `max(1 % of card, spread)` of `card` (spread: the evaluation's noise, or 0).
fn close(name: &str, card: f64, measured: f64, spread: f64) -> Check {
    let tolerance = (0.01 * card.abs()).max(spread);
    let exact = nearly_equal(card, measured);
    Check {
        name: name.into(),
        card: format!("{card}"),
        measured: format!("{measured}"),
        ok: exact || (measured - card).abs() <= tolerance,
        exact,
    }
}

fn count(name: &str, card: usize, measured: usize) -> Check {
    let ok = card == measured;
    Check { name: name.into(), card: card.to_string(), measured: measured.to_string(), ok, exact: ok }
}

fn list<T: std::fmt::Debug>(name: &str, card: &[T], measured: &[T], eq: impl Fn(&T, &T) -> bool) -> Check {
    let ok = card.len() == measured.len() && card.iter().zip(measured).all(|(a, b)| eq(a, b));
    Check { name: name.into(), card: format!("{card:?}"), measured: format!("{measured:?}"), ok, exact: ok }
}

fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    (mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt())
}

fn same_file(a: &Path, b: &Path) -> bool {
    matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b)
}

/// The checkout's commit and whether tracked files differ from it; `None` outside git. Optional
/// locks are off, so this never takes the index lock from someone committing.
fn git_state() -> (Option<String>, Option<bool>) {
    let git = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .env("GIT_OPTIONAL_LOCKS", "0")
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let commit = git(&["rev-parse", "HEAD"]).filter(|c| !c.is_empty());
    let dirty =
        commit.as_ref().and(git(&["status", "--porcelain", "--untracked-files=no"])).map(|s| !s.is_empty());
    (commit, dirty)
}

/// Today's UTC date, `YYYY-MM-DD`.
fn utc_date() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    date_of_day((secs / 86_400) as i64)
}

/// The civil date of a day count since 1970-01-01 (Howard Hinnant's `civil_from_days`).
fn date_of_day(days: i64) -> String {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}")
}

/// `cemd expert-card`: the flags of [`ExpertDirRequest`].
#[derive(Debug, Clone, clap::Args)]
pub struct ExpertCardArgs {
    #[arg(long)]
    pub task: String,
    /// The trained policy (e.g. `<run_dir>/best_policy.safetensors`).
    #[arg(long)]
    pub policy: PathBuf,
    /// The resolved training config (e.g. `<run_dir>/config.toml`).
    #[arg(long)]
    pub config: PathBuf,
    /// Env steps the policy was trained for.
    #[arg(long)]
    pub steps: u64,
    /// Seed of the training run (default: the config's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// The command that trained it, as it was typed.
    #[arg(long)]
    pub command: String,
    /// The expert directory, e.g. `experts/hopper`.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub eval_seed: u64,
    #[arg(long, default_value_t = 5)]
    pub demo_episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub demos_seed: u64,
}

/// `cemd experts ...`
#[derive(Debug, Clone, clap::Subcommand)]
pub enum ExpertsCommand {
    /// Check that each expert's card is what its shipped policy and demonstrations give.
    Verify {
        /// Expert directories (default: every `experts/*/` with a card.json).
        dirs: Vec<PathBuf>,
        /// Fail unless every figure is reproduced to float precision.
        #[arg(long)]
        strict: bool,
        #[arg(long)]
        json: bool,
    },
}

/// `cemd expert-card`: writes the directory and prints its card.
pub fn run_expert_card(args: &ExpertCardArgs) -> anyhow::Result<ExpertCard> {
    let config_toml = std::fs::read_to_string(&args.config)
        .with_context(|| format!("reading {}", args.config.display()))?;
    let seed = match args.seed {
        Some(seed) => seed,
        None => {
            toml::from_str::<UpConfig>(&config_toml).with_context(|| args.config.display().to_string())?.seed
        }
    };
    let req = ExpertDirRequest {
        eval_episodes: args.eval_episodes,
        eval_seed: args.eval_seed,
        demo_episodes: args.demo_episodes,
        demos_seed: args.demos_seed,
        ..ExpertDirRequest::new(
            &args.task,
            &args.policy,
            config_toml,
            args.steps,
            seed,
            &args.command,
            &args.out,
        )
    };
    let card = write_expert_dir(&req).with_context(|| format!("expert directory {}", args.out.display()))?;
    println!("{}", serde_json::to_string_pretty(&card)?);
    Ok(card)
}

/// `cemd experts verify`: one line per check, then a verdict per directory; fails if any fails.
pub fn run_experts(command: &ExpertsCommand) -> anyhow::Result<()> {
    let ExpertsCommand::Verify { dirs, strict, json } = command;
    let dirs = if dirs.is_empty() { expert_dirs(Path::new("experts"))? } else { dirs.clone() };
    anyhow::ensure!(!dirs.is_empty(), "no experts/<task>/{CARD} found");
    let mut failed = Vec::new();
    for dir in &dirs {
        let report = check_expert_dir(dir)?;
        let ok = report.passed() && (!strict || report.exact());
        if *json {
            println!("{}", serde_json::json!({ "passed": ok, "exact": report.exact(), "report": report }));
        } else {
            println!("{} ({})", dir.display(), report.task);
            for c in &report.checks {
                let verdict = if c.exact {
                    "exact"
                } else if c.ok {
                    "within noise"
                } else {
                    "DIFFERS"
                };
                println!("  {:<32} {:<13} card {} measured {}", c.name, verdict, c.card, c.measured);
            }
        }
        if !ok {
            failed.push(dir.display().to_string());
        }
    }
    anyhow::ensure!(failed.is_empty(), "these experts do not match their cards: {}", failed.join(", "));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn day_counts_become_dates() {
        assert_eq!(date_of_day(0), "1970-01-01");
        assert_eq!(date_of_day(11_016), "2000-02-29");
        assert_eq!(date_of_day(19_723), "2024-01-01");
    }

    #[test]
    fn a_figure_passes_within_the_noise_and_says_whether_it_was_exact() {
        assert!(close("x", 100.0, 100.0, 0.0).exact);
        let near = close("x", 100.0, 100.9, 0.0);
        assert!(near.ok && !near.exact);
        assert!(!close("x", 100.0, 102.0, 0.0).ok);
        assert!(close("x", 100.0, 104.0, 5.0).ok);
    }
}
