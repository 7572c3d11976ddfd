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
