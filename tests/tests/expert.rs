//! `cemd expert` as processes: an expert run ends at the first evaluation that reaches
//! `stop_at_return`, long before its step budget, and its best policy records the demonstrations.

use std::time::Duration;

use cemd_proto::demos::Demonstrations;
use cemd_tests::{binary, free_port, Process};

#[test]
fn an_expert_run_stops_at_the_first_evaluation_that_reaches_stop_at_return() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("expert");
    // Any policy survives at least one step of the balance task, so the first evaluation after
    // warm-up (at 1000 env steps) reaches a target of 1.
    let config = format!(
        r#"
run = "stop-at-return"
env = "inverted-pendulum"
actors = 1
run_dir = "{run_dir}"
total_env_steps = 1000000
router = "tcp/127.0.0.1:{port}"
eval_every = 1000
eval_episodes = 2
stop_at_return = 1.0
[learner]
reward_source = "env"
[rate]
min_inserts = 500
"#,
        run_dir = run_dir.display(),
        port = free_port(),
    );
    let config_path = dir.path().join("expert.toml");
    std::fs::write(&config_path, config).unwrap();
    let demos = dir.path().join("demos.npz");
    let mut expert = Process::start(
        &binary("cemd"),
        &[
            "expert".into(),
            "--config".into(),
            config_path.display().to_string(),
            "--episodes".into(),
            "2".into(),
            "--out".into(),
            demos.display().to_string(),
        ],
    );
    let status = expert.wait(Duration::from_secs(300));
    assert!(status.success(), "cemd expert failed:\n{}", expert.output());

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    let env_steps = summary["env_steps"].as_u64().unwrap();
    // Actors may run up to the rate limiter's slack past the evaluation point before it ends.
    assert!((1000..=3000).contains(&env_steps), "the run did not stop at its first evaluation: {summary}");
    assert!(summary["best_eval"]["mean_return"].as_f64().unwrap() >= 1.0, "{summary}");
    assert_eq!(Demonstrations::read_npz(&demos).unwrap().num_episodes(), 2);
    assert!(
        expert.output().contains("expert policy: ") && expert.output().contains("best_policy.safetensors"),
        "the demonstrations were not recorded with the best-evaluated policy:\n{}",
        expert.output()
    );
}
