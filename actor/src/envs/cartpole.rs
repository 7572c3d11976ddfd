//! Fast cart-pole tasks: `inverted-pendulum` and `pendulum-swingup`.

use super::EnvInfo;
use crate::env::Env;

pub fn make(_name: &str) -> Option<Box<dyn Env>> {
    None
}

pub fn registry() -> Vec<EnvInfo> {
    Vec::new()
}
