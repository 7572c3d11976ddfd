//! The PyBullet locomotion suite rebuilt on rapier3d: Hopper, Walker2D, HalfCheetah, Ant and
//! Humanoid (REFERENCE.md section 2).
//!
//! Each robot is a small [`model::Robot`] description built in code (world coordinates of the
//! MuJoCo files, see [`model`]); [`walker_base::WalkerEnv`] turns any of them into a task with
//! PyBullet's observation, reward, termination and torques, and [`articulation`] simulates it.
//!
//! Decisions where PyBullet or the task left a choice:
//! - **Robots in code, not MJCF files**: the descriptions are a few dozen lines each, checked by
//!   the compiler, and need no file at run time; the MJCF loader stays the user's path.
//! - **Impulse joints** (2.6x faster than multibody, BENCHMARKS.md); the planar root is the torso
//!   with y translation and x/z rotation locked, the legs held in the plane by their hinges.
//! - **Reset**: each joint uniform in `rest +- 0.1` rad where `rest` is 0 moved inside the range
//!   when the range excludes it (HalfCheetah's front foot, the Ant's ankles): PyBullet starts those
//!   beyond their limits and lets the limit push them back. `z0` is taken at every reset.
//! - **Foot contacts** are read after the step, so the observation and HalfCheetah's alive bonus
//!   see this step's contacts (PyBullet's observation lags them by one step).
//! - **Ant**: density 1000 like the other robots and friction 1.5 on its parts (rapier averages it
//!   with the ground's 0.8; Bullet multiplies).
//! - **Humanoid**: multi-joint bodies become chains of light link parts; each foot sphere is part of
//!   its shin; self-collision excludes ancestors (PyBullet's `EXCLUDE_ALL_PARENTS`).
//! - **HalfCheetah** joint springs pull toward the build pose (0, or the nearest limit).

pub mod ant;
pub mod articulation;
pub mod halfcheetah;
pub mod hopper;
pub mod humanoid;
pub mod model;
pub mod walker2d;
pub mod walker_base;

use super::EnvInfo;
use crate::env::Env;
use model::Robot;
use walker_base::WalkerEnv;

/// The suite's robots, in the order `cemd-actor envs` lists them.
const ROBOTS: [fn() -> Robot; 5] =
    [hopper::robot, walker2d::robot, halfcheetah::robot, ant::robot, humanoid::robot];

/// The robot description registered under `name`.
pub fn robot(name: &str) -> Option<Robot> {
    ROBOTS.iter().map(|build| build()).find(|robot| robot.name == name)
}

pub fn make(name: &str) -> Option<Box<dyn Env>> {
    robot(name).map(|robot| Box::new(WalkerEnv::new(robot)) as Box<dyn Env>)
}

pub fn registry() -> Vec<EnvInfo> {
    ROBOTS
        .iter()
        .map(|build| {
            let robot = build();
            EnvInfo {
                name: robot.name,
                obs_dim: robot.obs_dim(),
                act_dim: robot.joint_count(),
                description: robot.description,
            }
        })
        .collect()
}
