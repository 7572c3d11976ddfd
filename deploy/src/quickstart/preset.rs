//! The imitation settings `cemd quickstart` uses on each task; each flag of the same name overrides
//! its field. The cart-poles need their own (the flags' docs say why, BENCHMARKS.md "Quickstart"
//! has the runs); the robots take PWIL's constants, as the paper-lite grid does (RESULTS.md).

use cemd_learner::start_steps::FAST_TASKS;
use cemd_reward_server::RewardConfig;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preset {
    /// Env steps of CEMD-4 training.
    pub imitation_steps: u64,
    /// Atoms are observations only.
    pub state_only: bool,
    /// Atoms standardised by the demonstrations' spread.
    pub standardize: bool,
    /// A dimension whose expert std is at most this is not standardised.
    pub min_std: f64,
    /// Sharpness of the EMD reward.
    pub beta: f64,
}

impl Preset {
    pub fn for_task(task: &str) -> Self {
        if FAST_TASKS.contains(&task) {
            // Observation atoms in raw units with a sharper reward: the balance's states spread
            // 0.01-0.1, where PWIL's beta for unit-spread atoms leaves the reward nearly flat.
            // 25k env steps on the balance: every run from its shipped expert balanced all 1000
            // steps at every evaluation from 7.5-12.5k on (BENCHMARKS.md, "Quickstart").
            let imitation_steps = if task == "inverted-pendulum" { 25_000 } else { 50_000 };
            Self { imitation_steps, state_only: true, standardize: false, min_std: 0.0, beta: 20.0 }
        } else {
            // PWIL's state-action atoms, standardised, alpha and beta 5. 125k env steps (25k of
            // them TD3's random start) is where the hopper's CEMD-4 runs of the paper-lite grid
            // stood at 0.59-0.91 of the expert, 12.5-18 minutes into runs two at a time. The dimensions a
            // planar robot holds at zero up to rapier's rounding stay unstandardised (min_std).
            Self {
                imitation_steps: 125_000,
                state_only: false,
                standardize: true,
                min_std: 1e-3,
                beta: RewardConfig::default().beta,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cart_poles_keep_their_own_settings_and_the_robots_take_pwils() {
        for task in ["inverted-pendulum", "pendulum-swingup"] {
            let p = Preset::for_task(task);
            assert!(p.state_only && !p.standardize, "{task}");
            assert_eq!(p.beta, 20.0, "{task}");
        }
        assert_eq!(Preset::for_task("inverted-pendulum").imitation_steps, 25_000);
        assert_eq!(Preset::for_task("pendulum-swingup").imitation_steps, 50_000);
        for task in ["hopper", "walker2d", "halfcheetah", "ant", "humanoid"] {
            let p = Preset::for_task(task);
            assert!(!p.state_only && p.standardize, "{task}");
            // PWIL's beta (Dadashi et al. 2021, appendix: beta = 5).
            assert_eq!((p.beta, p.min_std), (5.0, 1e-3), "{task}");
        }
    }
}
