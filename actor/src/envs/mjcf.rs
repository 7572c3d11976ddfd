//! Bring your own robot: `--env mjcf:path/to/robot.xml` loads an MJCF model with `rapier3d-mjcf`
//! into the project's [`World`] (our ground at z = 0, gravity 9.8 along -z, 4 substeps of
//! 0.0165/4 s; the file's `<option>` timestep and gravity and its planes are not used).
//!
//! **Actions**: one per `<motor>` actuator on a hinge or slide joint, bounded by its `ctrlrange`
//! (or [-1, 1] without one); the joint receives `gear * a` (N m or N), clipped to `forcerange`
//! if given. Other actuator types (`position`, `velocity`, ...) are refused with an error.
//!
//! **Observation** (`11 + 2 n` values, n = hinge and slide joints outside the root's chain):
//! `[root z, root orientation (w, x, y, z), root linear velocity (3), root angular velocity (3),
//! joint positions (n), joint speeds (n)]`, world frame. The root is the first body under
//! `<worldbody>`.
//!
//! **Physics**: 8 solver iterations per physics step instead of rapier's 4 (setting `iterations`),
//! so that joint limits hold under contact.
//!
//! **Reward** ([`MjcfSettings`], every term configurable in the name, see [`parse_name`]):
//! `forward * dx/dt + alive - ctrl * mean(a^2)`, dx the root's progress along +x in the step.
//! **Termination**: the root falls below `fall * z0` (z0: its height after reset; `fall=0`
//! never ends early), or the simulation diverges. Truncated at `horizon` steps.
//!
//! **Reset**: the model's pose, each joint offset uniformly by up to `noise` (rad or m), zero
//! velocity; the world is rebuilt, so a seed gives a bit-identical episode.

use crate::env::{clip_action, Env, EnvError, EnvSpec, Primitive, StepResult};
use crate::physics::{Joint, World, CONTROL_DT, SUBSTEPS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::RigidBodyHandle;
use rapier3d_mjcf::mjcf_rs::extras::{ActuatorKind, Keyframe};
use rapier3d_mjcf::mjcf_rs::types::Tristate;
use rapier3d_mjcf::{MjcfDofKind, MjcfLoaderOptions, MjcfRobot};
use std::path::Path;

/// The registry prefix of a user's MJCF robot.
pub const PREFIX: &str = "mjcf:";

/// The reward, episode and solver settings of an MJCF robot; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MjcfSettings {
    /// Weight of the root's forward speed (m/s along +x). Key `forward`.
    pub forward: f32,
    /// Bonus per step while not fallen. Key `alive`.
    pub alive: f32,
    /// Weight of the mean squared action. Key `ctrl`.
    pub ctrl: f32,
    /// Fallen when the root is below this fraction of its reset height; 0 disables. Key `fall`.
    pub fall: f32,
    /// Uniform joint-position noise on reset (rad or m). Key `noise`.
    pub noise: f32,
    /// Steps per episode. Key `horizon`.
    pub horizon: usize,
    /// Rapier solver iterations per physics step. Key `iterations`. rapier's default of 4 lets a
    /// loaded knee pass its limit by 0.2 rad under contact; 8 keeps it within about 0.07.
    pub solver_iterations: usize,
}

impl Default for MjcfSettings {
    fn default() -> Self {
        Self {
            forward: 1.0,
            alive: 1.0,
            ctrl: 0.1,
            fall: 0.5,
            noise: 0.1,
            horizon: 1000,
            solver_iterations: 8,
        }
    }
}

/// Splits `mjcf:<path>[?key=value&...]` into the path and the settings, e.g.
/// `mjcf:robot.xml?alive=0&ctrl=0.01&horizon=500`. Keys: forward, alive, ctrl, fall, noise, horizon,
/// iterations.
pub fn parse_name(name: &str) -> Result<(String, MjcfSettings), EnvError> {
    let rest = name.strip_prefix(PREFIX).unwrap_or(name);
    let (path, query) = rest.split_once('?').unwrap_or((rest, ""));
    let bad = |reason: String| EnvError::Mjcf { path: path.to_string(), reason };
    if path.is_empty() {
        return Err(bad("no path given: use mjcf:path/to/robot.xml".into()));
    }
    let mut settings = MjcfSettings::default();
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        let (key, value) =
            pair.split_once('=').ok_or_else(|| bad(format!("setting `{pair}` is not key=value")))?;
        let number = || -> Result<f32, EnvError> {
            value
                .parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("setting `{key}` needs a finite number, got `{value}`")))
        };
        match key {
            "forward" => settings.forward = number()?,
            "alive" => settings.alive = number()?,
            "ctrl" => settings.ctrl = number()?,
            "fall" => settings.fall = number()?,
            "noise" => settings.noise = number()?.abs(),
            "horizon" | "iterations" => {
                let count = value
                    .parse::<usize>()
                    .ok()
                    .filter(|&n| n > 0)
                    .ok_or_else(|| bad(format!("{key} must be a positive integer, got `{value}`")))?;
                if key == "horizon" {
                    settings.horizon = count;
                } else {
                    settings.solver_iterations = count;
                }
            }
            other => {
                return Err(bad(format!(
                "unknown setting `{other}` (known: forward, alive, ctrl, fall, noise, horizon, iterations)"
            )))
            }
        }
    }
    Ok((path.to_string(), settings))
}

/// One actuated joint: index into the robot's joints, gear, force limits.
#[derive(Debug, Clone, Copy)]
struct Motor {
    joint: usize,
    gear: f32,
    force_range: Option<[f32; 2]>,
}

struct Scene {
    world: World,
    root: RigidBodyHandle,
    observed: Vec<Joint>,
    actuated: Vec<Joint>,
    start_x: f32,
    last_x: f32,
    start_z: f32,
}

/// A robot loaded from an MJCF file.
pub struct MjcfEnv {
    spec: EnvSpec,
    settings: MjcfSettings,
    robot: MjcfRobot,
    root_body: usize,
    /// Indices into `robot.joints` of the observed hinges and slides, then of the motors.
    observed: Vec<usize>,
    motors: Vec<Motor>,
    scene: Option<Scene>,
    steps: usize,
    done: bool,
}

impl MjcfEnv {
    /// Loads `mjcf:<path>[?settings]`; every reason a model cannot be used is an
    /// [`EnvError::Mjcf`] naming it.
    pub fn load(name: &str) -> Result<Self, EnvError> {
        let (path, settings) = parse_name(name)?;
        let bad = |reason: String| EnvError::Mjcf { path: path.clone(), reason };
        if !Path::new(&path).is_file() {
            return Err(bad("no such file".into()));
        }
        let (robot, _model) =
            MjcfRobot::from_file(&path, MjcfLoaderOptions::default()).map_err(|e| bad(format!("{e:#}")))?;

        let root_body = (1..robot.bodies.len())
            .find(|&i| !robot.bodies[i].is_intermediate)
            .ok_or_else(|| bad("<worldbody> holds no body".into()))?;
        // The root's own degrees of freedom (a planar root's slides and hinge) are the root
        // pose in the observation already: leave them out of the joint list.
        let mut root_chain = vec![root_body];
        while let Some(j) = robot.joints.iter().find(|j| Some(&j.link2) == root_chain.last() && j.link1 != 0)
        {
            root_chain.push(j.link1);
        }
        let one_dof = |index: usize| {
            robot
                .qpos_dofs
                .iter()
                .any(|d| d.joint == Some(index) && matches!(d.kind, MjcfDofKind::Hinge | MjcfDofKind::Slide))
        };
        let observed: Vec<usize> = (0..robot.joints.len())
            .filter(|&i| one_dof(i) && !root_chain.contains(&robot.joints[i].link2))
            .collect();

        let mut motors = Vec::new();
        let (mut low, mut high) = (Vec::new(), Vec::new());
        for (index, binding) in robot.actuators.iter().enumerate() {
            let actuator = &binding.actuator;
            let label = actuator.name.clone().unwrap_or_else(|| format!("#{index}"));
            if actuator.kind != ActuatorKind::Motor {
                return Err(bad(format!(
                    "actuator `{label}` is a {:?} actuator; only <motor> actuators are supported",
                    actuator.kind
                )));
            }
            let joint = binding
                .joint_index
                .filter(|&j| one_dof(j))
                .ok_or_else(|| bad(format!("actuator `{label}` does not drive a hinge or slide joint")))?;
            let (lo, hi) = match (actuator.ctrl_range, actuator.ctrl_limited) {
                (Some([lo, hi]), limited) if limited != Tristate::False => (lo as f32, hi as f32),
                _ => (-1.0, 1.0),
            };
            if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
                return Err(bad(format!("actuator `{label}` has an empty ctrlrange [{lo}, {hi}]")));
            }
            low.push(lo);
            high.push(hi);
            let force_range = match (actuator.force_range, actuator.force_limited) {
                (Some([lo, hi]), limited) if limited != Tristate::False => Some([lo as f32, hi as f32]),
                _ => None,
            };
            motors.push(Motor { joint, gear: actuator.gear[0] as f32, force_range });
        }
        if motors.is_empty() {
            return Err(bad("the model has no <motor> actuators, so there is nothing to control".into()));
        }
        let spec = EnvSpec {
            name: name.to_string(),
            obs_dim: 11 + 2 * observed.len(),
            act_dim: motors.len(),
            action_low: low,
            action_high: high,
            control_dt: CONTROL_DT,
            horizon: settings.horizon,
            reward_threshold: None,
        };
        let env =
            Self { spec, settings, robot, root_body, observed, motors, scene: None, steps: 0, done: true };
        if env.robot.bodies[root_body].mass.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return Err(bad("the root body has no mass (give it geoms or an <inertial>)".into()));
        }
        // Build once now so a model that cannot be simulated fails at load, not mid-run.
        env.build(&mut ChaCha8Rng::seed_from_u64(0)).map_err(bad)?;
        Ok(env)
    }

    /// The settings in force.
    pub fn settings(&self) -> &MjcfSettings {
        &self.settings
    }

    fn build(&self, rng: &mut ChaCha8Rng) -> Result<Scene, String> {
        let mut world = World::new();
        world.physics.integration_parameters.num_solver_iterations = self.settings.solver_iterations;
        let robot = &self.robot;
        let physics = &mut world.physics;
        let handles = robot.clone().insert_using_impulse_joints(
            &mut physics.bodies,
            &mut physics.colliders,
            &mut physics.impulse_joints,
        );

        // Joint noise through a keyframe: the model's qpos with each hinge and slide offset.
        let mut qpos = Vec::new();
        for dof in &robot.qpos_dofs {
            match dof.kind {
                MjcfDofKind::Free => {
                    let pose = robot.bodies[dof.body].body.position();
                    let (t, q) = (pose.translation / dof.scale.max(f32::EPSILON), pose.rotation);
                    qpos.extend([t.x, t.y, t.z, q.w, q.x, q.y, q.z].map(f64::from));
                }
                MjcfDofKind::Ball => qpos.extend([1.0, 0.0, 0.0, 0.0]),
                MjcfDofKind::Hinge | MjcfDofKind::Slide => {
                    let n = self.settings.noise;
                    let offset = if n > 0.0 { rng.random_range(-n..=n) } else { 0.0 };
                    let offset = if dof.kind == MjcfDofKind::Slide { offset / dof.scale } else { offset };
                    qpos.push(f64::from(dof.reference + offset));
                }
            }
        }
        let key = Keyframe { qpos, ..Default::default() };
        handles.apply_keyframe(&mut world.physics.bodies, robot, &key);

        let root = handles.bodies[self.root_body]
            .as_ref()
            .map(|b| b.body)
            .ok_or("the root body was not inserted")?;
        let adopt = |index: usize| -> Result<Joint, String> {
            let h = handles.joints.get(index).ok_or(format!("joint #{index} was not inserted"))?;
            world
                .adopt_joint(h.joint, h.link1, h.link2)
                .ok_or(format!("joint #{index} is not a hinge or slide"))
        };
        let observed = self.observed.iter().map(|&i| adopt(i)).collect::<Result<Vec<_>, _>>()?;
        let actuated = self.motors.iter().map(|m| adopt(m.joint)).collect::<Result<Vec<_>, _>>()?;
        let position = world.body(root).translation();
        Ok(Scene {
            world,
            root,
            observed,
            actuated,
            start_x: position.x,
            last_x: position.x,
            start_z: position.z,
        })
    }

    fn observation(&self) -> Vec<f32> {
        let Some(scene) = &self.scene else { return vec![0.0; self.spec.obs_dim] };
        let body = scene.world.body(scene.root);
        let (p, q, v, w) = (body.translation(), body.rotation(), body.linvel(), body.angvel());
        let mut obs = Vec::with_capacity(self.spec.obs_dim);
        obs.extend([p.z, q.w, q.x, q.y, q.z, v.x, v.y, v.z, w.x, w.y, w.z]);
        obs.extend(scene.observed.iter().map(|j| scene.world.joint_position(j)));
        obs.extend(scene.observed.iter().map(|j| scene.world.joint_velocity(j)));
        obs
    }
}

impl Env for MjcfEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Vec<f32> {
        // `load` built this model once already, so building cannot fail here.
        self.scene = self.build(&mut ChaCha8Rng::seed_from_u64(seed)).ok();
        self.steps = 0;
        self.done = self.scene.is_none();
        self.observation()
    }

    fn step(&mut self, action: &[f32]) -> Result<StepResult, EnvError> {
        let action = clip_action(&self.spec, action)?;
        if self.done {
            return Err(EnvError::NeedsReset);
        }
        let scene = self.scene.as_mut().ok_or(EnvError::NeedsReset)?;
        for ((motor, joint), a) in self.motors.iter().zip(&scene.actuated).zip(&action) {
            let mut effort = motor.gear * a;
            if let Some([lo, hi]) = motor.force_range {
                effort = effort.clamp(lo, hi);
            }
            scene.world.apply_joint_effort(joint, effort);
        }
        scene.world.step_substeps(SUBSTEPS);
        self.steps += 1;

        let position = scene.world.body(scene.root).translation();
        let speed = (position.x - scene.last_x) / self.spec.control_dt;
        scene.last_x = position.x;
        let r = self.settings;
        let control = action.iter().map(|a| a * a).sum::<f32>() / action.len() as f32;
        let fallen = r.fall > 0.0 && position.z < r.fall * scene.start_z;
        let terminated = fallen || !scene.world.is_finite();
        let reward = if terminated && !scene.world.is_finite() {
            0.0
        } else {
            r.forward * speed + if fallen { 0.0 } else { r.alive } - r.ctrl * control
        };
        let truncated = !terminated && self.steps >= self.spec.horizon;
        self.done = terminated || truncated;
        let mut observation = self.observation();
        // A diverged simulation must still hand the learner finite numbers.
        observation.iter_mut().filter(|v| !v.is_finite()).for_each(|v| *v = 0.0);
        Ok(StepResult { observation, reward, terminated, truncated })
    }

    fn progress(&self) -> f32 {
        self.scene.as_ref().map_or(0.0, |s| s.world.body(s.root).translation().x - s.start_x)
    }

    fn primitives(&self) -> Vec<Primitive> {
        self.scene.as_ref().map_or_else(Vec::new, |s| s.world.primitives())
    }
}

/// Builds `mjcf:<path>` environments; `None` for names without the prefix.
pub fn make(name: &str) -> Option<Result<Box<dyn Env>, EnvError>> {
    name.starts_with(PREFIX).then(|| MjcfEnv::load(name).map(|env| Box::new(env) as Box<dyn Env>))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_parse_and_unknown_ones_are_refused() {
        let (path, r) = parse_name("mjcf:a/b.xml?alive=0&ctrl=0.5&horizon=300&fall=0").unwrap();
        assert_eq!(path, "a/b.xml");
        assert_eq!((r.alive, r.ctrl, r.horizon, r.fall, r.forward), (0.0, 0.5, 300, 0.0, 1.0));
        for bad in
            ["mjcf:a.xml?speed=1", "mjcf:a.xml?ctrl=x", "mjcf:a.xml?horizon=0", "mjcf:a.xml?alive", "mjcf:"]
        {
            assert!(matches!(parse_name(bad), Err(EnvError::Mjcf { .. })), "{bad}");
        }
    }
}
