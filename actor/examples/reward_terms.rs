//! The reward of a locomotion task term by term, summed per episode, for comparing the rapier
//! rebuild with PyBullet's original (`bench/pybullet_reward_terms.py` prints the same columns).
//!
//! ```sh
//! cargo run --release -p cemd-actor --example reward_terms -- ant [EPISODES] [SEED] [POLICY.safetensors]
//! ```
//! Without a policy the actions are uniform in [-1, 1]; with one, the deterministic policy acts.
//! Prints one CSV row per episode, then the mean row.

use anyhow::Context;
use cemd_actor::env::Env;
use cemd_actor::envs::locomotion::{robot, walker_base::WalkerEnv};
use cemd_proto::policy::PolicyNet;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Summed per step; the episode's distance walked (`distance_m`) follows them.
const SUMMED: [&str; 6] = ["steps", "alive", "progress", "electricity", "joints_at_limit", "total"];

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().map_or("ant", String::as_str);
    let episodes: usize = args.get(1).map_or(Ok(10), |s| s.parse()).context("EPISODES")?;
    let seed: u64 = args.get(2).map_or(Ok(0), |s| s.parse()).context("SEED")?;
    let policy = match args.get(3) {
        Some(path) => Some(PolicyNet::from_safetensors(&std::fs::read(path)?)?.0),
        None => None,
    };
    let robot = robot(name).with_context(|| format!("{name} is not a locomotion task"))?;
    let mut env = WalkerEnv::new(robot);
    let act_dim = env.spec().act_dim;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut action = vec![0.0; act_dim];

    println!("episode,{},distance_m", SUMMED.join(","));
    let mut mean = [0.0f64; SUMMED.len() + 1];
    for episode in 0..episodes {
        let mut observation = env.reset(seed.wrapping_add(episode as u64));
        let mut sums = [0.0f64; SUMMED.len() + 1];
        loop {
            match &policy {
                Some(net) => net.act(&observation, &mut action)?,
                None => action.iter_mut().for_each(|a| *a = rng.random_range(-1.0..=1.0)),
            }
            let step = env.step(&action)?;
            let terms = env.last_reward_terms();
            let row = [
                1.0,
                terms.alive,
                terms.progress,
                terms.electricity,
                terms.joints_at_limit,
                step.reward,
                0.0,
            ];
            sums.iter_mut().zip(row).for_each(|(s, v)| *s += f64::from(v));
            observation = step.observation;
            if step.terminated || step.truncated {
                break;
            }
        }
        sums[SUMMED.len()] = f64::from(env.progress());
        let cells: Vec<String> = sums.iter().map(|v| format!("{v:.2}")).collect();
        println!("{episode},{}", cells.join(","));
        mean.iter_mut().zip(sums).for_each(|(m, s)| *m += s / episodes as f64);
    }
    let cells: Vec<String> = mean.iter().map(|v| format!("{v:.2}")).collect();
    println!("mean,{}", cells.join(","));
    Ok(())
}
