//! The paper's baselines as processes: `cemd up --variant <method>` on the inverted pendulum with
//! the shipped demonstrations (`experts/inverted-pendulum/demos.npz`, five 1000-step episodes of
//! the zoo's TD3 expert), each short run ending far above what random actions achieve.
//!
//! No reward server runs for any of them (each makes its own rewards), and BC starts no actor.

use std::path::{Path, PathBuf};
use std::time::Duration;

use cemd_tests::{binary, free_port, Process};

fn demos() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../experts/inverted-pendulum/demos.npz")
}

/// Mean return of uniformly random actions over 10 episodes.
fn random_return() -> f64 {
    let mut env = cemd_actor::envs::make("inverted-pendulum").unwrap();
    let mut total = 0.0;
    for seed in 0..10u64 {
        let _ = env.reset(500 + seed);
        let mut lcg = seed.wrapping_add(1);
        loop {
            lcg = lcg.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let a = ((lcg >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0;
            let step = env.step(&[a]).unwrap();
            total += step.reward as f64;
            if step.terminated || step.truncated {
                break;
            }
        }
    }
    total / 10.0
}

/// Runs `cemd up` with `learner` as the `[learner]` table; returns the eval returns and summary.
fn run(method: &str, steps: u64, eval_every: u64, learner: &str) -> (Vec<f64>, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let config = format!(
        r#"
run = "baseline-{method}"
env = "inverted-pendulum"
actors = 2
seed = 1
demos = "{demos}"
run_dir = "{run_dir}"
total_env_steps = {steps}
router = "tcp/127.0.0.1:{port}"
eval_every = {eval_every}
eval_episodes = 5
[learner]
variant = "{method}"
{learner}
[rate]
min_inserts = 1000
"#,
        demos = demos().display(),
        run_dir = run_dir.display(),
        port = free_port(),
    );
    let config_path = dir.path().join("cemd.toml");
    std::fs::write(&config_path, config).unwrap();
    let mut up =
        Process::start(&binary("cemd"), &["up".into(), "--config".into(), config_path.display().to_string()]);
    let status = up.wait(Duration::from_secs(900));
    assert!(status.success(), "cemd up --variant {method} failed:\n{}", up.output());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    let csv = std::fs::read_to_string(run_dir.join("metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let column = header.iter().position(|c| *c == "eval_return").unwrap();
    let returns: Vec<f64> =
        csv.lines().skip(1).filter_map(|l| l.split(',').nth(column)?.parse().ok()).collect();
    for file in ["policy.safetensors", "config.toml", "checkpoint"] {
        assert!(run_dir.join(file).exists(), "{method}: {file} missing from the run directory");
    }
    let logs = run_dir.join("logs");
    assert!(!logs.join("reward-server-0.log").exists(), "{method}: no reward server runs");
    (returns, summary)
}

/// The mean of the last three evaluations, far beyond random.
fn assert_learned(method: &str, returns: &[f64], summary: &serde_json::Value) {
    let random = random_return();
    assert!(returns.len() >= 3, "{method}: too few evaluations: {returns:?}");
    let late = returns[returns.len() - 3..].iter().sum::<f64>() / 3.0;
    eprintln!("{method}: random {random:.1}, evaluation returns {returns:?}, late mean {late:.1}");
    assert_eq!(summary["skipped_updates"].as_u64(), Some(0), "{summary}");
    assert!(
        late >= (3.5 * random).max(80.0),
        "{method}: late return {late} is not far beyond random ({random})"
    );
}

/// SQIL gets 12k env steps: at 8k one CI run in six had not yet learned (evaluations 137, 143, 99,
/// 66; the others ended 620-1000), while at 12k every by-hand run held 1000 over the last three
/// evaluations (BENCHMARKS.md). Which run is slow depends on timing between the processes, not
/// only the seed.
#[test]
fn sqil_imitates_the_expert_far_beyond_random() {
    let (returns, summary) = run("sqil", 12_000, 2000, "");
    assert!(summary["env_steps"].as_u64().unwrap() >= 12_000, "{summary}");
    assert_learned("sqil", &returns, &summary);
}

#[test]
fn adril_imitates_the_expert_far_beyond_random() {
    let (returns, summary) = run("adril-balanced", 8000, 2000, "");
    assert_learned("adril-balanced", &returns, &summary);
}

#[test]
fn bc_imitates_the_expert_far_beyond_random_without_an_env_step() {
    let (returns, summary) = run("bc-full", 10_000, 1000, "[learner.bc]\nupdates = 3000");
    assert_eq!(summary["env_steps"].as_u64(), Some(0), "BC takes no environment step: {summary}");
    assert_eq!(summary["updates"].as_u64(), Some(3000), "{summary}");
    assert_learned("bc-full", &returns, &summary);
}

/// DAC learns the pendulum later than the others (its discriminator must first tell the expert's
/// states from the policy's): 20k env steps, where AdRIL needs 8k and SQIL 12k (BENCHMARKS.md).
#[test]
fn dac_imitates_the_expert_far_beyond_random() {
    let (returns, summary) = run("dac", 20_000, 2000, "");
    assert_learned("dac", &returns, &summary);
}
