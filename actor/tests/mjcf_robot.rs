//! Bring-your-own-robot: loading the shipped example MJCF, its observation, reward settings and
//! determinism, and refusing models it cannot use with a reason.

use cemd_actor::env::EnvError;
use cemd_actor::envs::make;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const EXAMPLE: &str = concat!("mjcf:", env!("CARGO_MANIFEST_DIR"), "/assets/examples/crawler.xml");

fn data(file: &str) -> String {
    format!("mjcf:{}/tests/data/{file}", env!("CARGO_MANIFEST_DIR"))
}

fn refusal(name: &str) -> String {
    match make(name) {
        Err(EnvError::Mjcf { reason, .. }) => reason,
        Err(other) => panic!("{name}: wrong error {other}"),
        Ok(_) => panic!("{name}: loaded a model that should be refused"),
    }
}

#[test]
fn the_example_loads_with_generic_sizes() {
    let mut env = make(EXAMPLE).expect("the shipped example loads");
    let spec = env.spec().clone();
    // 11 root values + 8 hinges x (position, speed); one action per <motor>.
    assert_eq!((spec.obs_dim, spec.act_dim), (27, 8));
    assert_eq!(spec.action_low, vec![-1.0; 8]);
    assert_eq!(spec.action_high, vec![1.0; 8]);
    assert_eq!(spec.horizon, 1000);
    let obs = env.reset(0);
    assert_eq!(obs.len(), 27);
    assert!((obs[0] - 0.35).abs() < 1e-5, "root height {}", obs[0]);
    assert!((obs[1] - 1.0).abs() < 1e-5, "upright orientation w = {}", obs[1]);
    // Reset noise is within +-0.1 rad and not all zero.
    assert!(obs[11..19].iter().all(|q| q.abs() <= 0.1 + 1e-5));
    assert!(obs[11..19].iter().any(|q| q.abs() > 1e-3));
}

#[test]
fn random_actions_keep_the_example_finite_and_near_its_joint_limits() {
    let mut env = make(EXAMPLE).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    env.reset(1);
    let (hip, knee) = (40f32.to_radians(), (-15f32.to_radians(), 30f32.to_radians()));
    let mut overshoot = 0.0f32;
    let mut episodes = 0;
    for _ in 0..3000 {
        let action: Vec<f32> = (0..8).map(|_| rng.random_range(-1.0..=1.0)).collect();
        let result = env.step(&action).unwrap();
        assert!(result.observation.iter().all(|v| v.is_finite()));
        assert!(result.reward.is_finite() && env.progress().is_finite());
        // Orientation stays a unit quaternion.
        let q = &result.observation[1..5];
        assert!((q.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-3);
        let joints = &result.observation[11..19];
        for leg in 0..4 {
            let (h, k) = (joints[2 * leg], joints[2 * leg + 1]);
            overshoot = overshoot.max(h.abs() - hip).max(knee.0 - k).max(k - knee.1);
        }
        if result.terminated || result.truncated {
            episodes += 1;
            env.reset(rng.random());
        }
    }
    assert!(episodes >= 2, "the horizon of 1000 must truncate 3000 steps at least twice");
    // rapier solves limits iteratively: with the env's 8 solver iterations a loaded knee passes
    // its stop by a few hundredths of a radian (by 0.2 rad at rapier's default of 4).
    assert!(overshoot < 0.1, "a joint passed its limit by {overshoot} rad");
}

#[test]
fn a_motor_turns_its_joint_the_way_it_pushes() {
    for sign in [1.0f32, -1.0] {
        let mut env = make(&format!("{EXAMPLE}?noise=0")).unwrap();
        env.reset(0);
        let mut action = vec![0.0; 8];
        action[0] = sign; // fl_hip
        let mut q = 0.0;
        for _ in 0..20 {
            q = env.step(&action).unwrap().observation[11];
        }
        assert!(q * sign > 0.1, "pushing {sign} moved fl_hip to {q}");
    }
}

#[test]
fn the_reward_terms_follow_the_settings() {
    let mut env = make(&format!("{EXAMPLE}?forward=0&alive=0&ctrl=2")).unwrap();
    env.reset(3);
    let result = env.step(&[0.5, -0.5, 0.5, -0.5, 0.0, 0.0, 0.0, 0.0]).unwrap();
    // Only the control cost is left: 2 * mean(a^2) = 2 * (4 * 0.25) / 8.
    assert!((result.reward + 0.25).abs() < 1e-6, "reward {}", result.reward);

    let mut env = make(&format!("{EXAMPLE}?forward=0&ctrl=0&alive=1.5&horizon=5")).unwrap();
    env.reset(3);
    for step in 1..=5 {
        let result = env.step(&[0.0; 8]).unwrap();
        assert_eq!(result.reward, 1.5);
        assert_eq!(result.truncated, step == 5);
    }
    assert!(matches!(env.step(&[0.0; 8]), Err(EnvError::NeedsReset)));
}

#[test]
fn falling_below_the_fraction_of_the_start_height_terminates() {
    // The crawler settles from 0.35 m to about 0.29 m: below 95 % of its start height.
    let mut env = make(&format!("{EXAMPLE}?fall=0.95")).unwrap();
    env.reset(0);
    let ended = (0..100).any(|_| env.step(&[0.0; 8]).unwrap().terminated);
    assert!(ended, "settling should count as a fall at fall=0.95");
    let mut env = make(&format!("{EXAMPLE}?fall=0")).unwrap();
    env.reset(0);
    assert!((0..100).all(|_| !env.step(&[0.0; 8]).unwrap().terminated));
}

#[test]
fn the_same_seed_gives_the_same_bits_and_nan_is_an_error() {
    let run = |seed: u64| -> Vec<u32> {
        let mut env = make(EXAMPLE).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let mut bits: Vec<u32> = env.reset(seed).iter().map(|v| v.to_bits()).collect();
        for _ in 0..200 {
            let action: Vec<f32> = (0..8).map(|_| rng.random_range(-1.0..=1.0)).collect();
            let result = env.step(&action).unwrap();
            bits.extend(result.observation.iter().chain([&result.reward]).map(|v| v.to_bits()));
            if result.terminated || result.truncated {
                break;
            }
        }
        bits
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));

    let mut env = make(EXAMPLE).unwrap();
    env.reset(0);
    let mut action = vec![0.0; 8];
    action[3] = f32::NAN;
    assert!(matches!(env.step(&action), Err(EnvError::NonFiniteAction { index: 3, .. })));
}

#[test]
fn models_it_cannot_use_are_refused_with_the_reason() {
    assert!(refusal(&data("broken_unclosed.xml")).contains("XML parse error"));
    assert!(refusal(&data("global_coordinates.xml")).contains("global"));
    assert!(refusal(&data("no_actuators.xml")).contains("no <motor> actuators"));
    assert!(refusal(&data("position_actuator.xml")).contains("only <motor> actuators"));
    assert!(refusal(&data("does_not_exist.xml")).contains("no such file"));
    assert!(refusal(&format!("{EXAMPLE}?gravity=1")).contains("unknown setting `gravity`"));
    assert!(refusal(&format!("{EXAMPLE}?iterations=0")).contains("positive integer"));
    assert!(refusal("mjcf:").contains("no path"));
}

/// A policy whose output spans `box_` per dimension, with weights large enough to saturate `tanh`
/// at either end (a fixed arithmetic pattern).
fn saturating_policy(
    obs_dim: usize,
    box_: &cemd_proto::action_bounds::ActionBox,
) -> cemd_proto::policy::PolicyNet {
    let spec = cemd_proto::policy::PolicySpec::with_box(obs_dim, vec![16], box_);
    let layers = spec
        .layer_dims()
        .iter()
        .enumerate()
        .map(|(l, &(i, o))| {
            let w = (0..i * o).map(|k| (((k * 7 + l * 3) % 11) as f32 / 11.0 - 0.45) * 8.0).collect();
            (w, vec![0.0; o])
        })
        .collect();
    cemd_proto::policy::PolicyNet::from_layers(spec, layers).unwrap()
}

#[test]
fn a_one_sided_robots_actions_span_each_motors_own_range() {
    use cemd_actor::evaluate::run_episode;
    let name = data("one_sided_ctrlrange.xml");
    let mut env = make(&name).unwrap();
    let spec = env.spec().clone();
    assert_eq!((spec.action_low.clone(), spec.action_high.clone()), (vec![0.0, -3.0], vec![2.0, 1.0]));
    let box_ =
        cemd_proto::action_bounds::ActionBox::new(spec.action_low.clone(), spec.action_high.clone()).unwrap();
    let policy = saturating_policy(spec.obs_dim, &box_);
    let range_of = |env: &mut dyn cemd_actor::env::Env, policy, noise| {
        let (mut lowest, mut highest) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for seed in 0..3 {
            let record = run_episode(env, policy, noise, seed).unwrap();
            for a in record.actions.chunks_exact(2) {
                for d in 0..2 {
                    lowest[d] = lowest[d].min(a[d]);
                    highest[d] = highest[d].max(a[d]);
                }
            }
        }
        (lowest, highest)
    };
    // The policy deterministic and with exploration noise (times each motor's half range), and
    // uniform random warm-up actions.
    for (policy, noise) in [(Some(&policy), 0.0), (Some(&policy), 0.3), (None, 0.0)] {
        let (lowest, highest) = range_of(env.as_mut(), policy, noise);
        for d in 0..2 {
            let (low, high) = (spec.action_low[d], spec.action_high[d]);
            let what = format!(
                "motor {d}, policy {}, noise {noise}: [{}, {}]",
                policy.is_some(),
                lowest[d],
                highest[d]
            );
            assert!(lowest[d] >= low && highest[d] <= high, "{what} outside [{low}, {high}]");
            // Both ends of each range are used, not only its overlap with a box symmetric about 0.
            let quarter = 0.25 * (high - low);
            assert!(lowest[d] < low + quarter && highest[d] > high - quarter, "{what}");
        }
    }
}
