//! `cemd up` supervises its children: an actor killed with SIGKILL is restarted at once, the
//! learner killed with SIGKILL comes back from its checkpoint, and the run completes with every
//! planned evaluation logged once and the restarts counted in `summary.json`.

use std::path::Path;
use std::time::{Duration, Instant};

use cemd_tests::{binary, free_port, Process};

/// The pid of the running `cemd component` whose command line names `needle`.
fn pid_of(needle: &str) -> Option<i32> {
    for entry in std::fs::read_dir("/proc").ok()? {
        let path = entry.ok()?.path();
        let Ok(cmdline) = std::fs::read(path.join("cmdline")) else { continue };
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        if cmdline.contains(" component ") && cmdline.contains(needle) {
            return path.file_name()?.to_str()?.parse().ok();
        }
    }
    None
}

fn kill9(pid: i32) {
    let status = std::process::Command::new("kill").args(["-s", "KILL", &pid.to_string()]).status().unwrap();
    assert!(status.success());
}

fn logged_steps(run_dir: &Path) -> Vec<u64> {
    let Ok(csv) = std::fs::read_to_string(run_dir.join("metrics.csv")) else { return Vec::new() };
    let mut lines = csv.lines();
    let Some(header) = lines.next() else { return Vec::new() };
    let col = header.split(',').position(|h| h == "env_steps").unwrap();
    lines.filter_map(|l| l.split(',').nth(col)?.parse::<f64>().ok()).map(|v| v as u64).collect()
}

fn wait_for_steps(run_dir: &Path, steps: u64, up: &mut Process) {
    let deadline = Instant::now() + Duration::from_secs(240);
    while logged_steps(run_dir).last().is_none_or(|&s| s < steps) {
        assert!(up.is_running(), "cemd up ended early:\n{}", up.output());
        assert!(Instant::now() < deadline, "no row at {steps} env steps:\n{}", up.output());
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn killed_actor_and_learner_are_restarted_and_the_run_completes() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let config = dir.path().join("up.toml");
    std::fs::write(
        &config,
        format!(
            r#"
run = "supervision"
env = "inverted-pendulum"
actors = 2
run_dir = "{run_dir}"
total_env_steps = 7000
router = "tcp/127.0.0.1:{port}"
eval_every = 1000
eval_episodes = 2
checkpoint_every = 500
[learner]
reward_source = "env"
"#,
            run_dir = run_dir.display(),
            port = free_port(),
        ),
    )
    .unwrap();
    let mut up =
        Process::start(&binary("cemd"), &["up".into(), "--config".into(), config.display().to_string()]);
    let components = run_dir.join("components");

    wait_for_steps(&run_dir, 2000, &mut up);
    let actor = pid_of(&components.join("actor-0.toml").display().to_string()).expect("actor-0 runs");
    kill9(actor);
    wait_for_steps(&run_dir, 4000, &mut up);
    let learner = pid_of(&components.join("learner.toml").display().to_string()).expect("the learner runs");
    kill9(learner);

    let status = up.wait(Duration::from_secs(300));
    assert!(status.success(), "the run did not complete:\n{}", up.output());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    assert!(summary["restarts"]["actor-0"].as_u64().unwrap() >= 1, "{summary}");
    assert_eq!(summary["restarts"]["learner"], 1, "{summary}");
    assert!(summary["env_steps"].as_u64().unwrap() >= 7000, "{summary}");
    let steps = logged_steps(&run_dir);
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "env_steps not strictly increasing: {steps:?}");
    for planned in (1000..=7000).step_by(1000) {
        assert!(steps.contains(&planned), "no row at {planned}: {steps:?}");
    }
    let log = std::fs::read_to_string(run_dir.join("logs/learner.log")).unwrap();
    assert!(log.contains("resuming"), "the learner did not resume: {log}");
}
