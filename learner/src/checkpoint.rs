//! Checkpoints: a directory with `networks.safetensors` (online and target networks, Adam moments) and
//! `state.json` (format version, config, dimensions, step counters, RNG state). A resumed learner makes
//! exactly the updates the uninterrupted one would have made, given the same replay contents.
//!
//! This is the learner's part; a service run's checkpoint adds the replay buffer and the run's
//! progress ([`crate::resume`]). The expert demonstrations of the BC metric are not saved (set them
//! again after loading).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::LearnerConfig;
use crate::learner::Learner;
use crate::mlp::MlpGroup;
use crate::LearnerError;

const CHECKPOINT_FORMAT_VERSION: u32 = 1;
pub(crate) const NETWORKS_FILE: &str = "networks.safetensors";
pub(crate) const STATE_FILE: &str = "state.json";

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    format_version: u32,
    config: LearnerConfig,
    obs_dim: usize,
    act_dim: usize,
    num_updates: u64,
    /// Absent from checkpoints of builds before the update guard.
    #[serde(default)]
    skipped_updates: u64,
    actor_adam_step: u64,
    critic_adam_step: u64,
    /// DAC's discriminator Adam step (absent for every other method).
    #[serde(default)]
    dac_adam_step: Option<u64>,
    /// SAC's temperature and its Adam state (absent for TD3).
    #[serde(default)]
    temperature: Option<TemperatureState>,
    rng: ChaCha8Rng,
}

/// SAC's scalar parameter `log alpha` and its Adam moments (JSON numbers round-trip f32 exactly).
#[derive(Serialize, Deserialize)]
struct TemperatureState {
    log_alpha: f32,
    adam_step: u64,
    m: f32,
    v: f32,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> LearnerError + '_ {
    move |source| LearnerError::Io { path: path.display().to_string(), source }
}

/// Writes `bytes` to `path` through a temporary file and a rename, so a crash never leaves a torn file.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), LearnerError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// The largest minibatch a checkpoint may name (a million transitions: beyond any run).
const MAX_BATCH_SIZE: usize = 1 << 20;

/// Refuses a state whose networks (online, target and two Adam moments of each parameter, f32)
/// would take more than the `networks_bytes` of its networks file, or whose batch is absurd.
fn check_sizes(state: &CheckpointState, networks_bytes: usize) -> Result<(), String> {
    let (obs, act) = (state.obs_dim, state.act_dim);
    let params = |dims: &[usize], groups: usize| -> Option<usize> {
        dims.windows(2)
            .try_fold(0usize, |n, w| n.checked_add(w[0].checked_mul(w[1])?.checked_add(w[1])?))?
            .checked_mul(groups)
    };
    let cfg = &state.config;
    let actor_out = match cfg.algo {
        crate::config::Algo::Td3 => act,
        crate::config::Algo::Sac => act.saturating_mul(2),
    };
    let actor: Vec<usize> = [&[obs][..], &cfg.actor_hidden[..], &[actor_out][..]].concat();
    let critic = obs.checked_add(act).map(|input| [&[input][..], &cfg.critic_hidden[..], &[1][..]].concat());
    let bytes = params(&actor, 1)
        .zip(critic.and_then(|c| params(&c, 2)))
        .and_then(|(a, c)| a.checked_add(c)?.checked_mul(4 * 4));
    match bytes {
        Some(b) if b <= networks_bytes => {}
        _ => {
            return Err(format!(
            "networks of obs {obs}, act {act}, actor {:?}, critic {:?} do not fit in the {networks_bytes} \
                 bytes of {NETWORKS_FILE}",
            cfg.actor_hidden, cfg.critic_hidden
        ))
        }
    }
    if cfg.batch_size > MAX_BATCH_SIZE {
        return Err(format!("batch_size {} is beyond {MAX_BATCH_SIZE}", cfg.batch_size));
    }
    Ok(())
}

impl Learner {
    /// Saves everything a resume needs into `dir` (created if absent).
    pub fn save_checkpoint(&self, dir: &Path) -> Result<(), LearnerError> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        for (prefix, net) in [
            ("actor", &self.actor),
            ("actor_target", &self.actor_target),
            ("critic", &self.critic),
            ("critic_target", &self.critic_target),
        ] {
            for (name, t) in net.named_params() {
                tensors.insert(format!("{prefix}.{name}"), t.clone());
            }
        }
        for (prefix, opt, net) in
            [("actor", &self.actor_opt, &self.actor), ("critic", &self.critic_opt, &self.critic)]
        {
            for (((name, p), m), v) in net.named_params().iter().zip(&opt.m).zip(&opt.v) {
                tensors.insert(
                    format!("adam.{prefix}.m.{name}"),
                    Tensor::from_slice(m, p.shape(), &Device::Cpu)?,
                );
                tensors.insert(
                    format!("adam.{prefix}.v.{name}"),
                    Tensor::from_slice(v, p.shape(), &Device::Cpu)?,
                );
            }
        }
        if let Some(dac) = &self.dac {
            let params = dac.disc.layers.iter().flat_map(|(w, b)| [w, b]);
            for (k, (p, (m, v))) in params.zip(dac.adam.m.iter().zip(&dac.adam.v)).enumerate() {
                tensors.insert(format!("dac.param.{k}"), p.clone());
                tensors.insert(format!("adam.dac.m.{k}"), Tensor::from_slice(m, p.shape(), &Device::Cpu)?);
                tensors.insert(format!("adam.dac.v.{k}"), Tensor::from_slice(v, p.shape(), &Device::Cpu)?);
            }
        }
        let tmp = dir.join(format!("{NETWORKS_FILE}.tmp"));
        candle_core::safetensors::save(&tensors, &tmp)?;
        std::fs::rename(&tmp, dir.join(NETWORKS_FILE)).map_err(io_err(dir))?;

        let state = CheckpointState {
            format_version: CHECKPOINT_FORMAT_VERSION,
            config: self.cfg.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            num_updates: self.num_updates,
            skipped_updates: self.skipped_updates,
            actor_adam_step: self.actor_opt.step,
            critic_adam_step: self.critic_opt.step,
            dac_adam_step: self.dac.as_ref().map(|d| d.adam.step),
            temperature: self.temperature.as_ref().map(|t| TemperatureState {
                log_alpha: t.log_alpha,
                adam_step: t.step,
                m: t.m,
                v: t.v,
            }),
            rng: self.rng.clone(),
        };
        let json = serde_json::to_vec_pretty(&state).map_err(|e| LearnerError::Checkpoint(e.to_string()))?;
        write_atomic(&dir.join(STATE_FILE), &json)
    }

    /// Restores a learner saved by [`Learner::save_checkpoint`].
    pub fn load_checkpoint(dir: &Path) -> Result<Self, LearnerError> {
        let state_path = dir.join(STATE_FILE);
        let text = std::fs::read(&state_path).map_err(io_err(&state_path))?;
        let state: CheckpointState = serde_json::from_slice(&text)
            .map_err(|e| LearnerError::Checkpoint(format!("{}: {e}", state_path.display())))?;
        if state.format_version != CHECKPOINT_FORMAT_VERSION {
            return Err(LearnerError::Checkpoint(format!(
                "checkpoint format version {} is not supported (expected {CHECKPOINT_FORMAT_VERSION})",
                state.format_version
            )));
        }
        let nets_path = dir.join(NETWORKS_FILE);
        let bytes = std::fs::read(&nets_path).map_err(io_err(&nets_path))?;
        // The sizes come from the networks file, not from numbers in the JSON: a state whose
        // networks could not be in the file beside it is refused before anything is allocated.
        check_sizes(&state, bytes.len())
            .map_err(|reason| LearnerError::Checkpoint(format!("{}: {reason}", state_path.display())))?;
        let mut learner = Learner::new(&state.config, state.obs_dim, state.act_dim)?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
        let get = |name: &str, like: &Tensor| -> Result<Tensor, LearnerError> {
            let t = tensors.get(name).ok_or_else(|| {
                LearnerError::Checkpoint(format!("{}: tensor `{name}` is missing", nets_path.display()))
            })?;
            if t.shape() != like.shape() || t.dtype() != like.dtype() {
                return Err(LearnerError::Checkpoint(format!(
                    "{}: tensor `{name}` is {:?} {:?}, expected {:?} {:?}",
                    nets_path.display(),
                    t.dtype(),
                    t.shape(),
                    like.dtype(),
                    like.shape()
                )));
            }
            let values = t.flatten_all()?.to_vec1::<f32>()?;
            if values.iter().any(|v| !v.is_finite()) {
                return Err(LearnerError::Checkpoint(format!(
                    "{}: tensor `{name}` is not finite",
                    nets_path.display()
                )));
            }
            Ok(t.copy()?)
        };
        let restore = |prefix: &str, net: &mut MlpGroup| -> Result<(), LearnerError> {
            for (l, layer) in net.layers.iter_mut().enumerate() {
                layer.weight = get(&format!("{prefix}.layers.{l}.weight"), &layer.weight)?;
                layer.bias = get(&format!("{prefix}.layers.{l}.bias"), &layer.bias)?;
            }
            Ok(())
        };
        restore("actor", &mut learner.actor)?;
        restore("actor_target", &mut learner.actor_target)?;
        restore("critic", &mut learner.critic)?;
        restore("critic_target", &mut learner.critic_target)?;
        for (prefix, opt, net) in [
            ("actor", &mut learner.actor_opt, &learner.actor),
            ("critic", &mut learner.critic_opt, &learner.critic),
        ] {
            for (((name, p), m), v) in net.named_params().iter().zip(opt.m.iter_mut()).zip(opt.v.iter_mut()) {
                *m = get(&format!("adam.{prefix}.m.{name}"), p)?.flatten_all()?.to_vec1::<f32>()?;
                *v = get(&format!("adam.{prefix}.v.{name}"), p)?.flatten_all()?.to_vec1::<f32>()?;
            }
        }
        if let Some(dac) = &mut learner.dac {
            let mut layers = Vec::with_capacity(dac.disc.layers.len());
            for (l, (w, b)) in dac.disc.layers.iter().enumerate() {
                layers.push((
                    get(&format!("dac.param.{}", 2 * l), w)?,
                    get(&format!("dac.param.{}", 2 * l + 1), b)?,
                ));
            }
            dac.disc.layers = layers;
            let params: Vec<&Tensor> = dac.disc.layers.iter().flat_map(|(w, b)| [w, b]).collect();
            for (k, p) in params.into_iter().enumerate() {
                dac.adam.m[k] = get(&format!("adam.dac.m.{k}"), p)?.flatten_all()?.to_vec1::<f32>()?;
                dac.adam.v[k] = get(&format!("adam.dac.v.{k}"), p)?.flatten_all()?.to_vec1::<f32>()?;
            }
            dac.adam.step = state.dac_adam_step.ok_or_else(|| {
                LearnerError::Checkpoint(format!("{}: no DAC discriminator state", state_path.display()))
            })?;
        }
        if let Some(temperature) = &mut learner.temperature {
            let saved = state.temperature.as_ref().ok_or_else(|| {
                LearnerError::Checkpoint(format!("{}: no SAC temperature state", state_path.display()))
            })?;
            if ![saved.log_alpha, saved.m, saved.v].iter().all(|v| v.is_finite()) {
                return Err(LearnerError::Checkpoint(format!(
                    "{}: the SAC temperature state is not finite",
                    state_path.display()
                )));
            }
            temperature.log_alpha = saved.log_alpha;
            temperature.step = saved.adam_step;
            temperature.m = saved.m;
            temperature.v = saved.v;
        }
        learner.actor_opt.step = state.actor_adam_step;
        learner.critic_opt.step = state.critic_adam_step;
        learner.num_updates = state.num_updates;
        learner.skipped_updates = state.skipped_updates;
        learner.rng = state.rng;
        Ok(learner)
    }
}
