//! The `score` command as a process: JSON keys, readable summary, refusals.

use std::process::Command;

use cemd_proto::demos::Demonstrations;

fn write_files(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let wave = |n: usize, f: f32| (0..n).map(|i| (i as f32 * f).sin()).collect::<Vec<f32>>();
    let demos = Demonstrations::new(3, 2, wave(120, 0.37), wave(80, 0.11), vec![20, 40], None).unwrap();
    let rollout = Demonstrations::new(3, 2, wave(45, 0.29), wave(30, 0.53), vec![12, 15], None).unwrap();
    let (d, r) = (dir.join("demos.npz"), dir.join("rollout.npz"));
    demos.write_npz(&d).unwrap();
    rollout.write_npz(&r).unwrap();
    (d, r)
}

fn score(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cemd-reward-server")).arg("score").args(args).output().unwrap()
}

#[test]
fn json_has_exactly_the_documented_keys() {
    let dir = tempfile::tempdir().unwrap();
    let (d, r) = write_files(dir.path());
    let (d, r) = (d.to_str().unwrap(), r.to_str().unwrap());
    let out = score(&["--demos", d, "--rollout", r, "--subsample", "3", "--horizon", "12", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let map = json.as_object().unwrap();
    let mut keys: Vec<&str> = map.keys().map(String::as_str).collect();
    keys.sort();
    assert_eq!(keys, ["emd_exact", "emd_greedy", "greedy_cost", "lb_cost", "r_g", "r_ub"]);
    for key in ["greedy_cost", "lb_cost", "r_g", "r_ub"] {
        assert_eq!(map[key].as_array().unwrap().len(), 12, "{key}: one entry per step of episode 0");
    }
    let greedy: f64 = map["greedy_cost"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).sum();
    assert!((greedy - map["emd_greedy"].as_f64().unwrap()).abs() < 1e-12);
    // Same seed, same numbers.
    let again = score(&["--demos", d, "--rollout", r, "--subsample", "3", "--horizon", "12", "--json"]);
    assert_eq!(again.stdout, out.stdout);
}

#[test]
fn summary_and_refusals() {
    let dir = tempfile::tempdir().unwrap();
    let (d, r) = write_files(dir.path());
    let (d, r) = (d.to_str().unwrap(), r.to_str().unwrap());
    let out = score(&["--demos", d, "--rollout", r, "--state-only", "--no-standardize"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("exact EMD") && text.contains("greedy EMD"), "{text}");

    let missing = dir.path().join("nope.npz");
    let out = score(&["--demos", missing.to_str().unwrap(), "--rollout", r, "--json"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope.npz"));
    let out = score(&["--demos", d, "--rollout", r, "--demos-count", "3"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("demos_count"));
}
