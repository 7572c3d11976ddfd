//! Behaviour of the learner through its public API: variants, checkpoints, metrics, learning.

use cemd_learner::bench::random_replay;
use cemd_learner::resume::{self, Progress, RunState};
use cemd_learner::service::RunConfig;
use cemd_learner::{Learner, LearnerConfig, ReplayBuffer, RewardSource, Transition, Variant};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Small networks so the tests stay fast; the code paths are those of the 256-256 default.
fn small_config(variant: Variant, seed: u64) -> LearnerConfig {
    LearnerConfig {
        seed,
        variant,
        batch_size: 32,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        replay_capacity: 10_000,
        ..LearnerConfig::default()
    }
}

/// A random replay whose env reward equals r_g, so `cemd1` and `env` see the same TD reward.
fn replay_with_env_equal_to_rg() -> ReplayBuffer {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut replay = ReplayBuffer::new(2000, 4, 2);
    for i in 0..2000u32 {
        let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let next: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let r_g = rng.random_range(0.0..5.0);
        replay
            .push(Transition {
                actor: i % 3,
                episode: u64::from(i / 300),
                step: (i / 3) % 100,
                obs: &obs,
                action: &[rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)],
                next_obs: &next,
                r_g,
                r_ub: r_g + 1.0,
                env_reward: r_g,
                terminal: i % 97 == 0,
            })
            .unwrap();
    }
    replay
}

#[test]
fn cemd1_equals_plain_td3_on_r_g() {
    let replay = replay_with_env_equal_to_rg();
    let mut cemd1 = Learner::new(&small_config(Variant::Cemd1, 3), 4, 2).unwrap();
    let env_cfg = LearnerConfig { reward_source: RewardSource::Env, ..small_config(Variant::Cemd4, 3) };
    let mut td3 = Learner::new(&env_cfg, 4, 2).unwrap();
    let mut cemd4 = Learner::new(&small_config(Variant::Cemd4, 3), 4, 2).unwrap();
    for _ in 0..41 {
        cemd1.update(&replay).unwrap();
        td3.update(&replay).unwrap();
        cemd4.update(&replay).unwrap();
    }
    assert_eq!(cemd1.policy().unwrap(), td3.policy().unwrap());
    let (m1, m2) = (cemd1.metrics().unwrap(), td3.metrics().unwrap());
    assert_eq!(m1, m2);
    assert_eq!(m1.loss_ub, None);
    assert_eq!(m1.loss_lb, None);
    // The extra terms do change the updates.
    assert_ne!(cemd1.policy().unwrap(), cemd4.policy().unwrap());
    let m4 = cemd4.metrics().unwrap();
    assert!(m4.loss_ub.is_some() && m4.loss_lb.is_some() && m4.lb_gap.is_some());
}

#[test]
fn same_seed_same_weights_and_updates() {
    let replay = replay_with_env_equal_to_rg();
    let run = |seed| {
        let mut l = Learner::new(&small_config(Variant::Cemd4, seed), 4, 2).unwrap();
        for _ in 0..10 {
            l.update(&replay).unwrap();
        }
        l.policy().unwrap()
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
}

#[test]
fn checkpoint_resume_makes_the_same_updates() {
    checkpoint_resume_makes_the_same_updates_with(small_config(Variant::Cemd4, 8), 4 * 6 + 2 * 2 * 6);
}

/// SAC's temperature and its Adam state travel in the checkpoint too (its actor target is kept,
/// unused, so the file has TD3's tensors).
#[test]
fn a_sac_checkpoint_resumes_to_the_same_updates() {
    let cfg = LearnerConfig { algo: cemd_learner::Algo::Sac, ..small_config(Variant::Cemd4, 8) };
    checkpoint_resume_makes_the_same_updates_with(cfg, 4 * 6 + 2 * 2 * 6);
}

fn checkpoint_resume_makes_the_same_updates_with(cfg: LearnerConfig, tensors: usize) {
    let replay = random_replay(3000, 5, 2, 4).unwrap();
    let mut straight = Learner::new(&cfg, 5, 2).unwrap();
    for _ in 0..31 {
        straight.update(&replay).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    straight.save_checkpoint(dir.path()).unwrap();
    let mut resumed = Learner::load_checkpoint(dir.path()).unwrap();
    assert_eq!(resumed.num_updates(), 31);
    assert_eq!(resumed.config(), straight.config());
    straight.metrics().unwrap();
    for _ in 0..30 {
        straight.update(&replay).unwrap();
        resumed.update(&replay).unwrap();
    }
    assert_eq!(straight.policy().unwrap(), resumed.policy().unwrap());
    assert_eq!(straight.metrics().unwrap(), resumed.metrics().unwrap());
    // Critics, targets and Adam moments too: the two checkpoints hold the same tensors.
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    straight.save_checkpoint(a.path()).unwrap();
    resumed.save_checkpoint(b.path()).unwrap();
    let load = |d: &std::path::Path| {
        let map = candle_core::safetensors::load(d.join("networks.safetensors"), &candle_core::Device::Cpu)
            .unwrap();
        let mut v: Vec<(String, Vec<f32>)> =
            map.into_iter().map(|(k, t)| (k, t.flatten_all().unwrap().to_vec1().unwrap())).collect();
        v.sort_by(|x, y| x.0.cmp(&y.0));
        v
    };
    let (ta, tb) = (load(a.path()), load(b.path()));
    assert_eq!(ta.len(), tensors);
    assert_eq!(ta, tb);
    let state = |d: &std::path::Path| std::fs::read_to_string(d.join("state.json")).unwrap();
    assert_eq!(state(a.path()), state(b.path()), "the optimiser steps, RNG and temperature agree");
}

#[test]
fn rewards_of_1e30_that_got_into_replay_never_make_the_weights_non_finite() {
    // What a disabled plausibility check lets through: a few finite but absurd rewards.
    let mut replay = replay_with_env_equal_to_rg();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for i in 0..10u32 {
        let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let transition = Transition {
            actor: 7,
            episode: 0,
            step: i,
            obs: &obs,
            action: &[0.5, -0.5],
            next_obs: &obs,
            r_g: 1e30,
            r_ub: 1e30,
            env_reward: 0.0,
            terminal: false,
        };
        replay.push(transition).unwrap();
    }
    let mut learner = Learner::new(&small_config(Variant::Cemd4, 5), 4, 2).unwrap();
    let mut made = 0;
    for _ in 0..200 {
        made += u64::from(learner.update(&replay).unwrap());
    }
    assert!(learner.skipped_updates() > 0, "a 1e30 reward was sampled and its update skipped");
    assert_eq!(learner.num_updates(), made, "only the updates made are counted as updates");
    assert!(made > 150, "most minibatches hold no poisoned reward: {made} of 200 made");
    let bytes = learner.export_policy(made).expect("the policy stays finite");
    cemd_proto::policy::PolicyNet::from_safetensors(&bytes).expect("and loads");
}

/// A service run's progress record, for checkpoint tests.
fn progress(updates: u64, env_steps: u64) -> Progress {
    Progress {
        format_version: 1,
        config: RunConfig::default(),
        env_steps,
        updates,
        policy_version: updates,
        next_eval: 5000,
        last_eval_at: None,
        last_eval: None,
        best: None,
        csv_rows: 0,
        wall_s: 1.5,
        malformed: 0,
        implausible: 0,
        train_returns: vec![3.0],
        finished: false,
    }
}

#[test]
fn a_learner_and_replay_checkpoint_round_trip_makes_bit_identical_next_updates() {
    // The replay goes on receiving after the checkpoint, as a resumed run's does: both copies get
    // the same new transitions, and must sample the same minibatches from them.
    let mut replay = random_replay(700, 5, 2, 4).unwrap();
    let cfg = LearnerConfig { replay_capacity: 700, ..small_config(Variant::Cemd4, 8) };
    let mut straight = Learner::new(&cfg, 5, 2).unwrap();
    for _ in 0..25 {
        straight.update(&replay).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    resume::save(dir.path(), &straight, &replay, &progress(25, 700)).unwrap();
    let restored = resume::load(dir.path(), 5, 2, 700).unwrap();
    assert_eq!(restored.progress, progress(25, 700));
    let (mut resumed, mut resumed_replay) = (restored.learner, restored.replay);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for i in 0..300u32 {
        let obs: Vec<f32> = (0..5).map(|_| rng.random_range(-1.0..1.0)).collect();
        let t = Transition {
            actor: 9,
            episode: 1,
            step: i,
            obs: &obs,
            action: &[0.5, -0.5],
            next_obs: &obs,
            r_g: 1.0,
            r_ub: 2.0,
            env_reward: 0.0,
            terminal: false,
        };
        replay.push(t).unwrap();
        resumed_replay.push(t).unwrap();
        if i % 10 == 0 {
            straight.update(&replay).unwrap();
            resumed.update(&resumed_replay).unwrap();
        }
    }
    for _ in 0..20 {
        straight.update(&replay).unwrap();
        resumed.update(&resumed_replay).unwrap();
    }
    assert_eq!(straight.export_policy(1).unwrap(), resumed.export_policy(1).unwrap());
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    straight.save_checkpoint(a.path()).unwrap();
    resumed.save_checkpoint(b.path()).unwrap();
    let bytes = |d: &std::path::Path| std::fs::read(d.join("networks.safetensors")).unwrap();
    assert_eq!(bytes(a.path()), bytes(b.path()), "critics, targets and Adam moments differ");
}

#[test]
fn a_kill_between_the_renames_resumes_from_the_previous_checkpoint_and_corruption_is_refused() {
    let replay = random_replay(200, 3, 1, 4).unwrap();
    let cfg = LearnerConfig { replay_capacity: 200, ..small_config(Variant::Cemd1, 2) };
    let mut learner = Learner::new(&cfg, 3, 1).unwrap();
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(resume::state(dir.path()).unwrap(), RunState::Fresh);
    learner.update(&replay).unwrap();
    resume::save(dir.path(), &learner, &replay, &progress(1, 200)).unwrap();
    learner.update(&replay).unwrap();
    resume::save(dir.path(), &learner, &replay, &progress(2, 200)).unwrap();
    // A kill after the first rename of the next save: only `checkpoint.previous` is left.
    std::fs::rename(dir.path().join("checkpoint"), dir.path().join("checkpoint.previous")).unwrap();
    std::fs::create_dir(dir.path().join("checkpoint.partial")).unwrap();
    let restored = resume::load(dir.path(), 3, 1, 200).unwrap();
    assert_eq!((restored.learner.num_updates(), restored.progress.updates), (2, 2));
    assert!(matches!(resume::state(dir.path()).unwrap(), RunState::Interrupted(_)));
    // A flipped byte in the replay: refused, naming the file.
    let replay_file = dir.path().join("checkpoint.previous/replay.safetensors");
    let mut bytes = std::fs::read(&replay_file).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&replay_file, bytes).unwrap();
    let err = resume::load(dir.path(), 3, 1, 200).err().unwrap().to_string();
    assert!(err.contains("replay.safetensors") && err.contains("corrupt"), "{err}");
    // Another replay size than the checkpoint's is refused too (after a clean save).
    resume::save(dir.path(), &learner, &replay, &progress(2, 200)).unwrap();
    let err = format!("{:#}", resume::load(dir.path(), 3, 1, 300).err().unwrap());
    assert!(err.contains("capacity 200"), "{err}");
}

#[test]
fn a_resume_under_other_settings_is_refused_naming_each_difference() {
    let saved = RunConfig::default();
    let mut now = saved.clone();
    now.service.total_env_steps *= 2;
    now.service.resume = true;
    resume::check_same_settings(&saved, &now).unwrap();
    now.learner.gamma = 0.9;
    now.service.eval_every = 7;
    let err = resume::check_same_settings(&saved, &now).unwrap_err().to_string();
    assert!(err.contains("learner.gamma: checkpoint 0.99"), "{err}");
    assert!(!err.contains("total_env_steps"), "{err}");
    assert!(err.contains("service.eval_every: checkpoint 5000, now 7"), "{err}");
}

#[test]
fn bad_checkpoints_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    assert!(Learner::load_checkpoint(dir.path()).is_err());
    let learner = Learner::new(&small_config(Variant::Cemd1, 0), 3, 1).unwrap();
    learner.save_checkpoint(dir.path()).unwrap();
    std::fs::write(dir.path().join("networks.safetensors"), b"not safetensors").unwrap();
    assert!(Learner::load_checkpoint(dir.path()).is_err());
    std::fs::write(dir.path().join("state.json"), b"{}").unwrap();
    assert!(Learner::load_checkpoint(dir.path()).is_err());
}

#[test]
fn config_from_toml_and_validation() {
    let cfg = LearnerConfig::from_toml("variant = \"cemd2\"\nbatch_size = 64\nseed = 5\n").unwrap();
    assert_eq!(cfg.variant, Variant::Cemd2);
    assert_eq!(cfg.loss_weights().lambda_ub, 0.3);
    assert_eq!(cfg.gamma, 0.99);
    assert!(LearnerConfig::from_toml("gamma = 1.5").is_err());
    assert!(LearnerConfig::from_toml("no_such_key = 1").is_err());
    let custom =
        LearnerConfig { variant: Variant::Custom, lambda_lb: 0.5, n_step: 0, ..LearnerConfig::default() };
    assert!(Learner::new(&custom, 3, 1).is_err());
}

#[test]
fn bc_error_is_reported_with_demos() {
    let replay = random_replay(500, 3, 1, 0).unwrap();
    let mut learner = Learner::new(&small_config(Variant::Cemd3, 0), 3, 1).unwrap();
    assert!(learner.set_expert_demos(&[0.0; 5], &[0.0; 2]).is_err());
    let obs = [0.1, 0.2, 0.3, -0.5, 0.0, 1.0];
    let actions = [0.9, -0.9];
    learner.set_expert_demos(&obs, &actions).unwrap();
    learner.update(&replay).unwrap();
    let m = learner.metrics().unwrap();
    let expected: f32 =
        [(learner.act(&obs[..3]).unwrap()[0] - 0.9), (learner.act(&obs[3..]).unwrap()[0] + 0.9)]
            .iter()
            .map(|e| e * e)
            .sum::<f32>()
            / 2.0;
    assert!((m.bc_error.unwrap() - expected).abs() < 1e-6);
    assert_eq!(m.window_updates, 1);
    assert_eq!(m.window_actor_updates, 0);
    assert!(m.lb_gap.is_some() && m.loss_ub.is_none());
}

/// A 1-D point mass: obs `[x]`, action a in [-1, 1] moves it by `0.2 a`; reward `-|x' - 0.5|`; the
/// episode ends (terminal) within 0.05 of the target, or is truncated after 25 steps.
struct PointMass {
    x: f32,
    t: u32,
}

const TARGET: f32 = 0.5;
const HORIZON: u32 = 25;

impl PointMass {
    fn reset(rng: &mut ChaCha8Rng) -> Self {
        Self { x: rng.random_range(-1.0..1.0), t: 0 }
    }

    /// (next obs, reward, terminal, truncated)
    fn step(&mut self, a: f32) -> (f32, f32, bool, bool) {
        self.x = (self.x + 0.2 * a.clamp(-1.0, 1.0)).clamp(-2.0, 2.0);
        self.t += 1;
        let dist = (self.x - TARGET).abs();
        let terminal = dist < 0.05;
        (self.x, -dist, terminal, !terminal && self.t >= HORIZON)
    }
}

/// Trains for a few thousand steps and returns the mean evaluation return over fixed starts.
fn train_point_mass(cfg: &LearnerConfig) -> (f32, f32) {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xabc);
    let mut learner = Learner::new(cfg, 1, 1).unwrap();
    let mut replay = ReplayBuffer::new(cfg.replay_capacity, 1, 1);
    let (mut env, mut episode, mut step) = (PointMass::reset(&mut rng), 0u64, 0u32);
    for t in 0..3000 {
        let obs = [env.x];
        let action = if t < 300 {
            rng.random_range(-1.0..1.0)
        } else {
            let noise: f32 = rng.random_range(-0.3..0.3);
            (learner.act(&obs).unwrap()[0] + noise).clamp(-1.0, 1.0)
        };
        let (next, reward, terminal, truncated) = env.step(action);
        replay
            .push(Transition {
                actor: 0,
                episode,
                step,
                obs: &obs,
                action: &[action],
                next_obs: &[next],
                r_g: reward,
                r_ub: reward,
                env_reward: reward,
                terminal,
            })
            .unwrap();
        step += 1;
        if terminal || truncated {
            env = PointMass::reset(&mut rng);
            episode += 1;
            step = 0;
        }
        if t >= 300 {
            learner.update(&replay).unwrap();
        }
    }
    let evaluate = |policy: &dyn Fn(f32) -> f32| {
        let starts: Vec<f32> = (0..10).map(|i| -1.0 + 0.2 * i as f32).collect();
        let mut total = 0.0;
        for &x in &starts {
            let mut env = PointMass { x, t: 0 };
            loop {
                let (_, r, terminal, truncated) = env.step(policy(env.x));
                total += r;
                if terminal || truncated {
                    break;
                }
            }
        }
        total / starts.len() as f32
    };
    let trained = evaluate(&|x| learner.act(&[x]).unwrap()[0]);
    let idle = evaluate(&|_| 0.0);
    (trained, idle)
}

#[test]
fn learns_a_point_mass_across_three_seeds() {
    for source in [RewardSource::Env, RewardSource::Emd] {
        for seed in 0..3 {
            let cfg = LearnerConfig {
                reward_source: source,
                batch_size: 64,
                actor_hidden: vec![64, 64],
                critic_hidden: vec![64, 64],
                replay_capacity: 5000,
                ..small_config(Variant::Cemd4, seed)
            };
            let (trained, idle) = train_point_mass(&cfg);
            eprintln!("point mass, {source:?} seed {seed}: return {trained:.2} (idle policy {idle:.2})");
            // Standing still scores -17; driving straight to the target about -1.4.
            assert!(trained > -3.0, "{source:?} seed {seed}: return {trained} (idle policy {idle})");
        }
    }
}

#[test]
fn run_settings_apply_file_then_shorthands_then_set() {
    use clap::Parser;
    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        run: cemd_learner::service::RunArgs,
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("learner.toml");
    std::fs::write(&path, "[learner]\nvariant = \"cemd3\"\nseed = 4\nbatch_size = 64\n").unwrap();
    let parse = |extra: &[&str]| {
        let mut argv = vec!["t", "--config", path.to_str().unwrap()];
        argv.extend_from_slice(extra);
        Cli::try_parse_from(argv).unwrap().run.resolve()
    };
    let cfg = parse(&[
        "--seed",
        "9",
        "--resume",
        "--set",
        "learner.variant=custom",
        "--set",
        "learner.lambda_ub=0.5",
        "--set",
        "service.resume=false",
        "--set",
        "service.rate.updates_per_insert=0.25",
    ])
    .unwrap();
    // The file's batch size stays; the shorthand's seed and the --set values win; false wins over
    // the shorthand's true (later wins).
    assert_eq!((cfg.learner.seed, cfg.learner.batch_size), (9, 64));
    assert_eq!(cfg.learner.variant, Variant::Custom);
    let w = cfg.learner.loss_weights();
    assert_eq!((w.lambda_ub, w.lambda_lb), (0.5, LearnerConfig::default().lambda_lb));
    assert!(!cfg.service.resume);
    assert_eq!(cfg.service.rate.updates_per_insert, 0.25);
    // Values the config's own checks refuse, and keys it does not have, named.
    let bad = parse(&["--set", "learner.gamma=2.0"]).unwrap();
    assert!(bad.learner.validate().is_err());
    let err = parse(&["--set", "learner.gama=0.9"]).unwrap_err().to_string();
    assert!(err.contains("gama"), "{err}");
}

#[test]
fn on_a_one_sided_mjcf_robot_the_policy_spans_each_motors_own_range() {
    let task = concat!("mjcf:", env!("CARGO_MANIFEST_DIR"), "/../actor/tests/data/one_sided_ctrlrange.xml");
    let mut env = cemd_actor::envs::make(task).unwrap();
    let spec = env.spec().clone();
    // What the learner service does with the task: its box, per dimension.
    let config = RunConfig::default().for_task(&spec);
    let cfg =
        LearnerConfig { action_bounds: config.learner.action_bounds, ..small_config(Variant::Cemd4, 1) };
    let learner = Learner::new(&cfg, spec.obs_dim, spec.act_dim).unwrap();
    let (net, _) =
        cemd_proto::policy::PolicyNet::from_safetensors(&learner.export_policy(1).unwrap()).unwrap();
    let box_ = net.spec().action_box().unwrap();
    assert_eq!(
        (box_.low(), box_.high()),
        (&[0.0, -3.0][..], &[2.0, 1.0][..]),
        "the box the actors' actions span"
    );
    // An untrained actor acts near the middle of each range (tanh near 0), not near 0.
    let record = cemd_actor::evaluate::run_episode(env.as_mut(), Some(&net), 0.0, 3).unwrap();
    let steps = record.steps() as f32;
    for (d, center) in [(0, 1.0f32), (1, -1.0)] {
        let mean = record.actions.iter().skip(d).step_by(2).sum::<f32>() / steps;
        assert!((mean - center).abs() < 0.5, "motor {d}: mean action {mean}, the range's middle {center}");
    }
}
