//! `cemd-actor bench`: raw environment speed, random actions on one thread.
//!
//! Every step draws a uniform action inside the bounds, steps the environment (observation and
//! reward included, as a learner would use them) and resets when the episode ends, so the figure
//! includes resets, like gymnasium's random-agent loops in `bench/gym_mujoco.py`.

use crate::env::{Env, EnvError};
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// What one benchmark run measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchReport {
    pub env: String,
    pub steps: usize,
    pub episodes: usize,
    pub seconds: f64,
    pub steps_per_second: f64,
    /// Sum of rewards, so the work cannot be optimised away and a broken reward shows.
    pub total_reward: f64,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "bench env={} steps={} episodes={} seconds={:.3} total_reward={:.1} env steps/s: {:.0}",
            self.env, self.steps, self.episodes, self.seconds, self.total_reward, self.steps_per_second
        )
    }
}

/// Steps `env` for `steps` random actions drawn from `seed`.
pub fn run(env: &mut dyn Env, steps: usize, seed: u64) -> Result<BenchReport, EnvError> {
    let spec = env.spec().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let progress = ProgressBar::new(steps as u64).with_style(
        ProgressStyle::with_template("{msg} {bar:40} {pos}/{len} steps ({per_sec})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    progress.set_message(spec.name.clone());
    let mut action = vec![0.0f32; spec.act_dim];
    let mut checksum = 0.0f64;
    let mut episodes = 1;
    let start = Instant::now();
    env.reset(rng.random());
    for step in 0..steps {
        for (a, (lo, hi)) in action.iter_mut().zip(spec.action_low.iter().zip(&spec.action_high)) {
            *a = rng.random_range(*lo..=*hi);
        }
        let result = std::hint::black_box(env.step(&action)?);
        checksum += f64::from(result.reward);
        if result.terminated || result.truncated {
            std::hint::black_box(env.reset(rng.random()));
            episodes += 1;
        }
        if step % 1024 == 0 {
            progress.set_position(step as u64);
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    progress.finish_and_clear();
    Ok(BenchReport {
        env: spec.name,
        steps,
        episodes,
        seconds,
        steps_per_second: steps as f64 / seconds.max(1e-9),
        total_reward: checksum,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_counts_resets_and_ends_with_the_rate() {
        let mut env = crate::envs::make("inverted-pendulum").expect("registered");
        let report = run(env.as_mut(), 2000, 1).expect("random actions are valid");
        assert_eq!(report.steps, 2000);
        // Random actions lose the pole within a few dozen steps, so there are many episodes, and
        // every step pays reward 1.
        assert!(report.episodes > 20, "{} episodes", report.episodes);
        assert_eq!(report.total_reward, 2000.0);
        let line = report.to_string();
        let rate = line.rsplit_once("env steps/s: ").expect("the line ends with the rate").1;
        assert!(rate.parse::<f64>().expect("a number") > 0.0);
    }
}
