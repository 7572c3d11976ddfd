//! `cemd-learner bench`: full learner updates per second (CEMD or a baseline) on random replay
//! data; a baseline's expert transitions are random demonstrations' (5 episodes of 1000 steps,
//! every 20th step, as the expert set picks them).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::methods::expert::{ExpertTransitions, Selection};
use crate::methods::Objective;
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
    /// The RL base (TD3 or SAC).
    pub algo: crate::Algo,
    /// Transitions of random data in replay (episodes of 1000 steps, so n-step chains exist).
    pub replay_size: usize,
    pub seed: u64,
    /// Start from a trained learner's networks and Adam moments (a run's `checkpoint/`) instead of
    /// fresh ones: its dimensions and variant replace the options'. Trained moments hold
    /// subnormals that fresh ones do not ([`crate::denormals`]).
    pub checkpoint: Option<std::path::PathBuf>,
    /// Leave subnormal floats to the CPU's slow path (to measure what flushing them is worth).
    pub keep_denormals: bool,
}

/// The measurement.
#[derive(Debug, Clone)]
pub struct BenchReport {
    pub updates: u64,
    pub seconds: f64,
    pub updates_per_s: f64,
    /// CPU seconds the timed updates used (all threads), where the OS reports it.
    pub cpu_seconds: Option<f64>,
    /// Rows per update (BC's minibatch is its own).
    pub batch_size: usize,
}

/// Random demonstrations' transitions: `episodes` of `steps` steps, every `subsample`-th step.
pub fn random_expert(
    episodes: usize,
    steps: usize,
    subsample: usize,
    obs_dim: usize,
    act_dim: usize,
    seed: u64,
) -> Result<ExpertTransitions, LearnerError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xE4);
    let n = episodes * steps;
    let obs: Vec<f32> = (0..n * obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    let actions: Vec<f32> = (0..n * act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    let ends = (1..=episodes).map(|e| e * steps).collect();
    let demos = cemd_proto::demos::Demonstrations::new(obs_dim, act_dim, obs, actions, ends, None)
        .map_err(|e| LearnerError::Shape(e.to_string()))?;
    let selection = Selection { episodes: (0..episodes).map(|e| (e, e % subsample)).collect(), subsample };
    ExpertTransitions::build(&demos, &selection, steps)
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
    if opts.keep_denormals {
        crate::denormals::keep_denormals();
    }
    let cfg =
        LearnerConfig { variant: opts.variant, algo: opts.algo, seed: opts.seed, ..LearnerConfig::default() };
    let mut learner = match &opts.checkpoint {
        Some(dir) => Learner::load_checkpoint(dir)?,
        None => Learner::new(&cfg, opts.obs_dim, opts.act_dim)?,
    };
    let (obs_dim, act_dim) = (learner.obs_dim(), learner.act_dim());
    let replay = random_replay(opts.replay_size, obs_dim, act_dim, opts.seed)?;
    if learner.method().needs_expert() {
        learner.set_expert_transitions(random_expert(5, 1000, 20, obs_dim, act_dim, opts.seed)?)?;
    }
    let batch_size = if learner.method().objective() == Objective::Regression {
        cfg.bc.batch_size
    } else {
        cfg.batch_size
    };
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
        batch_size,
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
