//! The PyBullet locomotion suite rebuilt on rapier3d.

use super::EnvInfo;
use crate::env::Env;

pub fn make(_name: &str) -> Option<Box<dyn Env>> {
    None
}

pub fn registry() -> Vec<EnvInfo> {
    Vec::new()
}
