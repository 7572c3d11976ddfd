//! TD3's start steps per task: the uniform-random env steps collected before the first update (the
//! rate limiter's `min_inserts`), used wherever a configuration leaves them unset. A value set in a
//! config file, a plan or a flag always wins.
//!
//! | task | start steps | why |
//! |---|---|---|
//! | `hopper`, `walker2d`, `halfcheetah`, `ant`, `humanoid`, `mjcf:` robots | 25 000 | sfujim's TD3 (`start_timesteps = 25e3` on the MuJoCo locomotion tasks), what the shipped experts trained with |
//! | `inverted-pendulum`, `pendulum-swingup` | 1 000 | fast tasks: TD3 masters the balance within a few thousand env steps (BENCHMARKS.md), so 25k random steps would be most of a run |

/// Start steps of the locomotion robots (and of a user's MJCF robot).
pub const LOCOMOTION_START_STEPS: u64 = 25_000;
/// Start steps of the fast tasks.
pub const FAST_TASK_START_STEPS: u64 = 1_000;

/// The fast tasks, by registry name.
pub const FAST_TASKS: &[&str] = &["inverted-pendulum", "pendulum-swingup"];

/// The start steps of `task` (a registry name or `mjcf:<path>`).
pub fn start_steps(task: &str) -> u64 {
    if FAST_TASKS.contains(&task) {
        FAST_TASK_START_STEPS
    } else {
        LOCOMOTION_START_STEPS
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_registered_task_has_its_preset() {
        let registry = cemd_actor::envs::registry();
        for task in ["hopper", "walker2d", "halfcheetah", "ant", "humanoid"] {
            assert!(registry.iter().any(|e| e.name == task), "{task} is registered");
            assert_eq!(start_steps(task), 25_000, "{task}");
        }
        for task in FAST_TASKS {
            assert!(registry.iter().any(|e| e.name == *task), "{task} is registered");
            assert_eq!(start_steps(task), 1_000, "{task}");
        }
        assert_eq!(registry.len(), 7, "a new task needs its start steps decided here");
        assert_eq!(start_steps("mjcf:robot.xml"), 25_000);
    }
}
