//! The cemd wire contract: everything two cemd processes (or a process and a file) must agree on.
//!
//! - [`demos`]: the demonstrations file format (NPZ).
//! - [`policy`]: the policy network's shape, its safetensors encoding and its forward pass.

pub mod demos;
pub mod policy;
