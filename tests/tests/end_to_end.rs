//! The whole system as processes: `cemd up` embeds the router and starts the reward server, the
//! learner and two actors; a short CEMD-4 run on the inverted pendulum, imitating five episodes of a
//! hand-written PD controller, must end far above what random actions achieve.
//!
//! The demonstrator moves the cart along a slow sine while it balances, so that its states vary.
//! Atoms are not standardised (`[expert] standardize = false`): a balancing demonstrator keeps
//! `cos(theta)` within 1e-3 of 1, and dividing by that spread makes every agent atom far from every
//! expert atom, so that the EMD reward is zero almost everywhere for a short run.

use std::time::Duration;

use cemd_actor::env::Env;
use cemd_proto::demos::Demonstrations;
use cemd_tests::{binary, free_port, Process};

/// PD gains of the demonstrator on (angle, angular speed, cart position, cart speed).
const GAINS: [f32; 4] = [4.0, 0.5, 0.1, 0.3];

/// A PD controller that balances the pole while the cart follows `x_ref(t)` (the demonstrator).
fn pd(obs: &[f32], t: usize) -> f32 {
    let x_ref = 0.4 * (t as f32 * std::f32::consts::TAU / 300.0).sin();
    let (x, vx, theta, theta_dot) = (obs[0] - x_ref, obs[1], obs[3].atan2(obs[2]), obs[4]);
    (GAINS[0] * theta + GAINS[1] * theta_dot + GAINS[2] * x + GAINS[3] * vx).clamp(-1.0, 1.0)
}

fn rollout(
    env: &mut dyn Env,
    seed: u64,
    policy: impl Fn(&[f32], usize) -> Option<f32>,
) -> (Vec<f32>, Vec<f32>, f64) {
    let (mut obs_all, mut act_all, mut ret) = (Vec::new(), Vec::new(), 0.0);
    let mut obs = env.reset(seed);
    let mut lcg = seed.wrapping_add(1);
    loop {
        let a = policy(&obs, act_all.len()).unwrap_or_else(|| {
            lcg = lcg.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((lcg >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        });
        let step = env.step(&[a]).unwrap();
        obs_all.extend_from_slice(&obs);
        act_all.push(a);
        ret += step.reward as f64;
        obs = step.observation;
        if step.terminated || step.truncated {
            return (obs_all, act_all, ret);
        }
    }
}

#[test]
fn a_short_cemd4_run_imitates_the_demonstrator_far_beyond_random() {
    let dir = tempfile::tempdir().unwrap();
    let mut env = cemd_actor::envs::make("inverted-pendulum").unwrap();
    let (mut obs, mut act, mut ends) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..5 {
        let (o, a, ret) = rollout(env.as_mut(), 100 + seed, |o, t| Some(pd(o, t)));
        assert!(ret >= 999.0, "the PD demonstrator must balance for the whole episode, got {ret}");
        obs.extend(o);
        act.extend(a);
        ends.push(act.len());
    }
    let demos_path = dir.path().join("demos.npz");
    Demonstrations::new(5, 1, obs, act, ends, None).unwrap().write_npz(&demos_path).unwrap();
    let random: f64 = (0..10).map(|s| rollout(env.as_mut(), 500 + s, |_, _| None).2).sum::<f64>() / 10.0;

    let run_dir = dir.path().join("run");
    let config = format!(
        r#"
run = "e2e"
env = "inverted-pendulum"
actors = 2
seed = {seed}
demos = "{demos}"
run_dir = "{run_dir}"
total_env_steps = 10000
router = "tcp/127.0.0.1:{port}"
eval_every = 2000
eval_episodes = 5
[learner]
variant = "cemd4"
[rate]
min_inserts = 1000
[expert]
standardize = false
"#,
        demos = demos_path.display(),
        run_dir = run_dir.display(),
        port = free_port(),
        seed = std::env::var("CEMD_E2E_SEED").ok().and_then(|s| s.parse::<u64>().ok()).unwrap_or(1),
    );
    let config_path = dir.path().join("cemd.toml");
    std::fs::write(&config_path, config).unwrap();
    let mut up =
        Process::start(&binary("cemd"), &["up".into(), "--config".into(), config_path.display().to_string()]);
    let status = up.wait(Duration::from_secs(900));
    assert!(status.success(), "cemd up failed:\n{}", up.output());

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    // The last three evaluations (at 6k, 8k and 10k env steps), so one unlucky evaluation neither
    // passes nor fails the run.
    let csv = std::fs::read_to_string(run_dir.join("metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let column = header.iter().position(|c| *c == "eval_return").unwrap();
    let returns: Vec<f64> =
        csv.lines().skip(1).filter_map(|l| l.split(',').nth(column)?.parse().ok()).collect();
    assert!(returns.len() >= 4, "too few evaluations:\n{csv}");
    let late = returns[returns.len() - 3..].iter().sum::<f64>() / 3.0;
    eprintln!("random {random:.1}, CEMD-4 evaluation returns {returns:?}, late mean {late:.1}");
    assert!(summary["env_steps"].as_u64().unwrap() >= 10000, "{summary}");
    // What real components send is always plausible, and healthy training never trips the guard.
    assert_eq!(
        (summary["implausible"].as_u64(), summary["skipped_updates"].as_u64()),
        (Some(0), Some(0)),
        "{summary}"
    );
    // What the method reaches here: late means 144, 152, 138 and 124 for seeds 1-4 (random 25.1;
    // 2026-12-16, `CEMD_E2E_SEED`, two training runs beside it), so 100 (4x random) leaves a
    // margin of a fifth below the worst seed.
    assert!(
        late >= (4.0 * random).max(100.0),
        "CEMD-4 late return {late} is below what it reaches (124-152 over 4 seeds; random {random}):\n{csv}"
    );
    for file in ["metrics.csv", "learning_curves.png", "policy.safetensors", "config.toml", "checkpoint"] {
        assert!(run_dir.join(file).exists(), "{file} missing from the run directory");
    }
    assert!(std::fs::read_dir(&run_dir).unwrap().any(|e| e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .starts_with("events.out.tfevents")));
}
