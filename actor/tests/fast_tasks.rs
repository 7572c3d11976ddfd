//! Behaviour of the fast cart-pole tasks: sizes, bounds, termination, control, determinism.

use cemd_actor::env::{Env, EnvError};
use cemd_actor::envs::cartpole::{CartPole, SwingUpReward, BALANCE_MAX_ANGLE, SWINGUP_HORIZON};
use cemd_actor::envs::{self, make};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TASKS: [&str; 2] = ["inverted-pendulum", "pendulum-swingup"];

fn angle(observation: &[f32]) -> f32 {
    observation[3].atan2(observation[2])
}

/// Runs `steps` uniform random actions (resetting at episode ends), calling `check` on each
/// observation; returns the number of episodes.
fn random_rollout(env: &mut dyn Env, steps: usize, seed: u64, mut check: impl FnMut(&[f32])) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut episodes = 1;
    check(&env.reset(seed));
    for _ in 0..steps {
        let action = [rng.random_range(-1.0..=1.0)];
        let result = env.step(&action).expect("a valid action steps");
        check(&result.observation);
        assert!(result.reward.is_finite());
        if result.terminated || result.truncated {
            episodes += 1;
            check(&env.reset(rng.random()));
        }
    }
    episodes
}

#[test]
fn registry_lists_both_tasks_with_their_sizes() {
    let all = envs::registry();
    for name in TASKS {
        let info = all.iter().find(|i| i.name == name).expect("registered");
        assert_eq!((info.obs_dim, info.act_dim), (5, 1));
        let mut env = make(name).expect("makes");
        let spec = env.spec().clone();
        assert_eq!((spec.obs_dim, spec.act_dim), (5, 1));
        assert_eq!((spec.action_low.clone(), spec.action_high.clone()), (vec![-1.0], vec![1.0]));
        assert!((spec.control_dt - 0.0165).abs() < 1e-7);
        assert_eq!(env.reset(0).len(), 5);
    }
    assert_eq!(make("inverted-pendulum").unwrap().spec().horizon, 1000);
    assert_eq!(make("pendulum-swingup").unwrap().spec().horizon, SWINGUP_HORIZON);
    assert!(matches!(make("no-such-task"), Err(EnvError::UnknownEnv(_))));
}

#[test]
fn observations_stay_finite_and_the_cart_stays_on_its_rail_over_10k_random_steps() {
    for name in TASKS {
        let mut env = make(name).unwrap();
        let mut max_x = 0.0f32;
        let episodes = random_rollout(env.as_mut(), 10_000, 7, |obs| {
            assert!(obs.iter().all(|v| v.is_finite()), "{name}: {obs:?}");
            let norm = obs[2] * obs[2] + obs[3] * obs[3];
            assert!((norm - 1.0).abs() < 1e-4, "{name}: cos^2 + sin^2 = {norm}");
            max_x = max_x.max(obs[0].abs());
        });
        // The slider's range is +-1 m; the constraint may overshoot a hair under a 100 N push.
        assert!(max_x <= 1.02, "{name}: cart reached |x| = {max_x}");
        assert!(episodes >= 2, "{name}: {episodes} episodes");
    }
    // Random pushes drive the swing-up cart (10k steps, no termination) to the end of the rail.
    let mut env = make("pendulum-swingup").unwrap();
    let mut max_x = 0.0f32;
    random_rollout(env.as_mut(), 10_000, 8, |obs| max_x = max_x.max(obs[0].abs()));
    assert!(max_x > 0.9, "the rail limit was never reached ({max_x}), so the test shows nothing");
}

#[test]
fn inverted_pendulum_terminates_exactly_when_the_pole_passes_0_2_rad() {
    let mut env = make("inverted-pendulum").unwrap();
    let observation = env.reset(3);
    assert!(angle(&observation).abs() <= 0.1 + 1e-6, "starts near upright");
    let mut steps = 0;
    loop {
        let result = env.step(&[0.0]).unwrap();
        steps += 1;
        assert_eq!(result.reward, 1.0);
        let th = angle(&result.observation);
        if result.terminated {
            assert!(th.abs() > BALANCE_MAX_ANGLE, "terminated at th = {th}");
            assert!(!result.truncated);
            break;
        }
        assert!(th.abs() <= BALANCE_MAX_ANGLE, "not terminated at th = {th}");
        assert!(steps < 1000, "zero action should lose the pole");
    }
    // Falling 0.1 -> 0.2 rad under gravity takes a fraction of a second, not the whole horizon.
    assert!(steps < 200, "lost after {steps} steps");
    assert!(matches!(env.step(&[0.0]), Err(EnvError::NeedsReset)));
}

/// A hand-tuned PD controller on the pole angle plus a weak pull of the cart to the centre.
fn balance_action(observation: &[f32]) -> f32 {
    let (x, vx, th, th_dot) = (observation[0], observation[1], angle(observation), observation[4]);
    (3.0 * th + 0.3 * th_dot + 0.05 * x + 0.1 * vx).clamp(-1.0, 1.0)
}

#[test]
fn a_pd_controller_balances_the_pole_for_the_whole_horizon() {
    for seed in 0..5 {
        let mut env = make("inverted-pendulum").unwrap();
        let mut observation = env.reset(seed);
        let mut ret = 0.0;
        for step in 1..=1000 {
            let result = env.step(&[balance_action(&observation)]).unwrap();
            ret += result.reward;
            observation = result.observation;
            assert!(!result.terminated, "seed {seed}: pole lost at step {step}");
            assert_eq!(result.truncated, step == 1000, "truncated only at the horizon");
        }
        assert_eq!(ret, 1000.0);
        assert!(observation[0].abs() < 0.5, "seed {seed}: cart drifted to {}", observation[0]);
    }
}

#[test]
fn a_nan_action_is_an_error_that_leaves_the_state_untouched() {
    for name in TASKS {
        let mut a = make(name).unwrap();
        let mut b = make(name).unwrap();
        a.reset(11);
        b.reset(11);
        a.step(&[0.3]).unwrap();
        b.step(&[0.3]).unwrap();
        assert!(matches!(a.step(&[f32::NAN]), Err(EnvError::NonFiniteAction { index: 0, .. })));
        assert!(matches!(a.step(&[f32::INFINITY]), Err(EnvError::NonFiniteAction { .. })));
        assert!(matches!(a.step(&[0.1, 0.2]), Err(EnvError::ActionSize { expected: 1, got: 2, .. })));
        // The failed calls changed nothing: both copies step on identically.
        assert_eq!(a.step(&[-0.5]).unwrap(), b.step(&[-0.5]).unwrap());
    }
}

#[test]
fn step_before_reset_needs_a_reset() {
    for name in TASKS {
        let mut env = make(name).unwrap();
        assert!(matches!(env.step(&[0.0]), Err(EnvError::NeedsReset)));
    }
}

#[test]
fn actions_outside_the_bounds_are_clipped() {
    for name in TASKS {
        let mut clipped = make(name).unwrap();
        let mut at_bound = make(name).unwrap();
        clipped.reset(5);
        at_bound.reset(5);
        for i in 0..20 {
            let (big, bound) = if i % 2 == 0 { (7.5, 1.0) } else { (-100.0, -1.0) };
            let (r1, r2) = (clipped.step(&[big]).unwrap(), at_bound.step(&[bound]).unwrap());
            assert_eq!(r1, r2, "{name}: step {i}");
            if r1.terminated {
                break;
            }
        }
    }
}

fn trajectory(name: &str, seed: u64, steps: usize) -> Vec<u32> {
    let mut env = make(name).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xabcd);
    let mut bits: Vec<u32> = env.reset(seed).iter().map(|v| v.to_bits()).collect();
    for _ in 0..steps {
        let result = env.step(&[rng.random_range(-1.0..=1.0)]).unwrap();
        bits.extend(result.observation.iter().map(|v| v.to_bits()));
        bits.push(result.reward.to_bits());
        if result.terminated || result.truncated {
            bits.extend(env.reset(rng.random()).iter().map(|v| v.to_bits()));
        }
    }
    bits
}

#[test]
fn the_same_seed_gives_a_bit_identical_trajectory() {
    for name in TASKS {
        assert_eq!(trajectory(name, 42, 600), trajectory(name, 42, 600), "{name}");
        assert_ne!(trajectory(name, 42, 600), trajectory(name, 43, 600), "{name}: seeds must matter");
    }
}

#[test]
fn a_reset_in_the_middle_of_an_episode_starts_afresh() {
    let mut used = make("pendulum-swingup").unwrap();
    used.reset(1);
    for _ in 0..100 {
        used.step(&[1.0]).unwrap();
    }
    let mut fresh = make("pendulum-swingup").unwrap();
    assert_eq!(used.reset(9), fresh.reset(9));
    assert_eq!(used.step(&[0.2]).unwrap(), fresh.step(&[0.2]).unwrap());
}

#[test]
fn swing_up_starts_hanging_never_terminates_and_truncates_at_its_horizon() {
    let mut env = make("pendulum-swingup").unwrap();
    let observation = env.reset(2);
    assert!(observation[2] < -0.99, "starts hanging down: cos th = {}", observation[2]);
    for step in 1..=SWINGUP_HORIZON {
        let result = env.step(&[if step % 40 < 20 { 1.0 } else { -1.0 }]).unwrap();
        assert!(!result.terminated);
        assert!((0.0..=1.0).contains(&result.reward), "reward {}", result.reward);
        assert_eq!(result.truncated, step == SWINGUP_HORIZON);
    }
}

#[test]
fn swing_up_reward_is_zero_hanging_and_one_upright_at_rest() {
    let shape = SwingUpReward::default();
    assert!(shape.reward(0.0, std::f32::consts::PI, 0.0, 0.0) < 1e-6);
    assert!((shape.reward(0.0, 0.0, 0.0, 0.0) - 1.0).abs() < 1e-6);
    // Each cost lowers it.
    assert!(shape.reward(0.5, 0.0, 0.0, 0.0) < 1.0);
    assert!(shape.reward(0.0, 0.0, 0.0, 1.0) < 1.0);
    assert!(shape.reward(0.0, 0.0, 8.0, 0.0) < 0.75);
}

#[test]
fn energy_pumping_swings_the_pole_up_within_the_horizon() {
    // Push the cart against the pole's swing (a = sign(th_dot cos th)); the rail and the 100 N
    // actuator must allow the pole to get upright within one episode, or the task is unlearnable.
    let mut env = CartPole::swing_up(SwingUpReward::default());
    let mut observation = env.reset(4);
    let mut best_cos = -1.0f32;
    let mut first_upright = None;
    for step in 0..SWINGUP_HORIZON {
        let (x, cos, th_dot) = (observation[0], observation[2], observation[4]);
        let pump = if th_dot * cos >= 0.0 { -1.0 } else { 1.0 };
        let action = (pump - 0.5 * x).clamp(-1.0, 1.0);
        let result = env.step(&[action]).unwrap();
        observation = result.observation;
        best_cos = best_cos.max(observation[2]);
        if observation[2] > 0.95 && first_upright.is_none() {
            first_upright = Some(step);
        }
    }
    assert!(best_cos > 0.95, "the pole never got upright (best cos th = {best_cos})");
    // About 70 steps here, which leaves most of the 250-step episode for balancing.
    assert!(first_upright.is_some_and(|s| s < 150), "upright only at step {first_upright:?}");
}
