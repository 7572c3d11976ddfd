//! `cemd demos record`: deterministic episodes of a trained policy, written as demonstrations (NPZ).

use std::path::Path;

use anyhow::Context;
use cemd_actor::evaluate::record_demonstrations;
use cemd_proto::policy::PolicyNet;
use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct RecordReport {
    pub episodes: usize,
    pub steps: usize,
    pub mean_return: f64,
    pub returns: Vec<f64>,
}

/// Loads a policy file (cemd_proto::policy safetensors), naming the file in any error.
pub fn load_policy(path: &Path) -> anyhow::Result<PolicyNet> {
    let bytes = std::fs::read(path).with_context(|| format!("reading policy {}", path.display()))?;
    let (net, _version) =
        PolicyNet::from_safetensors(&bytes).with_context(|| format!("policy {}", path.display()))?;
    Ok(net)
}

pub fn record(
    env: &str,
    policy: &Path,
    episodes: usize,
    seed: u64,
    out: &Path,
) -> anyhow::Result<RecordReport> {
    anyhow::ensure!(episodes >= 1, "--episodes must be at least 1");
    let net = load_policy(policy)?;
    let mut env = cemd_actor::envs::make(env)?;
    let (demos, records) = record_demonstrations(env.as_mut(), &net, episodes, seed)?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    demos.write_npz(out)?;
    let returns: Vec<f64> = records.iter().map(|r| r.env_return).collect();
    Ok(RecordReport {
        episodes,
        steps: demos.num_steps(),
        mean_return: returns.iter().sum::<f64>() / episodes as f64,
        returns,
    })
}

/// `cemd demos inspect`: what a demonstrations file holds, and whether it fits a task.
#[derive(Debug, Clone, Serialize)]
pub struct InspectReport {
    pub file: std::path::PathBuf,
    pub episodes: usize,
    pub steps: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Steps of each episode.
    pub lengths: Vec<usize>,
    /// Sum of each episode's rewards (f64), when the file has `rewards`.
    pub returns: Option<Vec<f64>>,
    /// Per-dimension minimum and maximum over every step.
    pub obs_min: Vec<f32>,
    pub obs_max: Vec<f32>,
    pub act_min: Vec<f32>,
    pub act_max: Vec<f32>,
    /// The task it was checked against (it fits: a misfit is an error).
    pub fits_task: Option<String>,
}

/// Reads and summarises a demonstrations file; with `task`, refuses one that does not fit it
/// (naming the file, the task and every difference), so a wrong file fails here and not mid-run.
pub fn inspect(path: &Path, task: Option<&str>) -> anyhow::Result<InspectReport> {
    let demos = cemd_proto::demos::Demonstrations::read_npz(path)?;
    if let Some(task) = task {
        let env = cemd_actor::envs::make(task)?;
        let problems = fit_problems(&demos, env.spec());
        anyhow::ensure!(
            problems.is_empty(),
            "demonstrations {} do not fit task {task}: {}",
            path.display(),
            problems.join("; ")
        );
    }
    let lengths: Vec<usize> = (0..demos.num_episodes()).map(|i| demos.episode_range(i).len()).collect();
    let returns = demos.rewards.as_ref().map(|rewards| {
        (0..demos.num_episodes())
            .map(|i| rewards[demos.episode_range(i)].iter().map(|&r| f64::from(r)).sum())
            .collect()
    });
    let (obs_min, obs_max) = ranges(&demos.observations, demos.obs_dim);
    let (act_min, act_max) = ranges(&demos.actions, demos.act_dim);
    Ok(InspectReport {
        file: path.to_path_buf(),
        episodes: demos.num_episodes(),
        steps: demos.num_steps(),
        obs_dim: demos.obs_dim,
        act_dim: demos.act_dim,
        lengths,
        returns,
        obs_min,
        obs_max,
        act_min,
        act_max,
        fits_task: task.map(str::to_string),
    })
}

/// Every way the demonstrations differ from what the task produces: sizes, and actions outside
/// the task's bounds (which the task would clip, so an expert could not have taken them).
pub fn fit_problems(
    demos: &cemd_proto::demos::Demonstrations,
    spec: &cemd_actor::env::EnvSpec,
) -> Vec<String> {
    let mut problems = Vec::new();
    if demos.obs_dim != spec.obs_dim {
        problems.push(format!("obs dim is {}, the task's is {}", demos.obs_dim, spec.obs_dim));
    }
    if demos.act_dim != spec.act_dim {
        problems.push(format!("act dim is {}, the task's is {}", demos.act_dim, spec.act_dim));
        return problems;
    }
    for d in 0..spec.act_dim {
        let (lo, hi) = (spec.action_low[d], spec.action_high[d]);
        let outside: Vec<(usize, f32)> = (0..demos.num_steps())
            .map(|t| (t, demos.action(t)[d]))
            .filter(|&(_, a)| a < lo || a > hi)
            .collect();
        if let Some(&(t, a)) = outside.first() {
            problems.push(format!(
                "{} actions of dimension {d} are outside the task's action bounds [{lo}, {hi}] (first: {a} at step {t})",
                outside.len()
            ));
        }
    }
    problems
}

/// Per-dimension (min, max) of a row-major `steps x dim` array.
fn ranges(values: &[f32], dim: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut lo, mut hi) = (vec![f32::INFINITY; dim], vec![f32::NEG_INFINITY; dim]);
    for row in values.chunks_exact(dim.max(1)) {
        for (d, &v) in row.iter().enumerate() {
            lo[d] = lo[d].min(v);
            hi[d] = hi[d].max(v);
        }
    }
    (lo, hi)
}

/// The human form of an [`InspectReport`]: counts, one line per episode, ranges four to a line.
pub fn inspect_text(r: &InspectReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: {} episodes, {} steps, obs dim {}, act dim {}",
        r.file.display(),
        r.episodes,
        r.steps,
        r.obs_dim,
        r.act_dim
    );
    let _ = writeln!(s, "{:>8} {:>8} {:>12}", "episode", "length", "return");
    for (i, len) in r.lengths.iter().enumerate() {
        let ret = r.returns.as_ref().map_or("-".to_string(), |v| format!("{:.3}", v[i]));
        let _ = writeln!(s, "{i:>8} {len:>8} {ret:>12}");
    }
    for (name, lo, hi) in [("observations", &r.obs_min, &r.obs_max), ("actions", &r.act_min, &r.act_max)] {
        let _ = writeln!(s, "{name} per dimension [min, max]:");
        let cells: Vec<String> =
            lo.iter().zip(hi).enumerate().map(|(d, (a, b))| format!("{d:>3} [{a:>9.3}, {b:>9.3}]")).collect();
        for line in cells.chunks(4) {
            let _ = writeln!(s, "  {}", line.join("  "));
        }
    }
    if let Some(task) = &r.fits_task {
        let _ = writeln!(s, "fits task {task} (dimensions and action bounds)");
    }
    s
}
