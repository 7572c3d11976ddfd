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
fn bad_inputs_are_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "actorz = 2\n").unwrap();
    let out = cemd(&["up", "--config", bad.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("bad.toml") && err.contains("actorz"), "{err}");

    let out = cemd(&["up", "--env", "no-such-task", "--run-dir", dir.path().join("r").to_str().unwrap()]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("no-such-task"));

    let missing = dir.path().join("missing.npz");
    let out = cemd(&[
        "up",
        "--demos",
        missing.to_str().unwrap(),
        "--run-dir",
        dir.path().join("r").to_str().unwrap(),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("missing.npz"));
    assert!(!dir.path().join("r").exists(), "a refused run must not create its run directory");

    let imitator_stopped_by_return = dir.path().join("stop.toml");
    std::fs::write(
        &imitator_stopped_by_return,
        "stop_at_return = 900.0\n[learner]\nreward_source = \"emd\"\n",
    )
    .unwrap();
    let out = cemd(&[
        "up",
        "--config",
        imitator_stopped_by_return.to_str().unwrap(),
        "--run-dir",
        dir.path().join("r").to_str().unwrap(),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("stop_at_return"));
    assert!(!dir.path().join("r").exists());

    let policy = dir.path().join("policy.safetensors");
    std::fs::write(&policy, b"not safetensors").unwrap();
    let out = cemd(&["demos", "record", "--policy", policy.to_str().unwrap(), "--out", "/dev/null"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("policy.safetensors"));
}
