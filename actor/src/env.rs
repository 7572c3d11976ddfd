//! The environment interface, in the spirit of gymnasium: reset with a seed, step with an action,
//! sizes and bounds known up front. Every task in [`crate::envs`] implements [`Env`].

use thiserror::Error;

/// What an environment is, independent of its state.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EnvSpec {
    /// Registry name, e.g. `hopper`, or `mjcf:<path>` for a user's robot.
    pub name: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Per-dimension action bounds; actions outside them are clipped by `step`.
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    /// Seconds of simulated time per `step` (all substeps together).
    pub control_dt: f32,
    /// Steps after which an episode is truncated (not terminated).
    pub horizon: usize,
    /// The return at which the task counts as mastered (gymnasium's `reward_threshold`), where
    /// there is one: an expert's training may stop there.
    pub reward_threshold: Option<f64>,
}

/// The outcome of one control step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepResult {
    pub observation: Vec<f32>,
    pub reward: f32,
    /// The episode ended for a reason of the task (fell over, pole lost): a true terminal state.
    pub terminated: bool,
    /// The episode was cut by the time limit: not a terminal state for bootstrapping.
    pub truncated: bool,
}

/// A primitive shape in world coordinates, for drawing a frame of the scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    Capsule {
        a: [f32; 3],
        b: [f32; 3],
        radius: f32,
    },
    Sphere {
        center: [f32; 3],
        radius: f32,
    },
    /// An oriented box: center, half extents, rotation as a unit quaternion `[x, y, z, w]`.
    Cuboid {
        center: [f32; 3],
        half_extents: [f32; 3],
        rotation: [f32; 4],
    },
}

#[derive(Debug, Error)]
pub enum EnvError {
    #[error("unknown environment `{0}` (see `cemd-actor envs`)")]
    UnknownEnv(String),
    #[error("action has {got} dimensions, {env} expects {expected}")]
    ActionSize { env: String, expected: usize, got: usize },
    #[error("action dimension {index} is not finite ({value})")]
    NonFiniteAction { index: usize, value: f32 },
    #[error("step called before reset or after the episode ended")]
    NeedsReset,
    #[error("cannot load MJCF model {path}: {reason}")]
    Mjcf { path: String, reason: String },
}

/// A simulated task. Implementations are deterministic: the same seed and actions give
/// bit-identical observations on the same build.
pub trait Env: Send {
    fn spec(&self) -> &EnvSpec;

    /// Starts a new episode; the seed fixes the initial-state noise.
    fn reset(&mut self, seed: u64) -> Vec<f32>;

    /// Advances one control step. Out-of-bound actions are clipped; a non-finite one is an error
    /// and leaves the state untouched.
    fn step(&mut self, action: &[f32]) -> Result<StepResult, EnvError>;

    /// Forward progress of the robot so far (metres along the task's forward axis), for metrics.
    fn progress(&self) -> f32;

    /// The scene's shapes as they are now, for rendering.
    fn primitives(&self) -> Vec<Primitive>;
}

/// Checks an action's size and finiteness and returns it clipped to the spec's bounds.
pub fn clip_action(spec: &EnvSpec, action: &[f32]) -> Result<Vec<f32>, EnvError> {
    if action.len() != spec.act_dim {
        return Err(EnvError::ActionSize {
            env: spec.name.clone(),
            expected: spec.act_dim,
            got: action.len(),
        });
    }
    action
        .iter()
        .enumerate()
        .map(|(index, &value)| {
            if value.is_finite() {
                Ok(value.clamp(spec.action_low[index], spec.action_high[index]))
            } else {
                Err(EnvError::NonFiniteAction { index, value })
            }
        })
        .collect()
}
