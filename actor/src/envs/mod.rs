//! The task registry: names to environments.

pub mod cartpole;
pub mod locomotion;
pub mod mjcf;

use crate::env::{Env, EnvError};

/// One registry entry, as `cemd-actor envs` lists it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EnvInfo {
    pub name: &'static str,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub description: &'static str,
}

/// Builds an environment by registry name, or `mjcf:<path>` for a user's MJCF robot.
pub fn make(name: &str) -> Result<Box<dyn Env>, EnvError> {
    if let Some(env) = mjcf::make(name) {
        return env;
    }
    if let Some(env) = cartpole::make(name) {
        return Ok(env);
    }
    if let Some(env) = locomotion::make(name) {
        return Ok(env);
    }
    Err(EnvError::UnknownEnv(name.to_string()))
}

/// Every registered task (the MJCF loader is not listed: it takes a path).
pub fn registry() -> Vec<EnvInfo> {
    let mut all = cartpole::registry();
    all.extend(locomotion::registry());
    all
}
