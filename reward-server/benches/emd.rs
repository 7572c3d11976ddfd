//! Reward-server speed: greedy + lower-bound step (N = 250, D = 18 and 61) and exact EMD (1000 x 250).
//! `cargo bench -p cemd-reward-server`; figures in BENCHMARKS.md.

use std::hint::black_box;
use std::sync::Arc;

use cemd_proto::demos::Demonstrations;
use cemd_reward_server::{exact_emd, ExpertConfig, ExpertSet, RewardConfig, StreamRewarder};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const HORIZON: usize = 1000;

/// 5 expert episodes of 1000 steps (subsampled to 250 atoms) and one agent episode of 1000 steps,
/// both Gaussian, the agent shifted and wider (a policy that is close to, but not, the expert).
fn data(obs_dim: usize, act_dim: usize) -> (Demonstrations, Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let expert = Normal::new(0.0f32, 1.0).unwrap();
    let agent = Normal::new(0.3f32, 1.2).unwrap();
    let steps = 5 * HORIZON;
    let obs = (0..steps * obs_dim).map(|_| expert.sample(&mut rng)).collect();
    let act = (0..steps * act_dim).map(|_| expert.sample(&mut rng)).collect();
    let ends = (1..=5).map(|e| e * HORIZON).collect();
    let demos = Demonstrations::new(obs_dim, act_dim, obs, act, ends, None).unwrap();
    let agent_obs = (0..HORIZON * obs_dim).map(|_| agent.sample(&mut rng)).collect();
    let agent_act = (0..HORIZON * act_dim).map(|_| agent.sample(&mut rng)).collect();
    (demos, agent_obs, agent_act)
}

fn greedy_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("greedy_and_lower_bound_step");
    group.throughput(Throughput::Elements(HORIZON as u64));
    for (obs_dim, act_dim) in [(15, 3), (44, 17)] {
        let (demos, obs, act) = data(obs_dim, act_dim);
        let experts = Arc::new(ExpertSet::build(&demos, &ExpertConfig::default(), 0).unwrap());
        assert_eq!(experts.len(), 250);
        // PWIL's T = 1000, a locomotion episode.
        let mut stream =
            StreamRewarder::new(experts, &RewardConfig::default().with_task_horizon(1000)).unwrap();
        let id = BenchmarkId::new("N250_episode_of_1000_steps", format!("D{}", obs_dim + act_dim));
        group.bench_function(id, |b| {
            b.iter(|| {
                stream.reset();
                for (o, a) in obs.chunks_exact(obs_dim).zip(act.chunks_exact(act_dim)) {
                    black_box(stream.step(o, a).unwrap());
                }
            })
        });
    }
    group.finish();
}

fn exact(c: &mut Criterion) {
    let (demos, obs, act) = data(15, 3);
    let experts = ExpertSet::build(&demos, &ExpertConfig::default(), 0).unwrap();
    let agent = experts.agent_atoms(&obs, &act, HORIZON).unwrap();
    let mut group = c.benchmark_group("exact_emd");
    group.sample_size(20);
    group.bench_function("M1000_N250_D18", |b| {
        b.iter(|| black_box(exact_emd(&agent, experts.atoms(), experts.dim()).unwrap()))
    });
    group.finish();
}

criterion_group!(benches, greedy_step, exact);
criterion_main!(benches);
