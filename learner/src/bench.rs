//! `cemd-learner bench`: full CEMD updates per second on random replay data.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{Learner, LearnerConfig, LearnerError, ReplayBuffer, Transition, Variant};

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub updates: u64,
    /// Untimed updates first (allocator and caches settle).
    pub warmup: u64,
    pub variant: Variant,
    /// Transitions of random data in replay (episodes of 1000 steps, so n-step chains exist).
    pub replay_size: usize,
    pub seed: u64,
}

/// The measurement.
#[derive(Debug, Clone)]
pub struct BenchReport {
    pub updates: u64,
    pub seconds: f64,
    pub updates_per_s: f64,
    /// CPU seconds the timed updates used (all threads), where the OS reports it.
    pub cpu_seconds: Option<f64>,
}

/// Fills a replay buffer with `size` random transitions in episodes of 1000 steps.
pub fn random_replay(
    size: usize,
    obs_dim: usize,
    act_dim: usize,
    seed: u64,
) -> Result<ReplayBuffer, LearnerError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut replay = ReplayBuffer::new(size, obs_dim, act_dim);
    let mut obs: Vec<f32> = (0..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    for i in 0..size {
        let action: Vec<f32> = (0..act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let next: Vec<f32> = (0..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let step = (i % 1000) as u32;
        let r_g: f32 = rng.random_range(0.0..5.0);
        replay.push(Transition {
            actor: 0,
            episode: (i / 1000) as u64,
            step,
            obs: &obs,
            action: &action,
            next_obs: &next,
            r_g,
            r_ub: r_g + rng.random_range(0.0..0.5),
            env_reward: rng.random_range(-1.0..1.0),
            terminal: step == 999 && rng.random_bool(0.5),
        })?;
        obs = next;
    }
    Ok(replay)
}

/// Times `updates` learner updates (after `warmup` untimed ones).
pub fn run(opts: &BenchOptions) -> Result<BenchReport, LearnerError> {
    let cfg = LearnerConfig { variant: opts.variant, seed: opts.seed, ..LearnerConfig::default() };
    let replay = random_replay(opts.replay_size, opts.obs_dim, opts.act_dim, opts.seed)?;
    let mut learner = Learner::new(&cfg, opts.obs_dim, opts.act_dim)?;
    for _ in 0..opts.warmup {
        learner.update(&replay)?;
    }
    let cpu_start = process_cpu_seconds();
    let start = Instant::now();
    for _ in 0..opts.updates {
        learner.update(&replay)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let cpu_seconds = process_cpu_seconds().zip(cpu_start).map(|(end, start)| end - start);
    Ok(BenchReport {
        updates: opts.updates,
        seconds,
        updates_per_s: opts.updates as f64 / seconds,
        cpu_seconds,
    })
}

/// CPU seconds this process has used so far (all threads), from `/proc/self/stat`; `None` off Linux.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15 (1-based).
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    // Linux reports in USER_HZ clock ticks, 100 per second on every mainstream architecture.
    Some((utime + stime) / 100.0)
}

/// The 1-minute load average, from `/proc/loadavg`.
pub fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}
