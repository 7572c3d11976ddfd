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

/// The greedy coupling written out here from its definition (paper eq. 3): expert atoms are holes
/// of capacity 1/N; each agent atom, in order, brings mass 1/T - epsilon and fills the open holes
/// nearest first. Returns (greedy cost, lower-bound cost) per agent atom.
fn independent_greedy(
    expert: &[Vec<f64>],
    agent: &[Vec<f64>],
    horizon: usize,
    epsilon: f64,
) -> Vec<(f64, f64)> {
    let dist = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    let mut capacity = vec![1.0 / expert.len() as f64; expert.len()];
    let mass = 1.0 / horizon as f64 - epsilon;
    agent
        .iter()
        .map(|x| {
            let d: Vec<f64> = expert.iter().map(|y| dist(x, y)).collect();
            let nearest = d.iter().copied().fold(f64::INFINITY, f64::min);
            let mut order: Vec<usize> = (0..expert.len()).collect();
            order.sort_by(|&i, &j| d[i].total_cmp(&d[j]).then(i.cmp(&j)));
            let (mut left, mut cost) = (mass, 0.0);
            for j in order {
                if left <= 0.0 {
                    break;
                }
                if capacity[j] <= 0.0 {
                    continue;
                }
                let take = left.min(capacity[j]);
                cost += take * d[j];
                capacity[j] = if capacity[j] <= left { 0.0 } else { capacity[j] - take };
                left -= take;
            }
            (cost, mass * nearest)
        })
        .collect()
}

#[test]
fn costs_and_rewards_are_those_of_the_greedy_coupling_computed_independently() {
    let dir = tempfile::tempdir().unwrap();
    let (d, r) = write_files(dir.path());
    let (ds, rs) = (d.to_str().unwrap(), r.to_str().unwrap());
    // Every demonstration step, raw atoms: the expert set is all 40 [observation, action] rows.
    let out = score(&[
        "--demos",
        ds,
        "--rollout",
        rs,
        "--subsample",
        "1",
        "--horizon",
        "12",
        "--no-standardize",
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let column = |key: &str| -> Vec<f64> {
        json[key].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
    };

    let atoms = |path: &std::path::Path, steps: usize| -> Vec<Vec<f64>> {
        let demos = Demonstrations::read_npz_f64(path).unwrap();
        (0..steps).map(|t| demos.observation(t).iter().chain(demos.action(t)).copied().collect()).collect()
    };
    let expert = atoms(&d, 40);
    let agent = atoms(&r, 12); // the rollout's first episode
    let want = independent_greedy(&expert, &agent, 12, 1e-6);
    let (alpha, sigma) = (5.0, 5.0 * 12.0 / 5f64.sqrt()); // PWIL's alpha, beta; D = 5
    let (greedy, lb, r_g, r_ub) = (column("greedy_cost"), column("lb_cost"), column("r_g"), column("r_ub"));
    assert_eq!(greedy.len(), 12);
    for (t, &(g, l)) in want.iter().enumerate() {
        assert!((greedy[t] - g).abs() < 1e-9, "step {t}: greedy cost {} vs {g}", greedy[t]);
        assert!((lb[t] - l).abs() < 1e-9, "step {t}: lower bound {} vs {l}", lb[t]);
        assert!((r_g[t] - alpha * (-sigma * g).exp()).abs() < 1e-9, "step {t}: r_g");
        assert!((r_ub[t] - alpha * (-sigma * l).exp()).abs() < 1e-9, "step {t}: r_ub");
    }
    // The coupling moved mass past the nearest hole on some step, or the check above is weak.
    assert!(want.iter().any(|(g, l)| g > &(l + 1e-6)), "{want:?}");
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
