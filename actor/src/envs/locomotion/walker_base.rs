//! PyBullet's `WalkerBase` on rapier: the observation, reward terms, termination, joint scaling and
//! foot contacts shared by every robot of the suite (pybullet_envs `robot_locomotors.py` and
//! `gym_locomotion_envs.py`). A robot only supplies its [`Robot`] description.

use super::articulation::Articulation;
use super::model::{Posture, Robot};
use crate::env::{clip_action, Env, EnvError, EnvSpec, Primitive, StepResult};
use crate::physics::{CONTROL_DT, SUBSTEPS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::EulerRot;

/// Every constant of the PyBullet walker tasks, in one place.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WalkerConfig {
    /// The walk target `(x, y)`; progress is the change of `-distance / dt` towards it.
    pub target: [f32; 2],
    /// Multiplies the torso velocity in the observation.
    pub velocity_scale: f32,
    /// Multiplies joint speeds in the observation.
    pub joint_speed_scale: f32,
    /// Observations are clipped to `+-clip`.
    pub clip: f32,
    /// Cost per unit of `mean(|action * scaled joint speed|)`.
    pub electricity_cost: f32,
    /// Cost per unit of `mean(action^2)`.
    pub stall_torque_cost: f32,
    /// Cost per joint whose scaled position exceeds [`Self::at_limit`] in magnitude.
    pub joints_at_limit_cost: f32,
    pub at_limit: f32,
    /// Each joint starts uniform in `rest +- reset_noise` (rad), all velocities zero.
    pub reset_noise: f32,
    /// Control steps per episode before truncation.
    pub horizon: usize,
}

/// PyBullet's values.
pub const PYBULLET: WalkerConfig = WalkerConfig {
    target: [1000.0, 0.0],
    velocity_scale: 0.3,
    joint_speed_scale: 0.1,
    clip: 5.0,
    electricity_cost: -2.0,
    stall_torque_cost: -0.1,
    joints_at_limit_cost: -0.1,
    at_limit: 0.99,
    reset_noise: 0.1,
    horizon: 1000,
};

/// The reward of one step, term by term (their sum is the reward).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTerms {
    pub alive: f32,
    pub progress: f32,
    pub electricity: f32,
    pub joints_at_limit: f32,
}

impl RewardTerms {
    pub fn total(&self) -> f32 {
        self.alive + self.progress + self.electricity + self.joints_at_limit
    }
}

/// What one look at the robot gives: the observation and the quantities the reward needs.
struct Reading {
    observation: Vec<f32>,
    z: f32,
    pitch: f32,
    /// Torso xy used for the target distance (mean over parts, as PyBullet).
    xy: [f32; 2],
    /// Scaled joint positions and speeds, observation order.
    scaled_positions: Vec<f32>,
    scaled_speeds: Vec<f32>,
    contacts: Vec<bool>,
}

struct Episode {
    body: Articulation,
    initial_z: f32,
    start_x: f32,
    potential: f64,
    steps: usize,
    over: bool,
}

/// A PyBullet-style locomotion task on rapier.
pub struct WalkerEnv {
    robot: Robot,
    config: WalkerConfig,
    spec: EnvSpec,
    contact_parts: Vec<usize>,
    episode: Option<Episode>,
    last_terms: RewardTerms,
}

impl WalkerEnv {
    /// The task for `robot` with PyBullet's constants.
    pub fn new(robot: Robot) -> Self {
        Self::with_config(robot, PYBULLET)
    }

    pub fn with_config(robot: Robot, config: WalkerConfig) -> Self {
        let act_dim = robot.joint_count();
        let spec = EnvSpec {
            name: robot.name.to_string(),
            obs_dim: robot.obs_dim(),
            act_dim,
            action_low: vec![-1.0; act_dim],
            action_high: vec![1.0; act_dim],
            control_dt: CONTROL_DT,
            horizon: config.horizon,
            reward_threshold: None,
        };
        // Robot descriptions are code: a misspelt contact part is a bug caught by the tests.
        let contact_parts = robot
            .contact_parts
            .iter()
            .map(|name| robot.part_index(name).unwrap_or_else(|| panic!("{}: no part `{name}`", robot.name)))
            .collect();
        Self { robot, config, spec, contact_parts, episode: None, last_terms: RewardTerms::default() }
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// The reward terms of the last step.
    pub fn last_reward_terms(&self) -> RewardTerms {
        self.last_terms
    }

    /// The simulated robot of the current episode (for tests and tools: pushing the torso,
    /// reading joint angles); `None` before the first reset.
    pub fn articulation(&self) -> Option<&Articulation> {
        self.episode.as_ref().map(|e| &e.body)
    }

    pub fn articulation_mut(&mut self) -> Option<&mut Articulation> {
        self.episode.as_mut().map(|e| &mut e.body)
    }

    /// PyBullet's potential `-distance / dt`, in f64: about -6e4 for a target 1000 m away, where
    /// f32 would quantise the progress reward to steps of 0.004.
    fn potential(&self, xy: [f32; 2]) -> f64 {
        let dx = f64::from(self.config.target[0]) - f64::from(xy[0]);
        let dy = f64::from(self.config.target[1]) - f64::from(xy[1]);
        -(dx * dx + dy * dy).sqrt() / f64::from(CONTROL_DT)
    }

    fn read(&self, body: &Articulation, initial_z: Option<f32>) -> Reading {
        let c = &self.config;
        let torso = body.part(0);
        let position = torso.translation();
        let (yaw, pitch, roll) = torso.rotation().to_euler(EulerRot::ZYX);
        let n = body.part_count() as f32;
        let (sum_x, sum_y) = (0..body.part_count()).fold((0.0, 0.0), |(x, y), i| {
            let p = body.part(i).translation();
            (x + p.x, y + p.y)
        });
        let xy = [sum_x / n, sum_y / n];
        let z = position.z;
        let angle_to_target = (c.target[1] - xy[1]).atan2(c.target[0] - xy[0]) - yaw;
        // The torso velocity in the heading frame: rotated by -yaw.
        let v = torso.linvel();
        let (sin_yaw, cos_yaw) = yaw.sin_cos();
        let vx = cos_yaw * v.x + sin_yaw * v.y;
        let vy = -sin_yaw * v.x + cos_yaw * v.y;

        let mut observation = Vec::with_capacity(self.spec.obs_dim);
        observation.extend_from_slice(&[
            z - initial_z.unwrap_or(z),
            angle_to_target.sin(),
            angle_to_target.cos(),
            c.velocity_scale * vx,
            c.velocity_scale * vy,
            c.velocity_scale * v.z,
            roll,
            pitch,
        ]);
        let mut scaled_positions = Vec::with_capacity(self.spec.act_dim);
        let mut scaled_speeds = Vec::with_capacity(self.spec.act_dim);
        for (j, hinge) in self.robot.hinges().enumerate() {
            let (angle, speed) = body.joint_state(j);
            let position = hinge.scaled_position(angle);
            let speed = c.joint_speed_scale * speed;
            observation.extend_from_slice(&[position, speed]);
            scaled_positions.push(position);
            scaled_speeds.push(speed);
        }
        let contacts: Vec<bool> = self.contact_parts.iter().map(|&p| body.touches_floor(p)).collect();
        observation.extend(contacts.iter().map(|&touch| if touch { 1.0 } else { 0.0 }));
        for value in &mut observation {
            // A diverged simulation must not leak NaN into a learner: it reads as 0 and ends the episode.
            *value = if value.is_finite() { value.clamp(-c.clip, c.clip) } else { 0.0 };
        }
        Reading { observation, z, pitch, xy, scaled_positions, scaled_speeds, contacts }
    }

    fn reward_terms(&self, reading: &Reading, action: &[f32], old_potential: f64) -> RewardTerms {
        let c = &self.config;
        let n = action.len() as f32;
        let alive =
            (self.robot.alive)(&Posture { z: reading.z, pitch: reading.pitch, contacts: &reading.contacts });
        let power: f32 = action.iter().zip(&reading.scaled_speeds).map(|(a, s)| (a * s).abs()).sum();
        let stall: f32 = action.iter().map(|a| a * a).sum();
        let electricity =
            self.robot.electricity_scale * (c.electricity_cost * power / n + c.stall_torque_cost * stall / n);
        let at_limit = reading.scaled_positions.iter().filter(|p| p.abs() > c.at_limit).count();
        RewardTerms {
            alive,
            progress: (self.potential(reading.xy) - old_potential) as f32,
            electricity,
            joints_at_limit: c.joints_at_limit_cost * at_limit as f32,
        }
    }
}

impl Env for WalkerEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = self.config.reset_noise;
        let angles: Vec<f32> =
            self.robot.hinges().map(|h| h.rest_angle(noise) + rng.random_range(-noise..=noise)).collect();
        let body = Articulation::build(&self.robot, &angles);
        let reading = self.read(&body, None);
        let start_x = body.part(0).translation().x;
        let potential = self.potential(reading.xy);
        self.episode =
            Some(Episode { body, initial_z: reading.z, start_x, potential, steps: 0, over: false });
        self.last_terms = RewardTerms::default();
        reading.observation
    }

    fn step(&mut self, action: &[f32]) -> Result<StepResult, EnvError> {
        let action = clip_action(&self.spec, action)?;
        let mut episode = match self.episode.take() {
            Some(episode) if !episode.over => episode,
            other => {
                self.episode = other;
                return Err(EnvError::NeedsReset);
            }
        };
        let torques = self.robot.hinges().zip(&action).map(|(hinge, a)| hinge.torque * a);
        episode.body.apply_torques(torques);
        episode.body.step(SUBSTEPS);

        let reading = self.read(&episode.body, Some(episode.initial_z));
        let terms = self.reward_terms(&reading, &action, episode.potential);
        episode.potential = self.potential(reading.xy);
        episode.steps += 1;
        let diverged = !episode.body.is_finite();
        let terminated = diverged || (self.robot.ends_when_dead && terms.alive < 0.0);
        let truncated = !terminated && episode.steps >= self.config.horizon;
        episode.over = terminated || truncated;
        self.episode = Some(episode);
        self.last_terms = terms;
        let reward = if diverged { 0.0 } else { terms.total() };
        Ok(StepResult { observation: reading.observation, reward, terminated, truncated })
    }

    fn progress(&self) -> f32 {
        self.episode.as_ref().map_or(0.0, |e| e.body.part(0).translation().x - e.start_x)
    }

    fn primitives(&self) -> Vec<Primitive> {
        self.episode.as_ref().map_or_else(Vec::new, |e| e.body.primitives())
    }
}
