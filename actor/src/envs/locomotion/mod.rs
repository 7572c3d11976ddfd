//! The PyBullet locomotion suite rebuilt on rapier3d: Hopper, Walker2D, HalfCheetah, Ant and
//! Humanoid.
//!
//! Each robot is a small [`model::Robot`] description built in code (world coordinates of the
//! MuJoCo files, see [`model`]); [`walker_base::WalkerEnv`] turns any of them into a task with
//! PyBullet's observation, reward, termination and torques, and [`articulation`] simulates it.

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
