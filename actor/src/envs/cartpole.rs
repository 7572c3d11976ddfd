//! Fast cart-pole tasks on rapier: `inverted-pendulum` and `pendulum-swingup`.
//!
//! One scene for both (PyBullet's `InvertedPendulumBulletEnv` geometry): a cart (capsule along x,
//! radius 0.1, 0.2 m long) on a slider of range +-1 m, driven by a force of `100 * a` N with
//! `a` in [-1, 1]; a pole (capsule radius 0.049, 0.6 m long) on an unactuated hinge about y.
//! Density 1000 gives a 10.5 kg cart and a 5.0 kg pole. The rail runs at z = 1 m so the hanging
//! pole stays clear of the ground. Observation `[x, vx, cos th, sin th, th_dot]`, th = 0 upright,
//! positive toward +x.
//!
//! - `inverted-pendulum`: starts near upright (th uniform in +-0.1 rad), reward 1 per step,
//!   terminated when |th| > 0.2, horizon 1000 (REFERENCE.md section 2).
//! - `pendulum-swingup`: starts hanging down, never terminates (the slider's limits keep the cart
//!   on the rail), reward in [0, 1] (see [`SwingUpReward`]), horizon [`SWINGUP_HORIZON`] = 250.
//!   Why 250: a swing-up takes about two pendulum periods (1.3 s each, ~160 steps) and 90 more
//!   steps (1.5 s) of balancing show whether it holds, so a 250-step episode carries the whole
//!   task while giving TD3 four times more episodes (resets from hanging down) per env step
//!   than a 1000-step one: 30k steps are 120 episodes. The reward is dense and bounded so that
//!   its scale needs no tuning.

use super::EnvInfo;
use crate::env::{clip_action, Env, EnvError, EnvSpec, Primitive, StepResult};
use crate::physics::{Joint, World, CONTROL_DT, DEFAULT_DENSITY, SUBSTEPS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::Vector;

pub const INVERTED_PENDULUM: &str = "inverted-pendulum";
pub const PENDULUM_SWINGUP: &str = "pendulum-swingup";

/// Cart-pole geometry and actuation, shared by both tasks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartPoleGeometry {
    /// Height of the rail (m).
    pub rail_z: f32,
    /// Slider range: the cart stays within +-this (m).
    pub rail_half_length: f32,
    pub cart_radius: f32,
    pub cart_half_length: f32,
    pub pole_radius: f32,
    pub pole_length: f32,
    /// Newtons per unit of action.
    pub force_per_action: f32,
}

impl Default for CartPoleGeometry {
    fn default() -> Self {
        Self {
            rail_z: 1.0,
            rail_half_length: 1.0,
            cart_radius: 0.1,
            cart_half_length: 0.1,
            pole_radius: 0.049,
            pole_length: 0.6,
            force_per_action: 100.0,
        }
    }
}

/// Balance task constants (PyBullet's InvertedPendulum).
pub const BALANCE_HORIZON: usize = 1000;
/// The balance episode ends when |th| exceeds this (rad).
pub const BALANCE_MAX_ANGLE: f32 = 0.2;
/// Initial angle noise of the balance task, uniform in +-this (rad).
pub const BALANCE_INIT_ANGLE: f32 = 0.1;
/// Swing-up episode length (see the module docs for why 250).
pub const SWINGUP_HORIZON: usize = 250;

/// The swing-up reward: `upright * centered * small_control * small_velocity`, each factor in
/// [0, 1], after dm_control's cartpole:
/// - `upright = (1 + cos th) / 2`: 0 hanging, 1 upright;
/// - `centered = 1 - cart_cost * x^2` (x within +-1);
/// - `small_control = 1 - control_cost * a^2` (a within +-1);
/// - `small_velocity = (1 + exp(-velocity_cost * th_dot^2)) / 2`: spinning through the top pays
///   at most half of holding the pole there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwingUpReward {
    pub cart_cost: f32,
    pub control_cost: f32,
    pub velocity_cost: f32,
    /// Initial noise: th = pi + U(-n, n), x, vx, th_dot each U(-n, n).
    pub init_noise: f32,
}

impl Default for SwingUpReward {
    fn default() -> Self {
        Self { cart_cost: 0.25, control_cost: 0.1, velocity_cost: 0.02, init_noise: 0.05 }
    }
}

impl SwingUpReward {
    pub fn reward(&self, x: f32, theta: f32, theta_dot: f32, action: f32) -> f32 {
        let upright = 0.5 * (1.0 + theta.cos());
        let centered = 1.0 - self.cart_cost * x.clamp(-1.0, 1.0).powi(2);
        let small_control = 1.0 - self.control_cost * action.clamp(-1.0, 1.0).powi(2);
        let small_velocity = 0.5 * (1.0 + (-self.velocity_cost * theta_dot * theta_dot).exp());
        upright * centered * small_control * small_velocity
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Task {
    Balance,
    SwingUp(SwingUpReward),
}

/// The rapier scene of one episode; rebuilt on every reset.
struct Scene {
    world: World,
    slider: Joint,
    hinge: Joint,
}

/// The cart-pole environment; see the module docs for the two tasks.
pub struct CartPole {
    spec: EnvSpec,
    task: Task,
    geometry: CartPoleGeometry,
    scene: Option<Scene>,
    steps: usize,
    done: bool,
}

impl CartPole {
    pub fn inverted_pendulum() -> Self {
        Self::new(INVERTED_PENDULUM, Task::Balance, BALANCE_HORIZON)
    }

    pub fn swing_up(reward: SwingUpReward) -> Self {
        Self::new(PENDULUM_SWINGUP, Task::SwingUp(reward), SWINGUP_HORIZON)
    }

    fn new(name: &str, task: Task, horizon: usize) -> Self {
        // Balancing: every step of the horizon held (gymnasium asks 950 of InvertedPendulum; an
        // expert that records demonstrations should hold all 1000). The swing-up has no known maximum.
        let reward_threshold = matches!(task, Task::Balance).then_some(horizon as f64);
        let spec = EnvSpec {
            name: name.to_string(),
            obs_dim: 5,
            act_dim: 1,
            action_low: vec![-1.0],
            action_high: vec![1.0],
            control_dt: CONTROL_DT,
            horizon,
            reward_threshold,
        };
        Self { spec, task, geometry: CartPoleGeometry::default(), scene: None, steps: 0, done: true }
    }

    /// Cart position (m), cart speed (m/s), pole angle (rad, 0 upright, in [-pi, pi]) and
    /// pole speed (rad/s), or `None` before the first reset.
    pub fn state(&self) -> Option<[f32; 4]> {
        let s = self.scene.as_ref()?;
        Some([
            s.world.joint_position(&s.slider),
            s.world.joint_velocity(&s.slider),
            s.world.joint_position(&s.hinge),
            s.world.joint_velocity(&s.hinge),
        ])
    }

    fn build(&self, x: f32, vx: f32, theta: f32, theta_dot: f32, pole_limits: Option<[f32; 2]>) -> Scene {
        let g = self.geometry;
        let mut world = World::new();
        let pivot = Vector::new(0.0, 0.0, g.rail_z);
        let rail = world.add_anchor(pivot);
        let cart_end = Vector::new(g.cart_half_length, 0.0, 0.0);
        let cart = world.add_capsule(pivot - cart_end, pivot + cart_end, g.cart_radius, DEFAULT_DENSITY);
        let top = pivot + Vector::new(0.0, 0.0, g.pole_length);
        let pole = world.add_capsule(pivot, top, g.pole_radius, DEFAULT_DENSITY);
        let rail_limits = Some([-g.rail_half_length, g.rail_half_length]);
        let slider = world.add_prismatic(rail, cart.body, pivot, Vector::X, rail_limits);
        let hinge = world.add_revolute(cart.body, pole.body, pivot, Vector::Y, pole_limits);

        // Move to the initial state: the joints read 0 in the build pose, so pose the bodies.
        let shift = Vector::new(x, 0.0, 0.0);
        let cart_body = world.body_mut(cart.body);
        cart_body.set_translation(pivot + shift, true);
        cart_body.set_linvel(Vector::new(vx, 0.0, 0.0), true);
        let rotation = rapier3d::prelude::Rotation::from_axis_angle(Vector::Y, theta);
        // From the hinge to the pole's centre; the centre moves with the cart and turns about it.
        let arm = rotation * (0.5 * (top - pivot));
        let pole_body = world.body_mut(pole.body);
        pole_body.set_rotation(rotation, true);
        pole_body.set_translation(pivot + shift + arm, true);
        let angvel = Vector::new(0.0, theta_dot, 0.0);
        pole_body.set_angvel(angvel, true);
        pole_body.set_linvel(Vector::new(vx, 0.0, 0.0) + angvel.cross(arm), true);
        Scene { world, slider, hinge }
    }

    fn observation(&self) -> Vec<f32> {
        let [x, vx, theta, theta_dot] = self.state().unwrap_or_default();
        vec![x, vx, theta.cos(), theta.sin(), theta_dot]
    }
}

impl Env for CartPole {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let scene = match self.task {
            Task::Balance => {
                let theta = rng.random_range(-BALANCE_INIT_ANGLE..=BALANCE_INIT_ANGLE);
                // PyBullet's pole hinge is limited to +-90 degrees.
                let limit = std::f32::consts::FRAC_PI_2;
                self.build(0.0, 0.0, theta, 0.0, Some([-limit, limit]))
            }
            Task::SwingUp(reward) => {
                let n = reward.init_noise;
                let mut noise = || rng.random_range(-n..=n);
                let (x, vx, dtheta, theta_dot) = (noise(), noise(), noise(), noise());
                self.build(x, vx, std::f32::consts::PI + dtheta, theta_dot, None)
            }
        };
        self.scene = Some(scene);
        self.steps = 0;
        self.done = false;
        self.observation()
    }

    fn step(&mut self, action: &[f32]) -> Result<StepResult, EnvError> {
        let action = clip_action(&self.spec, action)?;
        if self.done {
            return Err(EnvError::NeedsReset);
        }
        let force = self.geometry.force_per_action * action[0];
        let scene = self.scene.as_mut().ok_or(EnvError::NeedsReset)?;
        scene.world.apply_joint_effort(&scene.slider, force);
        scene.world.step_substeps(SUBSTEPS);
        self.steps += 1;

        let [x, _, theta, theta_dot] = self.state().unwrap_or_default();
        let (reward, terminated) = match self.task {
            Task::Balance => (1.0, theta.abs() > BALANCE_MAX_ANGLE),
            Task::SwingUp(shape) => (shape.reward(x, theta, theta_dot, action[0]), false),
        };
        let truncated = !terminated && self.steps >= self.spec.horizon;
        self.done = terminated || truncated;
        Ok(StepResult { observation: self.observation(), reward, terminated, truncated })
    }

    fn progress(&self) -> f32 {
        // The cart's position along the rail: the only forward motion there is.
        self.state().map_or(0.0, |s| s[0])
    }

    fn primitives(&self) -> Vec<Primitive> {
        let Some(scene) = &self.scene else { return Vec::new() };
        let mut shapes = scene.world.primitives();
        // Draw the rail as a thin box so the cart's range is visible.
        let g = self.geometry;
        shapes.insert(
            0,
            Primitive::Cuboid {
                center: [0.0, 0.0, g.rail_z],
                half_extents: [g.rail_half_length + g.cart_half_length + g.cart_radius, 0.01, 0.01],
                rotation: [0.0, 0.0, 0.0, 1.0],
            },
        );
        shapes
    }
}

pub fn make(name: &str) -> Option<Box<dyn Env>> {
    match name {
        INVERTED_PENDULUM => Some(Box::new(CartPole::inverted_pendulum())),
        PENDULUM_SWINGUP => Some(Box::new(CartPole::swing_up(SwingUpReward::default()))),
        _ => None,
    }
}

pub fn registry() -> Vec<EnvInfo> {
    vec![
        EnvInfo {
            name: INVERTED_PENDULUM,
            obs_dim: 5,
            act_dim: 1,
            description: "cart-pole balance from near upright; reward 1 per step, ends at |th| > 0.2",
        },
        EnvInfo {
            name: PENDULUM_SWINGUP,
            obs_dim: 5,
            act_dim: 1,
            description: "cart-pole swing-up from hanging down; shaped reward in [0, 1], 250 steps",
        },
    ]
}
