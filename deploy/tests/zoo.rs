//! The expert zoo's tooling: `cemd demos inspect`, `cemd evaluate`, expert directories and their
//! verification, each against figures computed here independently.

use std::path::{Path, PathBuf};
use std::process::Command;

use cemd::zoo::{verify_expert_dir, write_expert_dir, ExpertDirRequest};
use cemd_actor::evaluate::run_episode;
use cemd_actor::rollout::derive_seed;
use cemd_proto::demos::Demonstrations;
use cemd_proto::policy::{PolicyNet, PolicySpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TASK: &str = "inverted-pendulum";

fn cemd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cemd")).args(args).output().expect("run cemd")
}

/// A small random policy for the task (its episodes end within a few dozen steps).
fn random_policy(dir: &Path, seed: u64) -> (PathBuf, PolicyNet) {
    let spec = PolicySpec { hidden: vec![8], ..PolicySpec::new(5, 1) };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let layers = spec
        .layer_dims()
        .into_iter()
        .map(|(i, o)| {
            let w = (0..i * o).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b = (0..o).map(|_| rng.random_range(-0.1..0.1)).collect();
            (w, b)
        })
        .collect();
    let net = PolicyNet::from_layers(spec, layers).unwrap();
    let path = dir.join("policy.safetensors");
    std::fs::write(&path, net.to_safetensors(1)).unwrap();
    (path, net)
}

fn write_demos(path: &Path, obs_dim: usize, actions: Vec<f32>, ends: Vec<usize>, rewards: Vec<f32>) {
    let steps = actions.len();
    let observations = (0..steps * obs_dim).map(|i| i as f32 * 0.1 - 0.5).collect();
    Demonstrations::new(obs_dim, 1, observations, actions, ends, Some(rewards))
        .unwrap()
        .write_npz(path)
        .unwrap();
}

#[test]
fn inspect_reports_what_was_written_and_refuses_files_that_do_not_fit() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.npz");
    write_demos(&good, 5, vec![0.5, -1.0, 1.0, 0.0, -0.25], vec![3, 5], vec![1.0, 0.5, 0.25, 2.0, -1.0]);
    let report = cemd::demos::inspect(&good, Some(TASK)).unwrap();
    assert_eq!((report.episodes, report.steps, report.obs_dim, report.act_dim), (2, 5, 5, 1));
    assert_eq!(report.lengths, vec![3, 2]);
    assert_eq!(report.returns, Some(vec![1.75, 1.0]));
    assert_eq!((report.act_min.clone(), report.act_max.clone()), (vec![-1.0], vec![1.0]));
    // Observation i of step t is (5 t + i) / 10 - 0.5: dimension 0 spans steps 0..5.
    assert!((report.obs_min[0] + 0.5).abs() < 1e-6 && (report.obs_max[4] - 1.9).abs() < 1e-6, "{report:?}");

    let wrong_obs = dir.path().join("wrong-obs.npz");
    write_demos(&wrong_obs, 4, vec![0.0; 3], vec![3], vec![1.0; 3]);
    let err = format!("{:#}", cemd::demos::inspect(&wrong_obs, Some(TASK)).unwrap_err());
    assert!(err.contains("wrong-obs.npz") && err.contains(TASK) && err.contains("obs dim is 4"), "{err}");

    let outside = dir.path().join("outside.npz");
    write_demos(&outside, 5, vec![0.0, 1.5, -0.2], vec![3], vec![1.0; 3]);
    let err = format!("{:#}", cemd::demos::inspect(&outside, Some(TASK)).unwrap_err());
    assert!(err.contains("outside.npz") && err.contains("action bounds") && err.contains("1.5"), "{err}");
    // Without a task it is only described.
    assert_eq!(cemd::demos::inspect(&outside, None).unwrap().act_max, vec![1.5]);

    // The command line: a misfit is a failure naming the file; a fit prints the figures.
    let out = cemd(&["demos", "inspect", outside.to_str().unwrap(), "--env", TASK]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("outside.npz"), "{stderr}");
    let out = cemd(&["demos", "inspect", good.to_str().unwrap(), "--env", TASK, "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["lengths"], serde_json::json!([3, 2]));
    assert_eq!(json["returns"], serde_json::json!([1.75, 1.0]));
}

#[test]
fn evaluate_json_matches_an_independent_loop_over_the_env() {
    let dir = tempfile::tempdir().unwrap();
    let (policy, net) = random_policy(dir.path(), 3);
    let (episodes, seed) = (4, 9);
    let mut env = cemd_actor::envs::make(TASK).unwrap();
    let records: Vec<_> = (0..episodes)
        .map(|i| run_episode(env.as_mut(), Some(&net), 0.0, derive_seed(seed, i as u64, 7)).unwrap())
        .collect();
    let returns: Vec<f64> = records.iter().map(|r| r.env_return).collect();
    let mean = returns.iter().sum::<f64>() / episodes as f64;
    let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / episodes as f64).sqrt();
    let steps = records.iter().map(|r| r.steps()).sum::<usize>() as f64 / episodes as f64;

    let args =
        ["evaluate", "--env", TASK, "--policy", policy.to_str().unwrap(), "--episodes", "4", "--seed", "9"];
    let run = |extra: &[&str]| {
        let out = cemd(&[&args[..], extra, &["--json"]].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let json = run(&[]);
    assert_eq!(json["episodes"], 4);
    assert_eq!(json["mean_return"].as_f64().unwrap(), mean);
    assert!((json["std_return"].as_f64().unwrap() - std).abs() < 1e-12);
    assert_eq!(json["mean_steps"].as_f64().unwrap(), steps);
    assert!(json["mean_emd"].is_null() && json["mean_progress"].is_number(), "{json}");

    // With demonstrations: the exact EMD of each episode to the default expert set of seed 9.
    let demos_path = dir.path().join("demos.npz");
    cemd::demos::record(TASK, &policy, 3, 1, &demos_path).unwrap();
    let demos = Demonstrations::read_npz(&demos_path).unwrap();
    let expert = cemd_reward_server::ExpertSet::build(&demos, &Default::default(), seed).unwrap();
    let emd = records
        .iter()
        .map(|r| expert.exact_emd_of_episode(&r.observations, &r.actions, r.steps()).unwrap())
        .sum::<f64>()
        / episodes as f64;
    let json = run(&["--demos", demos_path.to_str().unwrap()]);
    let got = json["mean_emd"].as_f64().unwrap();
    assert!((got - emd).abs() <= 1e-9 * emd.max(1.0) && emd > 0.0, "{got} vs {emd}");
}

#[test]
fn an_expert_directory_verifies_and_tampering_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (policy, net) = random_policy(dir.path(), 5);
    let mut config = cemd::config::UpConfig { env: TASK.into(), seed: 4, ..Default::default() };
    config.learner.reward_source = cemd_learner::RewardSource::Env;
    let out = dir.path().join("experts").join(TASK);
    let req = ExpertDirRequest {
        eval_seed: 2,
        ..ExpertDirRequest::new(
            TASK,
            &policy,
            toml::to_string(&config).unwrap(),
            1234,
            4,
            "cemd expert ...",
            &out,
        )
    };
    let card = write_expert_dir(&req).unwrap();
    for file in ["policy.safetensors", "demos.npz", "card.json", "filmstrip.png"] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    assert_eq!((card.task.as_str(), card.algorithm.as_str(), card.env_steps_trained), (TASK, "td3", 1234));
    assert_eq!((card.eval.episodes, card.eval.seed, card.demos.episodes), (10, 2, 5));
    assert_eq!((card.seed, card.td3.seed), (4, 4));
    // A request whose seed is not the config's is refused.
    let wrong = ExpertDirRequest { seed: 5, out: dir.path().join("other"), ..req.clone() };
    let err = format!("{:#}", write_expert_dir(&wrong).unwrap_err());
    assert!(err.contains("seed"), "{err}");

    // The card's figures, computed here from the env directly.
    let mut env = cemd_actor::envs::make(TASK).unwrap();
    let eval: Vec<f64> = (0..10)
        .map(|i| run_episode(env.as_mut(), Some(&net), 0.0, derive_seed(2, i, 7)).unwrap().env_return)
        .collect();
    assert_eq!(card.eval.mean_return, eval.iter().sum::<f64>() / 10.0);
    let demos: Vec<_> =
        (0..5).map(|i| run_episode(env.as_mut(), Some(&net), 0.0, derive_seed(0, i, 0)).unwrap()).collect();
    assert_eq!(card.demos.returns, demos.iter().map(|r| r.env_return).collect::<Vec<_>>());
    assert_eq!(card.demos.lengths, demos.iter().map(|r| r.steps()).collect::<Vec<_>>());
    assert_eq!(card.filmstrip.steps, card.demos.lengths[0]);
    let written = cemd::demos::inspect(&out.join("demos.npz"), Some(TASK)).unwrap();
    assert_eq!(written.lengths, card.demos.lengths);

    let report = verify_expert_dir(&out).unwrap();
    assert!(report.passed() && report.exact(), "{report:?}");

    // A card whose mean return is off.
    let card_path = out.join("card.json");
    let original = std::fs::read_to_string(&card_path).unwrap();
    let mut tampered: serde_json::Value = serde_json::from_str(&original).unwrap();
    tampered["eval"]["mean_return"] = (card.eval.mean_return * 1.5 + 10.0).into();
    std::fs::write(&card_path, tampered.to_string()).unwrap();
    let err = format!("{:#}", verify_expert_dir(&out).unwrap_err());
    assert!(err.contains("eval.mean_return") && !err.contains("demos.episodes"), "{err}");
    std::fs::write(&card_path, &original).unwrap();
    verify_expert_dir(&out).unwrap();

    // A demonstrations file missing its last episode.
    let d = Demonstrations::read_npz(out.join("demos.npz")).unwrap();
    let keep = d.episode_ends[3];
    let short = Demonstrations::new(
        d.obs_dim,
        d.act_dim,
        d.observations[..keep * d.obs_dim].to_vec(),
        d.actions[..keep * d.act_dim].to_vec(),
        d.episode_ends[..4].to_vec(),
        d.rewards.as_ref().map(|r| r[..keep].to_vec()),
    )
    .unwrap();
    short.write_npz(out.join("demos.npz")).unwrap();
    let err = format!("{:#}", verify_expert_dir(&out).unwrap_err());
    assert!(err.contains("demos.episodes") && err.contains("demos.lengths"), "{err}");
    assert!(!err.contains("eval.mean_return"), "{err}");

    // The command line says the same and fails.
    let out_cli = cemd(&["experts", "verify", out.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out_cli.stdout);
    assert!(!out_cli.status.success() && stdout.contains("DIFFERS"), "{stdout}");
}
