//! The `cemd` command line as a user meets it: defaults it prints, files it refuses before work starts.

use std::process::Command;

fn cemd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cemd"))
        .args(args)
        .env("CEMD_NO_PROGRESS", "1")
        .output()
        .expect("run cemd")
}

#[test]
fn print_config_shows_every_default_as_valid_toml() {
    let out = cemd(&["up", "--print-config", "--actors", "3", "--env", "hopper"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let config: cemd::config::UpConfig = toml::from_str(&String::from_utf8(out.stdout).unwrap()).unwrap();
    assert_eq!((config.actors, config.env.as_str()), (3, "hopper"));
}

#[test]
fn print_config_leaves_the_tasks_settings_to_the_task_and_a_flag_or_file_value_wins() {
    let printed = |args: &[&str]| {
        let out = cemd(&[&["up", "--print-config"], args].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8(out.stdout).unwrap();
        let config: cemd::config::UpConfig = toml::from_str(&text).unwrap();
        (text, config)
    };
    let (text, config) = printed(&["--env", "hopper"]);
    assert_eq!((config.rate.min_inserts, config.reward.horizon), (None, None), "{text}");
    assert!(
        text.contains("# rate.min_inserts = 25000") && text.contains("# reward.horizon = 1000"),
        "{text}"
    );
    let (text, _) = printed(&["--env", "pendulum-swingup"]);
    assert!(text.contains("# rate.min_inserts = 1000") && text.contains("# reward.horizon = 250"), "{text}");
    let (text, config) = printed(&["--env", "hopper", "--start-steps", "5000"]);
    assert_eq!(config.rate.min_inserts, Some(5000), "{text}");
    assert!(!text.contains("# rate.min_inserts"), "{text}");

    // A value in the file stands whatever the task.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.toml");
    std::fs::write(&file, "[rate]\nmin_inserts = 3000\n").unwrap();
    let (_, config) = printed(&["--config", file.to_str().unwrap(), "--env", "walker2d"]);
    assert_eq!(config.rate.min_inserts, Some(3000));
}

#[test]
fn bad_inputs_are_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "actorz = 2\n").unwrap();
    let out = cemd(&["up", "--config", bad.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("bad.toml") && err.contains("actorz"), "{err}");

    // Refused with `needle` in the error, before the run directory exists.
    let run_dir = dir.path().join("r");
    let refused = |command: &str, args: &[&str], needle: &str| {
        let mut all = vec![command, "--run-dir", run_dir.to_str().unwrap()];
        all.extend_from_slice(args);
        let out = cemd(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(needle), "{command} {args:?}: {err}");
        assert!(!run_dir.exists(), "a refused run must not create its run directory ({args:?})");
    };
    refused("up", &["--env", "no-such-task"], "no-such-task");
    let missing = dir.path().join("missing.npz");
    refused("up", &["--demos", missing.to_str().unwrap()], "missing.npz");
    let imitator_stopped_by_return = dir.path().join("stop.toml");
    std::fs::write(
        &imitator_stopped_by_return,
        "stop_at_return = 900.0\n[learner]\nreward_source = \"emd\"\n",
    )
    .unwrap();
    refused("up", &["--config", imitator_stopped_by_return.to_str().unwrap()], "stop_at_return");
    refused("quickstart", &["--beta=-1"], "beta");
    refused("quickstart", &["--min-std=-1"], "min-std");
    refused("quickstart", &["--expert-attempts", "0"], "expert-attempts");

    // A sweep whose routers' ports would leave 1-65535 is refused before its results exist.
    let plan = dir.path().join("plan.toml");
    std::fs::write(
        &plan,
        "name = \"p\"\ntasks = [\"inverted-pendulum\"]\nmethods = [\"td3\"]\nseeds = [0]\nenv_steps = 1000\njobs = 2\n",
    )
    .unwrap();
    let results = dir.path().join("results");
    for port in ["0", "65535"] {
        let out =
            cemd(&["sweep", plan.to_str().unwrap(), "--results", results.to_str().unwrap(), "--port", port]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(&format!("port {port}")), "--port {port}: {err}");
        assert!(!results.exists(), "a refused sweep must not create its results directory");
    }

    let policy = dir.path().join("policy.safetensors");
    std::fs::write(&policy, b"not safetensors").unwrap();
    let out = cemd(&["demos", "record", "--policy", policy.to_str().unwrap(), "--out", "/dev/null"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("policy.safetensors"));
}
