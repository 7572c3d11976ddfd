//! `cemd quickstart`, shortened: every phase runs as real processes and leaves the files the
//! README promises. By default the expert is the shipped one; with `--train-expert` and 1500 env
//! steps an expert attempt cannot master the balance task (its first 1000 steps are random
//! actions), so every allowed attempt is made and the best is kept.

use std::path::Path;
use std::time::Duration;

use cemd_tests::{binary, free_port, Process};

fn repo_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

/// `cemd quickstart` with `flags`, its own port and `run_dir`, from the repository root as the
/// README runs it (the shipped experts are found there); its `summary.json` and printed output.
fn run_quickstart(run_dir: &Path, flags: &[&str]) -> (serde_json::Value, String) {
    let port = free_port().to_string();
    let mut args = vec!["quickstart", "--port", &port, "--run-dir", run_dir.to_str().unwrap()];
    args.extend_from_slice(flags);
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let mut quickstart = Process::start_in(repo_root(), &binary("cemd"), &args);
    let status = quickstart.wait(Duration::from_secs(600));
    assert!(status.success(), "cemd {args:?} failed:\n{}", quickstart.output());
    let summary =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    (summary, quickstart.output())
}

/// `cemd evaluate` of `policy` on `env` on the quickstart's evaluation episodes (seed
/// `seed ^ 0x5EED`), in a process of its own: the mean return the summary must report.
fn evaluated_return(env: &str, policy: &Path, episodes: usize, seed: u64) -> f64 {
    let out = std::process::Command::new(binary("cemd"))
        .args(["evaluate", "--env", env, "--json", "--policy"])
        .arg(policy)
        .args(["--episodes", &episodes.to_string(), "--seed", &(seed ^ 0x5EED).to_string()])
        .output()
        .unwrap();
    assert!(out.status.success(), "cemd evaluate failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["mean_return"].as_f64().unwrap()
}

#[test]
fn the_default_quickstart_imitates_the_shipped_expert_from_its_own_demonstrations() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("quickstart");
    let (summary, _) =
        run_quickstart(&run_dir, &["--imitation-steps", "2000", "--eval-episodes", "3", "--seed", "5"]);
    assert_eq!(summary["expert_attempts"], 0, "{summary}");
    assert!(run_dir.join("expert-1").symlink_metadata().is_err(), "an expert was trained");
    let shipped = repo_root().join("experts/inverted-pendulum");
    assert_eq!(
        std::fs::read(run_dir.join("demos.npz")).unwrap(),
        std::fs::read(shipped.join("demos.npz")).unwrap(),
        "the imitation must use the shipped demonstrations as they are"
    );
    // The shipped expert's card records 1000 in each of its evaluation episodes.
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shipped.join("card.json")).unwrap()).unwrap();
    let expert = summary["expert_return"].as_f64().unwrap();
    assert!(card.to_string().contains("1000"), "{card}");
    assert_eq!(expert, 1000.0, "{summary}");
    let agent = summary["agent_return"].as_f64().unwrap();
    assert_eq!(
        agent,
        evaluated_return("inverted-pendulum", &run_dir.join("cemd4/policy.safetensors"), 3, 5),
        "{summary}"
    );
    assert!((summary["normalized_return"].as_f64().unwrap() - agent / 1000.0).abs() < 1e-12);
}

/// The robot showcase takes PWIL's settings, not the cart-pole's: what the reward server was
/// started with, read back from the run's component config; and the expert's return is what a
/// separate `cemd evaluate` measures for the shipped hopper policy. 3000 env steps stay inside
/// TD3's 25k random start, so no update is made: this checks the wiring, not the learning.
#[test]
fn the_hopper_quickstart_runs_on_pwils_settings_from_the_shipped_hopper_expert() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("quickstart");
    let (summary, _) = run_quickstart(
        &run_dir,
        &["--env", "hopper", "--imitation-steps", "3000", "--eval-episodes", "2", "--seed", "7"],
    );
    assert_eq!(summary["env"], "hopper", "{summary}");
    let shipped = repo_root().join("experts/hopper/policy.safetensors");
    assert_eq!(
        summary["expert_return"].as_f64().unwrap(),
        evaluated_return("hopper", &shipped, 2, 7),
        "{summary}"
    );
    // The shipped card: about 2679 over 10 episodes.
    assert!(summary["expert_return"].as_f64().unwrap() > 2500.0, "{summary}");

    let server: toml::Value = toml::from_str(
        &std::fs::read_to_string(run_dir.join("cemd4/components/reward-server-0.toml")).unwrap(),
    )
    .unwrap();
    assert_eq!(server["expert"]["state_only"].as_bool(), Some(false), "{server}");
    assert_eq!(server["expert"]["standardize"].as_bool(), Some(true), "{server}");
    assert_eq!(server["expert"]["min_std"].as_float(), Some(1e-3), "{server}");
    assert_eq!(server["reward"]["beta"].as_float(), Some(5.0), "{server}");
    assert_eq!(server["reward"]["alpha"].as_float(), Some(5.0), "{server}");
}

#[test]
fn a_short_quickstart_makes_every_expert_attempt_and_writes_its_summary_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("quickstart");
    let (summary, output) = run_quickstart(
        &run_dir,
        &[
            "--train-expert",
            "--expert-steps",
            "1500",
            "--expert-attempts",
            "2",
            "--imitation-steps",
            "2000",
            "--eval-episodes",
            "2",
            "--seed",
            "3",
        ],
    );
    for key in ["expert_return", "agent_return", "normalized_return", "emd_exact"] {
        assert!(summary[key].as_f64().is_some_and(f64::is_finite), "{key} missing or not finite: {summary}");
    }
    assert_eq!(summary["expert_attempts"], 2, "{summary}");
    // Both returns as a separate `cemd evaluate` process measures them on the same episodes.
    let expert =
        evaluated_return("inverted-pendulum", Path::new(summary["expert_policy"].as_str().unwrap()), 2, 3);
    let agent = evaluated_return("inverted-pendulum", &run_dir.join("cemd4/policy.safetensors"), 2, 3);
    assert_eq!(summary["expert_return"].as_f64().unwrap(), expert, "{summary}");
    assert_eq!(summary["agent_return"].as_f64().unwrap(), agent, "{summary}");
    assert!((summary["normalized_return"].as_f64().unwrap() - agent / expert).abs() < 1e-9, "{summary}");
    for attempt in ["expert-1", "expert-2"] {
        assert!(run_dir.join(attempt).join("metrics.csv").exists(), "{attempt} left no metrics");
    }
    for file in ["demos.npz", "quickstart.png", "quickstart.svg", "cemd4/policy.safetensors"] {
        assert!(run_dir.join(file).exists(), "{file} missing");
    }
    assert!(output.contains("normalized return"), "no table printed:\n{output}");
}
