//! Behaviour of the PyBullet-style locomotion suite: sizes, finiteness, joint limits,
//! termination rules, progress reward and determinism, for every registered robot.

use cemd_actor::env::{Env, EnvError};
use cemd_actor::envs::locomotion::{self, walker_base::WalkerEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::EulerRot;

/// (name, obs size, action size) as PyBullet has them.
const SUITE: [(&str, usize, usize); 5] =
    [("hopper", 15, 3), ("walker2d", 22, 6), ("halfcheetah", 26, 6), ("ant", 28, 8), ("humanoid", 44, 17)];

/// Random steps per robot for the long-rollout tests: 10k, but 4k for the Humanoid, about four
/// times slower per step, to keep the workspace's test time modest.
fn random_steps(name: &str) -> usize {
    if name == "humanoid" {
        4_000
    } else {
        10_000
    }
}

fn env(name: &str) -> WalkerEnv {
    WalkerEnv::new(locomotion::robot(name).unwrap_or_else(|| panic!("{name} is not registered")))
}

fn random_action(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0..=1.0)).collect()
}

/// Torso height and pitch as the simulation has them now.
fn torso_z_pitch(env: &WalkerEnv) -> (f32, f32) {
    let torso = env.articulation().expect("reset first").part(0);
    let (_, pitch, _) = torso.rotation().to_euler(EulerRot::ZYX);
    (torso.translation().z, pitch)
}

/// Runs `steps` uniform-random steps (resetting on episode end), calling `check` after each.
fn random_rollout(
    env: &mut WalkerEnv,
    seed: u64,
    steps: usize,
    mut check: impl FnMut(&WalkerEnv, &[f32], bool),
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut episode = 0;
    env.reset(seed);
    for _ in 0..steps {
        let action = random_action(&mut rng, env.spec().act_dim);
        let result = env.step(&action).expect("valid action");
        check(env, &result.observation, result.terminated);
        if result.terminated || result.truncated {
            episode += 1;
            env.reset(seed * 1000 + episode);
        }
    }
}

#[test]
fn registry_lists_every_robot_with_pybullet_sizes() {
    let registry = locomotion::registry();
    for (name, obs, act) in SUITE {
        let info = registry.iter().find(|i| i.name == name).unwrap_or_else(|| panic!("{name} missing"));
        assert_eq!((info.obs_dim, info.act_dim), (obs, act), "{name}");
        let mut env = locomotion::make(name).expect("make");
        assert_eq!(env.spec().obs_dim, obs);
        assert_eq!(env.spec().act_dim, act);
        assert_eq!(env.reset(0).len(), obs, "{name} reset observation");
        let step = env.step(&vec![0.0; act]).expect("step");
        assert_eq!(step.observation.len(), obs, "{name} step observation");
        assert!(!env.primitives().is_empty());
    }
    assert!(locomotion::make("no-such-robot").is_none());
}

#[test]
fn observations_stay_finite_and_clipped_over_random_steps() {
    for (name, ..) in SUITE {
        let mut env = env(name);
        random_rollout(&mut env, 1, random_steps(name), |_, obs, _| {
            assert!(obs.iter().all(|v| v.is_finite() && v.abs() <= 5.0), "{name}: {obs:?}");
        });
        assert!(env.articulation().is_some_and(|a| a.is_finite()), "{name} diverged");
    }
}

#[test]
fn joints_stay_within_their_limits() {
    // Impulse-joint limits are stiff but not rigid under full random torques and falls: a
    // transient overshoot is allowed (0.1 rad; 0.35 for the Humanoid's chained abdomen and hip
    // hinges, measured up to 0.3), but almost every sample must sit within 0.02 rad of the range
    // (99%; 97% for the Humanoid, measured 98.7%).
    for (name, ..) in SUITE {
        let (slack, max_share) = if name == "humanoid" { (0.35, 0.03) } else { (0.1, 0.01) };
        let mut env = env(name);
        let hinges: Vec<_> = env.robot().hinges().copied().collect();
        let (mut worst, mut samples, mut outside) = (0.0_f32, 0usize, 0usize);
        random_rollout(&mut env, 2, random_steps(name) / 2, |env, _, _| {
            let body = env.articulation().expect("episode");
            for (j, hinge) in hinges.iter().enumerate() {
                let (angle, _) = body.joint_state(j);
                let beyond = (hinge.range[0] - angle).max(angle - hinge.range[1]);
                worst = worst.max(beyond);
                samples += 1;
                outside += (beyond > 0.02) as usize;
            }
        });
        let share = outside as f32 / samples as f32;
        eprintln!("{name}: worst joint overshoot {worst} rad, {share} of samples beyond 0.02 rad");
        assert!(worst < slack, "{name}: a joint went {worst} rad beyond its limit");
        assert!(share < max_share, "{name}: {share} of joint samples beyond their limits");
    }
}

#[test]
fn reset_starts_joints_near_rest_with_zero_speed() {
    for (name, ..) in SUITE {
        let mut env = env(name);
        let obs = env.reset(7);
        let hinges: Vec<_> = env.robot().hinges().copied().collect();
        for (j, hinge) in hinges.iter().enumerate() {
            let (angle, speed) = env.articulation().expect("episode").joint_state(j);
            assert!((angle - hinge.rest_angle(0.1)).abs() <= 0.1 + 1e-4, "{name} joint {j}: {angle}");
            assert!(speed.abs() < 1e-5, "{name} joint {j} speed {speed}");
            assert!((obs[8 + 2 * j] - hinge.scaled_position(angle)).abs() < 1e-5);
        }
        assert_eq!(obs[0], 0.0, "z - z0 is 0 at reset");
        assert!((obs[1] - 0.0).abs() < 1e-3 && (obs[2] - 1.0).abs() < 1e-3, "{name} faces the target");
    }
}

#[test]
fn same_seed_gives_a_bit_identical_trajectory() {
    for (name, ..) in SUITE {
        let run = |seed: u64| {
            let mut env = env(name);
            let mut trace = Vec::new();
            random_rollout(&mut env, seed, 300, |env, obs, terminated| {
                trace.extend(obs.iter().map(|v| v.to_bits()));
                trace.push(env.last_reward_terms().total().to_bits());
                trace.push(terminated as u32);
            });
            trace
        };
        assert_eq!(run(3), run(3), "{name} is not deterministic");
        assert_ne!(run(3), run(4), "{name}: different seeds gave the same trajectory");
    }
}

#[test]
fn hopper_and_walker_end_exactly_when_low_or_pitched() {
    for name in ["hopper", "walker2d"] {
        let mut env = env(name);
        let mut endings = 0;
        random_rollout(&mut env, 5, 3000, |env, _, terminated| {
            let (z, pitch) = torso_z_pitch(env);
            let healthy = z > 0.8 && pitch.abs() < 1.0;
            assert_eq!(terminated, !healthy, "{name}: z {z} pitch {pitch}");
            assert_eq!(env.last_reward_terms().alive, if healthy { 1.0 } else { -1.0 });
            endings += terminated as usize;
        });
        assert!(endings > 10, "{name}: random actions should topple it ({endings} endings)");
    }
}

#[test]
fn humanoid_earns_two_while_up_and_ends_below_078() {
    let mut env = env("humanoid");
    let mut endings = 0;
    random_rollout(&mut env, 10, 1000, |env, _, terminated| {
        let (z, _) = torso_z_pitch(env);
        assert_eq!(terminated, z <= 0.78, "humanoid z {z}");
        assert_eq!(env.last_reward_terms().alive, if z > 0.78 { 2.0 } else { -1.0 });
        endings += terminated as usize;
    });
    assert!(endings > 5, "random actions should topple the humanoid ({endings} endings)");
}

#[test]
fn humanoid_electricity_cost_is_scaled_by_425() {
    let mut plain = env("humanoid");
    let mut robot = locomotion::robot("humanoid").expect("humanoid");
    robot.electricity_scale = 1.0;
    let mut unscaled = WalkerEnv::new(robot);
    plain.reset(4);
    unscaled.reset(4);
    let action = vec![0.5; 17];
    plain.step(&action).expect("step");
    unscaled.step(&action).expect("step");
    let (a, b) = (plain.last_reward_terms().electricity, unscaled.last_reward_terms().electricity);
    assert!(b < 0.0 && (a - 4.25 * b).abs() < 1e-4 * b.abs(), "{a} vs 4.25 x {b}");
}

#[test]
fn ant_ends_when_the_torso_drops_below_026() {
    let mut env = env("ant");
    env.reset(0);
    // Driving every joint to one end flexes the legs; keep going until it sinks or time runs out.
    let mut saw_alive = false;
    random_rollout(&mut env, 6, 2000, |env, _, terminated| {
        let (z, _) = torso_z_pitch(env);
        assert_eq!(terminated, z <= 0.26, "ant z {z}");
        saw_alive |= !terminated;
    });
    assert!(saw_alive);
    // A torso pressed into the floor ends the episode.
    env.reset(1);
    let body = env.articulation_mut().expect("episode");
    for i in 0..body.part_count() {
        body.part_mut(i).set_linvel(rapier3d::math::Vector::new(0.0, 0.0, -30.0), true);
    }
    let result = env.step(&[0.0; 8]).expect("step");
    let (z, _) = torso_z_pitch(&env);
    assert_eq!(result.terminated, z <= 0.26, "z {z}");
}

#[test]
fn halfcheetah_never_ends_early_and_pays_for_thigh_or_shin_contact() {
    let mut env = env("halfcheetah");
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut penalised = 0;
    for episode in 0..3 {
        env.reset(episode);
        for t in 1..=1000 {
            let result = env.step(&random_action(&mut rng, 6)).expect("step");
            assert!(!result.terminated, "halfcheetah terminated at step {t}");
            assert_eq!(result.truncated, t == 1000);
            // obs[7] is the pitch; obs[20..26] the contacts of ffoot, fshin, fthigh, bfoot, bshin, bthigh.
            let obs = &result.observation;
            let healthy = obs[7].abs() < 1.0 && [21, 22, 24, 25].iter().all(|&i| obs[i] == 0.0);
            let alive = env.last_reward_terms().alive;
            assert_eq!(alive, if healthy { 1.0 } else { -1.0 }, "step {t}: {obs:?}");
            penalised += (alive < 0.0) as usize;
        }
        assert!(matches!(env.step(&[0.0; 6]), Err(EnvError::NeedsReset)));
    }
    assert!(penalised > 0, "random actions never made a thigh or shin touch the floor");
}

#[test]
fn pushing_the_robot_forward_earns_progress() {
    for (name, _, act) in SUITE {
        for (speed, forward) in [(2.0, true), (-2.0, false)] {
            let mut env = env(name);
            env.reset(11);
            let body = env.articulation_mut().expect("episode");
            for i in 0..body.part_count() {
                body.part_mut(i).set_linvel(rapier3d::math::Vector::new(speed, 0.0, 0.0), true);
            }
            env.step(&vec![0.0; act]).expect("step");
            let progress = env.last_reward_terms().progress;
            assert_eq!(progress > 0.0, forward, "{name} pushed at {speed} m/s: progress reward {progress}");
            // About speed * dt of distance over dt: close to the push speed itself.
            assert!((progress - speed).abs() < 0.5 * speed.abs(), "{name}: {progress} vs {speed}");
            assert_eq!(env.progress() > 0.0, forward, "{name}: progress() {}", env.progress());
        }
    }
}

#[test]
fn planar_robots_stay_in_the_xz_plane() {
    for name in ["hopper", "walker2d", "halfcheetah"] {
        let mut env = env(name);
        let mut worst_y = 0.0_f32;
        random_rollout(&mut env, 9, 3000, |env, obs, _| {
            let body = env.articulation().expect("episode");
            for i in 0..body.part_count() {
                worst_y = worst_y.max(body.part(i).translation().y.abs());
            }
            // Past 90 degrees of pitch the z-y-x Euler angles read roll = +-pi (as in PyBullet).
            let roll = obs[6].abs();
            let planar_roll = roll < 1e-3 || (roll - std::f32::consts::PI).abs() < 1e-3;
            assert!(obs[4].abs() < 1e-3 && planar_roll, "{name}: vy {} roll {}", obs[4], obs[6]);
        });
        // Only the torso is locked to the plane; the hinges hold the legs in it, with the small
        // compliance of impulse joints under full random torques (about 1.5 cm seen at worst).
        assert!(worst_y < 0.03, "{name}: a part left the plane by {worst_y} m");
    }
}

#[test]
fn bad_actions_are_typed_errors() {
    let mut env = env("hopper");
    assert!(matches!(env.step(&[0.0; 3]), Err(EnvError::NeedsReset)));
    env.reset(0);
    assert!(matches!(env.step(&[0.0; 2]), Err(EnvError::ActionSize { expected: 3, got: 2, .. })));
    assert!(matches!(env.step(&[0.0, f32::NAN, 0.0]), Err(EnvError::NonFiniteAction { index: 1, .. })));
    // Out-of-range actions are clipped: the same as +-1.
    let mut clipped = self::env("hopper");
    clipped.reset(0);
    let a = env.step(&[5.0, -5.0, 1.0]).expect("step");
    let b = clipped.step(&[1.0, -1.0, 1.0]).expect("step");
    assert_eq!(a, b);
}

#[test]
fn halfcheetah_springs_hold_its_legs_toward_the_build_pose() {
    // Torso height after standing 200 steps with zero action, with and without the joint springs.
    let stand = |robot: locomotion::model::Robot| {
        let mut env = WalkerEnv::new(robot);
        env.reset(0);
        for _ in 0..200 {
            env.step(&[0.0; 6]).expect("step");
        }
        let body = env.articulation().expect("episode");
        let bend: f32 = (0..6).map(|j| body.joint_state(j).0.abs()).sum();
        (body.part(0).translation().z, bend)
    };
    let sprung = locomotion::robot("halfcheetah").expect("halfcheetah");
    let mut limp = sprung.clone();
    limp.parts.iter_mut().filter_map(|p| p.hinge.as_mut()).for_each(|h| h.spring = None);
    let ((z_sprung, bend_sprung), (z_limp, bend_limp)) = (stand(sprung), stand(limp));
    eprintln!("sprung z {z_sprung} bend {bend_sprung}, limp z {z_limp} bend {bend_limp}");
    assert!(z_sprung > z_limp + 0.05, "springs should keep it up: {z_sprung} vs {z_limp}");
    assert!(bend_sprung < bend_limp, "springs should keep joints nearer 0: {bend_sprung} vs {bend_limp}");
}

#[test]
fn reward_terms_follow_pybullet_formulas_from_the_observation() {
    for (name, _, act) in SUITE {
        let mut env = env(name);
        let scale = env.robot().electricity_scale;
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        env.reset(12);
        for _ in 0..300 {
            let action = random_action(&mut rng, act);
            let result = env.step(&action).expect("step");
            let obs = &result.observation;
            let positions: Vec<f32> = (0..act).map(|j| obs[8 + 2 * j]).collect();
            let speeds: Vec<f32> = (0..act).map(|j| obs[9 + 2 * j]).collect();
            let terms = env.last_reward_terms();
            if speeds.iter().all(|s| s.abs() < 5.0) {
                let power = action.iter().zip(&speeds).map(|(a, s)| (a * s).abs()).sum::<f32>() / act as f32;
                let stall = action.iter().map(|a| a * a).sum::<f32>() / act as f32;
                let expected = scale * (-2.0 * power - 0.1 * stall);
                assert!((terms.electricity - expected).abs() < 1e-4, "{name}: {terms:?} vs {expected}");
            }
            if positions.iter().all(|p| p.abs() < 5.0) {
                let at_limit = positions.iter().filter(|p| p.abs() > 0.99).count();
                assert_eq!(terms.joints_at_limit, -0.1 * at_limit as f32, "{name}: {positions:?}");
            }
            assert_eq!(result.reward, terms.total());
            if result.terminated || result.truncated {
                env.reset(13);
            }
        }
    }
}

#[test]
fn a_positive_action_turns_its_joint_positively() {
    // Compared with a zero action from the same reset; a joint resting against its limit in the
    // pushed direction cannot turn, so each direction is tested where it has room (0.3 rad).
    for (name, _, act) in SUITE {
        let hinges: Vec<_> = env(name).robot().hinges().copied().collect();
        for (j, hinge) in hinges.iter().enumerate() {
            let mut tested = 0;
            for sign in [1.0, -1.0] {
                let mut zero = env(name);
                zero.reset(14);
                let (start, _) = zero.articulation().expect("episode").joint_state(j);
                let room = if sign > 0.0 { hinge.range[1] - start } else { start - hinge.range[0] };
                if room < 0.3 {
                    continue;
                }
                let mut driven = env(name);
                driven.reset(14);
                let mut action = vec![0.0; act];
                action[j] = sign;
                driven.step(&action).expect("step");
                zero.step(&vec![0.0; act]).expect("step");
                let (_, speed) = driven.articulation().expect("episode").joint_state(j);
                let (_, passive) = zero.articulation().expect("episode").joint_state(j);
                assert!(
                    sign * (speed - passive) > 0.0,
                    "{name} joint {j}, action {sign}: {speed} vs {passive}"
                );
                tested += 1;
            }
            assert!(tested > 0, "{name} joint {j} had no room either way");
        }
    }
}
