//! Policy network: shape, safetensors encoding, forward pass.
//!
//! The learner trains the actor with candle; actors run it with the pure-Rust forward pass below
//! (no candle), from the safetensors bytes the learner broadcasts. The network is an MLP:
//! ReLU hidden layers, then `tanh` mapped per dimension onto the task's action box:
//! `action_center + action_scale * tanh(..)` (TD3's actor, whose box is `[-max_action, max_action]`).
//!
//! Encoding: one safetensors file with, for every layer `i` (0 = first), `layers.{i}.weight` of shape
//! `[in, out]` (row-major, so `y = x W + b`) and `layers.{i}.bias` of shape `[out]`, plus
//! `max_action` of shape `[act_dim]` (the scale: the box's half range), all f32. The header metadata
//! has one entry, key `cemd-policy`, whose value is the JSON `{"format_version":V,"policy_version":N}`
//! (N: the learner's broadcast counter). One entry, so the same weights and version always encode
//! to the same bytes.
//!
//! Version 1 has no center (a symmetric box); version 2 adds `action_center` of shape `[act_dim]`.
//! A policy with a symmetric box is written as version 1, byte for byte what builds before
//! per-dimension boxes wrote and read; one with an offset box as version 2, which those builds
//! refuse rather than run without its offset.
//!
//! Version 3 is a SAC policy ([`PolicyKind::TanhGaussian`], `crate::tanh_gaussian`): its last layer
//! is `2 act_dim` wide (the means, then the raw log stds), `action_center` is always present, and
//! `log_std_range` of shape `[2]` holds the head's `[log_std_min, log_std_max]`. Its deterministic
//! action is the squashed mean; [`PolicyNet::sample`] draws from it. Builds before version 3 refuse
//! it by its version (they cannot tell a mean from a log std).

use std::collections::HashMap;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use crate::action_bounds::ActionBox;

/// The metadata key that marks a cemd policy.
pub const POLICY_FORMAT: &str = "cemd-policy";
/// The newest encoding: this code reads it and version 1 (see the module doc for which it writes).
pub const POLICY_FORMAT_VERSION: u32 = 3;
/// The encoding of a policy whose action box is symmetric (no `action_center` tensor).
const SYMMETRIC_FORMAT_VERSION: u32 = 1;
/// The encoding of a deterministic policy with an offset box.
const OFFSET_FORMAT_VERSION: u32 = 2;
/// The encoding of a tanh-Gaussian (SAC) policy.
const TANH_GAUSSIAN_FORMAT_VERSION: u32 = 3;

pub use crate::tanh_gaussian::TanhGaussian;

/// What the network's output is.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum PolicyKind {
    /// TD3's actor: one output per action dimension, `center + scale tanh(..)`.
    #[default]
    Deterministic,
    /// SAC's actor: a mean and a raw log std per action dimension (`crate::tanh_gaussian`).
    TanhGaussian(TanhGaussian),
}

impl PolicyKind {
    /// Outputs of the last layer per action dimension.
    pub fn outputs_per_action(&self) -> usize {
        match self {
            PolicyKind::Deterministic => 1,
            PolicyKind::TanhGaussian(_) => 2,
        }
    }
}

/// Why policy bytes or a policy call were refused.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("policy bytes are not valid safetensors: {0}")]
    Safetensors(#[from] safetensors::SafeTensorError),
    #[error("policy metadata `{POLICY_FORMAT}` is malformed: {0}")]
    BadMetadata(String),
    #[error("not a cemd policy: the safetensors metadata has no `{POLICY_FORMAT}` entry")]
    NotAPolicy,
    #[error("policy format version {found} is not supported (this build reads versions 1 to {expected})")]
    WrongFormatVersion { found: u32, expected: u32 },
    #[error("policy tensor `{0}` is missing")]
    MissingTensor(String),
    #[error("policy tensor `{name}` has dtype {found}, expected F32")]
    WrongDtype { name: String, found: String },
    #[error("policy tensor `{name}` has shape {found:?}, expected {expected}")]
    WrongShape { name: String, found: Vec<usize>, expected: String },
    #[error("policy tensor `{name}` holds a non-finite value")]
    NonFinite { name: String },
    #[error("policy spec is invalid: {0}")]
    BadSpec(String),
    #[error("{what} has length {found}, the policy expects {expected}")]
    WrongLength { what: &'static str, found: usize, expected: usize },
    #[error("the policy maps observations of {policy_obs} to actions of {policy_act}, the task has {obs} and {act}")]
    DoesNotFit { policy_obs: usize, policy_act: usize, obs: usize, act: usize },
}

/// The shape of a policy network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicySpec {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Hidden layer widths (TD3: `[256, 256]`).
    pub hidden: Vec<usize>,
    /// Per dimension, the action box's half range: the output is
    /// `action_center + action_scale * tanh(..)`.
    pub action_scale: Vec<f32>,
    /// Per dimension, the action box's center (all 0 for a symmetric box).
    pub action_center: Vec<f32>,
    /// Deterministic (TD3) or tanh-Gaussian (SAC).
    #[serde(default)]
    pub kind: PolicyKind,
}

impl PolicySpec {
    /// TD3's 256-256 actor with the unit box `[-1, 1]`.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            hidden: vec![256, 256],
            action_scale: vec![1.0; act_dim],
            action_center: vec![0.0; act_dim],
            kind: PolicyKind::Deterministic,
        }
    }

    /// A network whose output spans `bounds` (its dimension is the action dimension).
    pub fn with_box(obs_dim: usize, hidden: Vec<usize>, bounds: &ActionBox) -> Self {
        Self {
            obs_dim,
            act_dim: bounds.dim(),
            hidden,
            action_scale: bounds.half_range(),
            action_center: bounds.center(),
            kind: PolicyKind::Deterministic,
        }
    }

    /// The same shape with another kind of output.
    pub fn with_kind(self, kind: PolicyKind) -> Self {
        Self { kind, ..self }
    }

    /// The box the output spans: `[center - scale, center + scale]` per dimension.
    pub fn action_box(&self) -> Result<ActionBox, PolicyError> {
        let low = self.action_center.iter().zip(&self.action_scale).map(|(c, s)| c - s).collect();
        let high = self.action_center.iter().zip(&self.action_scale).map(|(c, s)| c + s).collect();
        ActionBox::new(low, high).map_err(|e| PolicyError::BadSpec(e.to_string()))
    }

    fn is_symmetric(&self) -> bool {
        self.action_center.iter().all(|&c| c == 0.0)
    }

    /// `(in, out)` of every layer, first to last.
    pub fn layer_dims(&self) -> Vec<(usize, usize)> {
        let mut widths = vec![self.obs_dim];
        widths.extend(&self.hidden);
        widths.push(self.act_dim * self.kind.outputs_per_action());
        widths.windows(2).map(|w| (w[0], w[1])).collect()
    }

    /// Refuses empty dimensions and bad action bounds.
    pub fn validate(&self) -> Result<(), PolicyError> {
        if self.obs_dim == 0 || self.act_dim == 0 || self.hidden.contains(&0) {
            return Err(PolicyError::BadSpec(format!(
                "dimensions must be positive (obs {}, act {}, hidden {:?})",
                self.obs_dim, self.act_dim, self.hidden
            )));
        }
        for (name, values) in [("action_scale", &self.action_scale), ("action_center", &self.action_center)] {
            if values.len() != self.act_dim {
                return Err(PolicyError::BadSpec(format!(
                    "{name} has {} entries for act_dim {}",
                    values.len(),
                    self.act_dim
                )));
            }
        }
        if self.action_scale.iter().any(|m| !m.is_finite() || *m <= 0.0) {
            return Err(PolicyError::BadSpec(format!(
                "action_scale must be finite and positive, got {:?}",
                self.action_scale
            )));
        }
        if self.action_center.iter().any(|c| !c.is_finite()) {
            return Err(PolicyError::BadSpec(format!(
                "action_center must be finite, got {:?}",
                self.action_center
            )));
        }
        if let PolicyKind::TanhGaussian(head) = &self.kind {
            head.validate().map_err(PolicyError::BadSpec)?;
        }
        Ok(())
    }
}

/// The value of the `cemd-policy` metadata entry.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PolicyHeader {
    format_version: u32,
    policy_version: u64,
}

/// One dense layer, `y = x W + b` with `W` row-major `[in, out]`.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseLayer {
    pub in_dim: usize,
    pub out_dim: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl DenseLayer {
    /// `out = x W + b`.
    fn forward(&self, x: &[f32], out: &mut [f32]) {
        out.copy_from_slice(&self.bias);
        for (xi, row) in x.iter().zip(self.weight.chunks_exact(self.out_dim)) {
            for (o, w) in out.iter_mut().zip(row) {
                *o += xi * w;
            }
        }
    }
}

/// A policy network with its weights: what the learner broadcasts and the actors run.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyNet {
    spec: PolicySpec,
    layers: Vec<DenseLayer>,
}

impl PolicyNet {
    /// Builds a network from per-layer `(weight [in*out], bias [out])`, checking every shape and value.
    pub fn from_layers(spec: PolicySpec, layers: Vec<(Vec<f32>, Vec<f32>)>) -> Result<Self, PolicyError> {
        spec.validate()?;
        let dims = spec.layer_dims();
        if layers.len() != dims.len() {
            return Err(PolicyError::BadSpec(format!(
                "{} layers given, the spec has {}",
                layers.len(),
                dims.len()
            )));
        }
        let mut checked = Vec::with_capacity(dims.len());
        for (i, ((weight, bias), (in_dim, out_dim))) in layers.into_iter().zip(dims).enumerate() {
            let wname = format!("layers.{i}.weight");
            let bname = format!("layers.{i}.bias");
            if weight.len() != in_dim * out_dim {
                return Err(PolicyError::WrongShape {
                    name: wname,
                    found: vec![weight.len()],
                    expected: format!("{in_dim} x {out_dim} values"),
                });
            }
            if bias.len() != out_dim {
                return Err(PolicyError::WrongShape {
                    name: bname,
                    found: vec![bias.len()],
                    expected: format!("[{out_dim}]"),
                });
            }
            check_finite(&wname, &weight)?;
            check_finite(&bname, &bias)?;
            checked.push(DenseLayer { in_dim, out_dim, weight, bias });
        }
        Ok(Self { spec, layers: checked })
    }

    /// Refuses a policy whose sizes are not the task's (`obs_dim` observations to `act_dim` actions).
    pub fn check_fits(&self, obs_dim: usize, act_dim: usize) -> Result<(), PolicyError> {
        let (policy_obs, policy_act) = (self.spec.obs_dim, self.spec.act_dim);
        if (policy_obs, policy_act) != (obs_dim, act_dim) {
            return Err(PolicyError::DoesNotFit { policy_obs, policy_act, obs: obs_dim, act: act_dim });
        }
        Ok(())
    }

    pub fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    pub fn layers(&self) -> &[DenseLayer] {
        &self.layers
    }

    /// The deterministic action for `obs`: ReLU hidden layers, then `center + scale * tanh(..)`.
    pub fn act(&self, obs: &[f32], out: &mut [f32]) -> Result<(), PolicyError> {
        let spec = &self.spec;
        if obs.len() != spec.obs_dim {
            return Err(PolicyError::WrongLength {
                what: "observation",
                found: obs.len(),
                expected: spec.obs_dim,
            });
        }
        if out.len() != spec.act_dim {
            return Err(PolicyError::WrongLength {
                what: "action buffer",
                found: out.len(),
                expected: spec.act_dim,
            });
        }
        match spec.kind {
            PolicyKind::Deterministic => self.head(obs, out),
            PolicyKind::TanhGaussian(_) => {
                let mut head = vec![0.0; 2 * spec.act_dim];
                self.head(obs, &mut head);
                out.copy_from_slice(&head[..spec.act_dim]);
            }
        }
        // `tanh * scale + center`, in this order: with center 0 it is `tanh * scale` bit for bit.
        for ((o, s), c) in out.iter_mut().zip(&spec.action_scale).zip(&spec.action_center) {
            *o = o.tanh() * s + c;
        }
        Ok(())
    }

    /// Whether the policy is a distribution to sample from (SAC's) rather than one action.
    pub fn is_stochastic(&self) -> bool {
        matches!(self.spec.kind, PolicyKind::TanhGaussian(_))
    }

    /// A sample of a tanh-Gaussian policy for `obs`, from the standard-normal `noise` (one value
    /// per action dimension): `center + scale tanh(mean + std noise)`. A deterministic policy has
    /// nothing to sample and is refused.
    pub fn sample(&self, obs: &[f32], noise: &[f32], out: &mut [f32]) -> Result<(), PolicyError> {
        let spec = &self.spec;
        let PolicyKind::TanhGaussian(gaussian) = spec.kind else {
            return Err(PolicyError::BadSpec("a deterministic policy has no distribution to sample".into()));
        };
        if obs.len() != spec.obs_dim {
            return Err(PolicyError::WrongLength {
                what: "observation",
                found: obs.len(),
                expected: spec.obs_dim,
            });
        }
        for (what, len) in [("action buffer", out.len()), ("noise", noise.len())] {
            if len != spec.act_dim {
                return Err(PolicyError::WrongLength { what, found: len, expected: spec.act_dim });
            }
        }
        let a = spec.act_dim;
        let mut head = vec![0.0; 2 * a];
        self.head(obs, &mut head);
        for (i, o) in out.iter_mut().enumerate() {
            let d =
                gaussian.squash(head[i], head[a + i], noise[i], spec.action_scale[i], spec.action_center[i]);
            *o = d.action;
        }
        Ok(())
    }

    /// The last layer's raw output for `obs` (shapes checked by the caller).
    fn head(&self, obs: &[f32], out: &mut [f32]) {
        let (last, hidden) = self.layers.split_last().expect("a validated spec has at least one layer");
        let mut x = obs.to_vec();
        for layer in hidden {
            let mut h = vec![0.0; layer.out_dim];
            layer.forward(&x, &mut h);
            h.iter_mut().for_each(|v| *v = v.max(0.0));
            x = h;
        }
        last.forward(&x, out);
    }

    /// Encodes the network and its broadcast `version` as safetensors bytes.
    pub fn to_safetensors(&self, version: u64) -> Vec<u8> {
        let f32_bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, layer) in self.layers.iter().enumerate() {
            owned.push((
                format!("layers.{i}.weight"),
                vec![layer.in_dim, layer.out_dim],
                f32_bytes(&layer.weight),
            ));
            owned.push((format!("layers.{i}.bias"), vec![layer.out_dim], f32_bytes(&layer.bias)));
        }
        owned.push(("max_action".into(), vec![self.spec.act_dim], f32_bytes(&self.spec.action_scale)));
        let format_version = match self.spec.kind {
            PolicyKind::Deterministic if self.spec.is_symmetric() => SYMMETRIC_FORMAT_VERSION,
            PolicyKind::Deterministic => OFFSET_FORMAT_VERSION,
            PolicyKind::TanhGaussian(head) => {
                owned.push((
                    "log_std_range".into(),
                    vec![2],
                    f32_bytes(&[head.log_std_min, head.log_std_max]),
                ));
                TANH_GAUSSIAN_FORMAT_VERSION
            }
        };
        if format_version != SYMMETRIC_FORMAT_VERSION {
            owned.push((
                "action_center".into(),
                vec![self.spec.act_dim],
                f32_bytes(&self.spec.action_center),
            ));
        }
        let views: Vec<(String, TensorView<'_>)> = owned
            .iter()
            .map(|(name, shape, data)| {
                let view = TensorView::new(Dtype::F32, shape.clone(), data)
                    .expect("shape and byte length agree by construction");
                (name.clone(), view)
            })
            .collect();
        let header = PolicyHeader { format_version, policy_version: version };
        let header = serde_json::to_string(&header).expect("a two-integer struct serialises");
        let metadata = HashMap::from([(POLICY_FORMAT.to_string(), header)]);
        safetensors::serialize(views, Some(metadata)).expect("serialising in-memory f32 tensors cannot fail")
    }

    /// Decodes bytes written by [`PolicyNet::to_safetensors`], returning the network and its version.
    pub fn from_safetensors(bytes: &[u8]) -> Result<(Self, u64), PolicyError> {
        let (_, header) = SafeTensors::read_metadata(bytes)?;
        let entry =
            header.metadata().as_ref().and_then(|m| m.get(POLICY_FORMAT)).ok_or(PolicyError::NotAPolicy)?;
        let header: PolicyHeader =
            serde_json::from_str(entry).map_err(|e| PolicyError::BadMetadata(e.to_string()))?;
        if !(SYMMETRIC_FORMAT_VERSION..=POLICY_FORMAT_VERSION).contains(&header.format_version) {
            return Err(PolicyError::WrongFormatVersion {
                found: header.format_version,
                expected: POLICY_FORMAT_VERSION,
            });
        }
        let version = header.policy_version;

        let tensors = SafeTensors::deserialize(bytes)?;
        let max_action = read_f32(&tensors, "max_action", 1)?;
        let act_dim = max_action.1[0];
        // Version 1 has no center; versions 2 and 3 must have one.
        let action_center = match (header.format_version, tensors.tensor("action_center").is_ok()) {
            (SYMMETRIC_FORMAT_VERSION, false) => vec![0.0; act_dim],
            (SYMMETRIC_FORMAT_VERSION, true) => {
                return Err(PolicyError::BadMetadata(
                    "format version 1 has no `action_center`, yet the file holds one".into(),
                ))
            }
            _ => {
                let (center, shape) = read_f32(&tensors, "action_center", 1)?;
                if shape != [act_dim] {
                    return Err(PolicyError::WrongShape {
                        name: "action_center".into(),
                        found: shape,
                        expected: format!("[{act_dim}] (as max_action)"),
                    });
                }
                center
            }
        };
        // The layer count is the number of `layers.{i}.weight` tensors present.
        let kind = if header.format_version == TANH_GAUSSIAN_FORMAT_VERSION {
            let (range, shape) = read_f32(&tensors, "log_std_range", 1)?;
            if shape != [2] {
                return Err(PolicyError::WrongShape {
                    name: "log_std_range".into(),
                    found: shape,
                    expected: "[2] (log_std_min, log_std_max)".into(),
                });
            }
            PolicyKind::TanhGaussian(TanhGaussian { log_std_min: range[0], log_std_max: range[1] })
        } else if tensors.tensor("log_std_range").is_ok() {
            return Err(PolicyError::BadMetadata(format!(
                "format version {} has no `log_std_range`, yet the file holds one",
                header.format_version
            )));
        } else {
            PolicyKind::Deterministic
        };
        let n_layers = (0..).take_while(|i| tensors.tensor(&format!("layers.{i}.weight")).is_ok()).count();
        if n_layers == 0 {
            return Err(PolicyError::MissingTensor("layers.0.weight".into()));
        }
        let mut layers = Vec::with_capacity(n_layers);
        let mut widths = Vec::with_capacity(n_layers + 1);
        for i in 0..n_layers {
            let (weight, shape) = read_f32(&tensors, &format!("layers.{i}.weight"), 2)?;
            let (in_dim, out_dim) = (shape[0], shape[1]);
            if let Some(&prev_out) = widths.last() {
                if prev_out != in_dim {
                    return Err(PolicyError::WrongShape {
                        name: format!("layers.{i}.weight"),
                        found: shape,
                        expected: format!("[{prev_out}, _] (the previous layer's output width)"),
                    });
                }
            } else {
                widths.push(in_dim);
            }
            widths.push(out_dim);
            let (bias, _) = read_f32(&tensors, &format!("layers.{i}.bias"), 1)?;
            layers.push((weight, bias));
        }
        let outputs = kind.outputs_per_action();
        if *widths.last().unwrap_or(&0) != act_dim * outputs {
            return Err(PolicyError::WrongShape {
                name: "max_action".into(),
                found: vec![act_dim],
                expected: format!(
                    "[{}] (the last layer's output width, over {outputs} outputs per action)",
                    widths.last().unwrap_or(&0) / outputs
                ),
            });
        }
        let spec = PolicySpec {
            obs_dim: widths[0],
            act_dim,
            hidden: widths[1..widths.len() - 1].to_vec(),
            action_scale: max_action.0,
            action_center,
            kind,
        };
        Ok((Self::from_layers(spec, layers)?, version))
    }
}

fn check_finite(name: &str, values: &[f32]) -> Result<(), PolicyError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(PolicyError::NonFinite { name: name.to_string() })
    }
}

/// Reads an f32 tensor of the given rank, returning its values and shape.
fn read_f32(
    tensors: &SafeTensors<'_>,
    name: &str,
    rank: usize,
) -> Result<(Vec<f32>, Vec<usize>), PolicyError> {
    let view = tensors.tensor(name).map_err(|_| PolicyError::MissingTensor(name.to_string()))?;
    if view.dtype() != Dtype::F32 {
        return Err(PolicyError::WrongDtype { name: name.to_string(), found: format!("{:?}", view.dtype()) });
    }
    let shape = view.shape().to_vec();
    if shape.len() != rank || shape.contains(&0) {
        return Err(PolicyError::WrongShape {
            name: name.to_string(),
            found: shape,
            expected: format!("a non-empty rank-{rank} tensor"),
        });
    }
    let values: Vec<f32> =
        view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    check_finite(name, &values)?;
    Ok((values, shape))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic network (no RNG dependency in proto: a fixed arithmetic pattern).
    fn small_net() -> PolicyNet {
        let spec = PolicySpec {
            obs_dim: 3,
            act_dim: 2,
            hidden: vec![4, 5],
            action_scale: vec![1.0, 2.5],
            action_center: vec![0.0; 2],
            kind: PolicyKind::Deterministic,
        };
        net_of(spec)
    }

    fn net_of(spec: PolicySpec) -> PolicyNet {
        let layers = spec
            .layer_dims()
            .iter()
            .enumerate()
            .map(|(l, &(i, o))| {
                let w = (0..i * o).map(|k| ((k * 7 + l * 3) % 11) as f32 / 11.0 - 0.45).collect();
                let b = (0..o).map(|k| ((k + l) % 3) as f32 * 0.1 - 0.1).collect();
                (w, b)
            })
            .collect();
        PolicyNet::from_layers(spec, layers).unwrap()
    }

    #[test]
    fn roundtrip_keeps_weights_and_version() {
        let net = small_net();
        let bytes = net.to_safetensors(42);
        let (back, version) = PolicyNet::from_safetensors(&bytes).unwrap();
        assert_eq!(version, 42);
        assert_eq!(back, net);
        // Canonical bytes: the same weights and version encode identically.
        assert_eq!(back.to_safetensors(42), bytes);
    }

    #[test]
    fn act_matches_a_hand_computation() {
        let net = small_net();
        let obs = [0.3, -1.2, 0.7];
        let mut x = obs.to_vec();
        for (li, layer) in net.layers().iter().enumerate() {
            let mut y = layer.bias.clone();
            for (j, yj) in y.iter_mut().enumerate() {
                for (i, xi) in x.iter().enumerate() {
                    *yj += xi * layer.weight[i * layer.out_dim + j];
                }
            }
            if li + 1 < net.layers().len() {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            x = y;
        }
        let expected: Vec<f32> = x.iter().zip(&net.spec().action_scale).map(|(v, m)| v.tanh() * m).collect();
        let mut out = [0.0; 2];
        net.act(&obs, &mut out).unwrap();
        for (o, e) in out.iter().zip(&expected) {
            assert!((o - e).abs() < 1e-6, "{out:?} vs {expected:?}");
        }
        assert!(out[1].abs() <= 2.5);
        assert!(matches!(net.act(&[0.0; 2], &mut out), Err(PolicyError::WrongLength { .. })));
    }

    /// Re-encodes `net` with one tensor replaced (or removed when `data` is None).
    fn tampered(
        net: &PolicyNet,
        name: &str,
        data: Option<(Vec<usize>, Vec<f32>)>,
        meta: &[(&str, &str)],
    ) -> Vec<u8> {
        let bytes = net.to_safetensors(1);
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (n, v) in st.tensors() {
            if n == name {
                continue;
            }
            owned.push((n, v.shape().to_vec(), v.data().to_vec()));
        }
        if let Some((shape, values)) = data {
            owned.push((name.into(), shape, values.iter().flat_map(|x| x.to_le_bytes()).collect()));
        }
        let views: Vec<_> = owned
            .iter()
            .map(|(n, s, d)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), d).unwrap()))
            .collect();
        let mut metadata: HashMap<String, String> =
            meta.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        if meta.is_empty() {
            metadata.insert(POLICY_FORMAT.into(), r#"{"format_version":1,"policy_version":1}"#.into());
        }
        safetensors::serialize(views, Some(metadata)).unwrap()
    }

    #[test]
    fn refuses_bad_bytes_with_typed_errors() {
        let net = small_net();
        let err = |b: Vec<u8>| PolicyNet::from_safetensors(&b).unwrap_err();
        assert!(matches!(err(b"garbage".to_vec()), PolicyError::Safetensors(_)));
        assert!(
            matches!(err(tampered(&net, "layers.1.bias", None, &[])), PolicyError::MissingTensor(n) if n == "layers.1.bias")
        );
        assert!(matches!(
            err(tampered(&net, "layers.1.bias", Some((vec![4], vec![0.0; 4])), &[])),
            PolicyError::WrongShape { .. }
        ));
        assert!(matches!(
            err(tampered(&net, "layers.1.weight", Some((vec![3, 5], vec![0.0; 15])), &[])),
            PolicyError::WrongShape { .. }
        ));
        let mut nan = net.layers()[0].bias.clone();
        nan[1] = f32::NAN;
        assert!(matches!(
            err(tampered(&net, "layers.0.bias", Some((vec![4], nan)), &[])),
            PolicyError::NonFinite { .. }
        ));
        assert!(matches!(
            err(tampered(&net, "max_action", Some((vec![3], vec![1.0; 3])), &[])),
            PolicyError::WrongShape { .. }
        ));
        fn header(v: &str) -> Vec<(&str, &str)> {
            vec![(POLICY_FORMAT, v)]
        }
        assert!(matches!(
            err(tampered(&net, "x", None, &header(r#"{"format_version":4,"policy_version":1}"#))),
            PolicyError::WrongFormatVersion { found: 4, expected: 3 }
        ));
        assert!(
            matches!(
                err(tampered(&net, "x", None, &header(r#"{"format_version":2,"policy_version":1}"#))),
                PolicyError::MissingTensor(n) if n == "action_center"
            ),
            "version 2 states its center"
        );
        assert!(
            matches!(
                err(tampered(&net, "action_center", Some((vec![2], vec![1.0; 2])), &[])),
                PolicyError::BadMetadata(_)
            ),
            "version 1 has none"
        );
        assert!(matches!(err(tampered(&net, "x", None, &[("format", "other")])), PolicyError::NotAPolicy));
        assert!(matches!(
            err(tampered(&net, "x", None, &header(r#"{"format_version":1,"policy_version":"abc"}"#))),
            PolicyError::BadMetadata(_)
        ));
    }

    /// The box `[0, 2] x [-3, 1]`: an MJCF robot's `ctrlrange="0 2"` and `"-3 1"`.
    fn offset_net() -> PolicyNet {
        let bounds = ActionBox::new(vec![0.0, -3.0], vec![2.0, 1.0]).unwrap();
        net_of(PolicySpec::with_box(3, vec![4, 5], &bounds))
    }

    #[test]
    fn an_offset_box_maps_tanh_onto_low_to_high_in_every_dimension() {
        let net = offset_net();
        assert_eq!(
            net.spec().action_box().unwrap(),
            ActionBox::new(vec![0.0, -3.0], vec![2.0, 1.0]).unwrap()
        );
        let (mut lowest, mut highest) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for k in 0..400 {
            // Observations large enough to saturate tanh at either end.
            let obs =
                [((k * 37) % 101) as f32 - 50.0, ((k * 53) % 97) as f32 - 48.0, (k % 7) as f32 * 9.0 - 27.0];
            let mut out = [0.0; 2];
            net.act(&obs, &mut out).unwrap();
            for d in 0..2 {
                lowest[d] = lowest[d].min(out[d]);
                highest[d] = highest[d].max(out[d]);
            }
        }
        assert!(lowest[0] >= 0.0 && highest[0] <= 2.0, "[{}, {}] outside [0, 2]", lowest[0], highest[0]);
        assert!(lowest[1] >= -3.0 && highest[1] <= 1.0, "[{}, {}] outside [-3, 1]", lowest[1], highest[1]);
        // Both halves of each box are reached, not only the symmetric box's overlap with it.
        assert!(lowest[0] < 0.5 && highest[0] > 1.5, "[{}, {}]", lowest[0], highest[0]);
        assert!(lowest[1] < -2.0 && highest[1] > 0.0, "[{}, {}]", lowest[1], highest[1]);
    }

    #[test]
    fn an_offset_box_is_written_as_version_2_and_reads_back_exactly() {
        let net = offset_net();
        let bytes = net.to_safetensors(9);
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().as_ref().unwrap()[POLICY_FORMAT].clone();
        assert_eq!(meta, r#"{"format_version":2,"policy_version":9}"#);
        let (back, version) = PolicyNet::from_safetensors(&bytes).unwrap();
        assert_eq!((back, version), (net, 9));
    }

    #[test]
    fn a_symmetric_box_is_still_written_as_version_1() {
        let bytes = small_net().to_safetensors(4);
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().as_ref().unwrap()[POLICY_FORMAT].clone();
        assert_eq!(meta, r#"{"format_version":1,"policy_version":4}"#);
        assert!(SafeTensors::deserialize(&bytes).unwrap().tensor("action_center").is_err());
    }

    #[test]
    fn the_shipped_experts_decode_and_encode_to_their_own_bytes() {
        for task in ["hopper", "halfcheetah", "inverted-pendulum"] {
            let path = format!("{}/../experts/{task}/policy.safetensors", env!("CARGO_MANIFEST_DIR"));
            let bytes = std::fs::read(&path).unwrap();
            let (net, version) = PolicyNet::from_safetensors(&bytes).unwrap();
            assert!(net.spec().action_center.iter().all(|&c| c == 0.0), "{task}");
            assert_eq!(net.to_safetensors(version), bytes, "{task}: re-encoded bytes differ");
        }
    }

    /// A SAC policy on the box `[0, 2] x [-3, 1]` with CleanRL's log-std range.
    fn gaussian_net() -> PolicyNet {
        let bounds = ActionBox::new(vec![0.0, -3.0], vec![2.0, 1.0]).unwrap();
        let head = TanhGaussian { log_std_min: -5.0, log_std_max: 2.0 };
        net_of(PolicySpec::with_box(3, vec![4], &bounds).with_kind(PolicyKind::TanhGaussian(head)))
    }

    /// The last layer's raw outputs by hand (ReLU hidden layers, f64).
    fn raw_head(net: &PolicyNet, obs: &[f32]) -> Vec<f64> {
        let mut x: Vec<f64> = obs.iter().map(|&v| v as f64).collect();
        let n = net.layers().len();
        for (li, layer) in net.layers().iter().enumerate() {
            let mut y: Vec<f64> = layer.bias.iter().map(|&b| b as f64).collect();
            for (i, xi) in x.iter().enumerate() {
                for (o, yo) in y.iter_mut().enumerate() {
                    *yo += xi * layer.weight[i * layer.out_dim + o] as f64;
                }
            }
            if li + 1 < n {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            x = y;
        }
        x
    }

    #[test]
    fn a_tanh_gaussian_policy_acts_on_its_squashed_mean_and_samples_around_it() {
        let net = gaussian_net();
        assert!(net.is_stochastic() && !small_net().is_stochastic());
        assert_eq!(net.layers().last().unwrap().out_dim, 4, "a mean and a raw log std per dimension");
        let obs = [0.4, -0.9, 1.3];
        let raw = raw_head(&net, &obs);
        let (scale, center) = ([1.0f64, 2.0], [1.0f64, -1.0]);
        let mut act = [0.0f32; 2];
        net.act(&obs, &mut act).unwrap();
        let noise = [0.7f32, -1.6];
        let mut sampled = [0.0f32; 2];
        net.sample(&obs, &noise, &mut sampled).unwrap();
        for i in 0..2 {
            let mean = center[i] + scale[i] * raw[i].tanh();
            assert!((act[i] as f64 - mean).abs() < 1e-5, "dim {i}: {} against {mean}", act[i]);
            let log_std = -5.0 + 3.5 * (raw[2 + i].tanh() + 1.0);
            let u = raw[i] + log_std.exp() * noise[i] as f64;
            let want = center[i] + scale[i] * u.tanh();
            assert!((sampled[i] as f64 - want).abs() < 1e-5, "dim {i}: {} against {want}", sampled[i]);
        }
        let mut out = [0.0f32; 2];
        assert!(matches!(
            net.sample(&obs, &[0.0], &mut out),
            Err(PolicyError::WrongLength { what: "noise", .. })
        ));
        assert!(matches!(small_net().sample(&obs, &[0.0; 2], &mut out), Err(PolicyError::BadSpec(_))));
    }

    const V3: &[(&str, &str)] = &[(POLICY_FORMAT, r#"{"format_version":3,"policy_version":1}"#)];

    #[test]
    fn a_tanh_gaussian_policy_is_written_as_version_3_and_reads_back_exactly() {
        let net = gaussian_net();
        let bytes = net.to_safetensors(9);
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        assert!(header.metadata().as_ref().unwrap()[POLICY_FORMAT].contains(r#""format_version":3"#));
        let (back, version) = PolicyNet::from_safetensors(&bytes).unwrap();
        assert_eq!((version, &back), (9, &net));
        assert_eq!(back.to_safetensors(9), bytes);
        // Without its range, or with a layer as wide as a deterministic policy's, it is refused.
        assert!(matches!(
            PolicyNet::from_safetensors(&tampered(&net, "log_std_range", None, V3)).unwrap_err(),
            PolicyError::MissingTensor(n) if n == "log_std_range"
        ));
        let narrow = tampered(&net, "layers.1.weight", Some((vec![4, 2], vec![0.0; 8])), V3);
        let narrow = PolicyNet::from_safetensors(&narrow).unwrap_err();
        assert!(matches!(narrow, PolicyError::WrongShape { .. }), "{narrow}");
        // A range on a deterministic policy is refused rather than ignored.
        let v2 = &[(POLICY_FORMAT, r#"{"format_version":2,"policy_version":1}"#)];
        let stray = tampered(&offset_net(), "log_std_range", Some((vec![2], vec![-5.0, 2.0])), v2);
        assert!(matches!(PolicyNet::from_safetensors(&stray).unwrap_err(), PolicyError::BadMetadata(_)));
    }
}
