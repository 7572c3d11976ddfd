//! `cemd quickstart`, shortened: every phase runs as real processes and leaves the files the
//! README promises. With 1500 env steps an expert attempt cannot master the balance task (its
//! first 1000 steps are random actions), so every allowed attempt is made and the best is kept.

use std::time::Duration;

use cemd_tests::{binary, free_port, Process};

#[test]
fn a_short_quickstart_makes_every_expert_attempt_and_writes_its_summary_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("quickstart");
    let args: Vec<String> = [
        "quickstart",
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
        "--port",
        &free_port().to_string(),
        "--run-dir",
        run_dir.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut quickstart = Process::start(&binary("cemd"), &args);
    let status = quickstart.wait(Duration::from_secs(600));
    assert!(status.success(), "cemd quickstart failed:\n{}", quickstart.output());

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    for key in ["expert_return", "agent_return", "normalized_return", "emd_exact"] {
        assert!(summary[key].as_f64().is_some_and(f64::is_finite), "{key} missing or not finite: {summary}");
    }
    assert_eq!(summary["expert_attempts"], 2, "{summary}");
    let ratio = summary["agent_return"].as_f64().unwrap() / summary["expert_return"].as_f64().unwrap();
    assert!((summary["normalized_return"].as_f64().unwrap() - ratio).abs() < 1e-9, "{summary}");
    for attempt in ["expert-1", "expert-2"] {
        assert!(run_dir.join(attempt).join("metrics.csv").exists(), "{attempt} left no metrics");
    }
    for file in ["demos.npz", "quickstart.png", "quickstart.svg", "cemd4/policy.safetensors"] {
        assert!(run_dir.join(file).exists(), "{file} missing");
    }
    assert!(quickstart.output().contains("normalized return"), "no table printed:\n{}", quickstart.output());
}
