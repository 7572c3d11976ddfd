//! `cemd bench-rewards`: rewarded transitions per second through Zenoh and the reward server.
//! An embedded router, a real reward-server child process, and synthetic actors publishing
//! full-horizon episodes as fast as Zenoh takes them; the clock runs from the first put to the last
//! rewarded batch received.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use cemd_fabric::channel::wait_alive;
use cemd_fabric::{open_session, Inbox, Outbox, ZenohArgs};
use cemd_proto::demos::Demonstrations;
use cemd_proto::keys::{Component, Keys};
use cemd_proto::messages::{RewardedBatch, StreamId, TransitionBatch};
use cemd_proto::wire::decode;
use cemd_reward_server::service::ServerConfig;
use cemd_reward_server::RewardConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::supervisor::Supervisor;

#[derive(Debug, Clone, clap::Args)]
pub struct BenchRewardsArgs {
    #[arg(long, default_value_t = 15)]
    pub obs: usize,
    #[arg(long, default_value_t = 3)]
    pub act: usize,
    /// Synthetic actors (streams published concurrently).
    #[arg(long, default_value_t = 4)]
    pub actors: u32,
    /// Episodes per actor, each of `horizon` steps.
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    #[arg(long, default_value_t = 1000)]
    pub horizon: usize,
    #[arg(long, default_value_t = 50)]
    pub batch_steps: usize,
    #[arg(long, default_value_t = 7460)]
    pub port: u16,
}

fn random(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

pub fn bench_rewards(args: &BenchRewardsArgs, dir: &Path) -> anyhow::Result<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (t, episodes) = (args.horizon, 5);
    let demos = Demonstrations::new(
        args.obs,
        args.act,
        random(&mut rng, t * episodes * args.obs),
        random(&mut rng, t * episodes * args.act),
        (1..=episodes).map(|e| e * t).collect(),
        None,
    )?;
    std::fs::create_dir_all(dir)?;
    let demos_path = dir.join("bench-demos.npz");
    demos.write_npz(&demos_path)?;
    let run = "bench-rewards";
    let keys = Keys::new(run)?;
    let endpoint = format!("tcp/127.0.0.1:{}", args.port);
    let router =
        ZenohArgs { listen: vec![endpoint.clone()], mode: Some("router".into()), ..Default::default() };
    let session = open_session(&router)?;
    let inbox = Inbox::subscribe(&session, &keys.all_rewarded())?;
    let config = ServerConfig {
        run: run.into(),
        demos: demos_path,
        reward: RewardConfig { horizon: Some(t), ..Default::default() },
        ..Default::default()
    };
    let config_path = dir.join("bench-reward-server.toml");
    std::fs::write(&config_path, toml::to_string(&config)?)?;
    let mut children = Supervisor::default();
    let mut child_args = vec![
        "component".into(),
        "reward-server".into(),
        "--config".into(),
        config_path.display().to_string(),
    ];
    child_args.extend(ZenohArgs::client_of(&endpoint).to_flags());
    let exe = std::env::current_exe().context("locating the cemd executable")?;
    children.spawn("reward-server", &exe, &child_args, &[], &dir.join("bench-reward-server.log"))?;
    if wait_alive(&session, &keys.all_alive(Component::RewardServer), 1, Duration::from_secs(30))? < 1 {
        bail!("the reward server did not come up");
    }

    // Prepare every batch before the clock starts: the figure is transport + rewarding only.
    let mut batches = Vec::new();
    for episode in 0..args.episodes {
        for first in (0..t).step_by(args.batch_steps) {
            for actor in 0..args.actors {
                let steps = args.batch_steps.min(t - first);
                batches.push((
                    actor,
                    TransitionBatch {
                        run: run.into(),
                        stream: StreamId { actor, incarnation: 0, episode },
                        first_step: first as u32,
                        policy_version: 0,
                        obs_dim: args.obs as u32,
                        act_dim: args.act as u32,
                        observations: random(&mut rng, steps * args.obs),
                        actions: random(&mut rng, steps * args.act),
                        next_observations: random(&mut rng, steps * args.obs),
                        env_rewards: vec![0.0; steps],
                        terminated: false,
                        truncated: first + steps == t,
                    },
                ));
            }
        }
    }
    let outboxes: Vec<Outbox> = (0..args.actors)
        .map(|a| Outbox::declare(&session, &keys.transitions(a)))
        .collect::<Result<_, _>>()?;
    let total_steps: usize = batches.iter().map(|(_, b)| b.steps()).sum();
    let started = Instant::now();
    for (actor, batch) in &batches {
        outboxes[*actor as usize].put(batch)?;
    }
    let mut received = 0usize;
    let deadline = Instant::now() + Duration::from_secs(300);
    while received < total_steps {
        if Instant::now() > deadline {
            bail!("only {received} of {total_steps} rewarded steps arrived");
        }
        if let Some(d) = inbox.recv_timeout(Duration::from_millis(100)) {
            received += decode::<RewardedBatch>(&d.payload)?.transitions.steps();
        }
    }
    let rate = total_steps as f64 / started.elapsed().as_secs_f64();
    children.shutdown(Duration::from_secs(5));
    Ok(rate)
}
