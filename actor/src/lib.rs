//! cemd actor: rapier3d environments and the rollout loop.

pub mod bench;
pub mod env;
pub mod envs;
pub mod physics;
pub mod render;
