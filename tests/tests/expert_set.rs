//! The reward server's and the learner's expert sets agree, or the learner refuses the rewards: the
//! server takes T from its task, stamps its expert-set fingerprint on every rewarded batch and on
//! its metrics, and a learner refuses (and counts, and names) batches of a set other than its own
//! while it goes on learning from a server that agrees.

use std::sync::Arc;
use std::time::Duration;

use cemd_fabric::Outbox;
use cemd_proto::demos::Demonstrations;
use cemd_proto::messages::{RewardedBatch, TransitionBatch};
use cemd_proto::wire::decode;
use cemd_reward_server::{ExpertConfig, ExpertSet, RewardConfig, StreamRewarder};
use cemd_tests::{binary, collect, json, noise, synthetic_batch, Process, Router};

/// inverted-pendulum's sizes, so that a learner of that task takes these batches.
const OBS: usize = 5;
const ACT: usize = 1;

fn write_demos(dir: &std::path::Path) -> (std::path::PathBuf, Demonstrations) {
    let t = 400;
    let demos =
        Demonstrations::new(OBS, ACT, noise(1, t * OBS), noise(2, t * ACT), vec![200, t], None).unwrap();
    let path = dir.join("demos.npz");
    demos.write_npz(&path).unwrap();
    (path, demos)
}

fn batch(run: &str, episode: u64, first: u32, steps: usize, last: bool) -> TransitionBatch {
    synthetic_batch(run, (OBS, ACT), episode, first, steps, last)
}

fn reward_server(router: &Router, run: &str, demos: &std::path::Path, extra: &[&str]) -> Process {
    let mut args: Vec<String> = ["run", "--run", run, "--demos"].iter().map(|s| s.to_string()).collect();
    args.push(demos.display().to_string());
    args.extend(extra.iter().map(|s| s.to_string()));
    args.extend(router.client_flags());
    Process::start(&binary("cemd-reward-server"), &args)
}

/// What `sha256sum` says of the file: an implementation other than the server's.
fn sha256sum(path: &std::path::Path) -> String {
    let out = std::process::Command::new("sha256sum").arg(path).output().expect("sha256sum runs");
    String::from_utf8(out.stdout).unwrap().split_whitespace().next().unwrap().to_string()
}

#[test]
fn the_server_takes_t_from_its_task_and_stamps_its_expert_set_on_every_batch() {
    let run = "es-task-horizon";
    let dir = tempfile::tempdir().unwrap();
    let (path, demos) = write_demos(dir.path());
    let router = Router::start();
    let inbox = router.subscribe(&format!("cemd/{run}/rewarded/*"));
    let metrics = router.subscribe(&format!("cemd/{run}/metrics/reward-server/*"));
    // No --horizon: pendulum-swingup's 250 steps are T.
    let _server = reward_server(&router, run, &path, &["--env", "pendulum-swingup", "--subsample", "10"]);
    router.await_alive(&format!("cemd/{run}/alive/reward-server/*"), Duration::from_secs(30));
    let out = Outbox::declare(&router.session, &format!("cemd/{run}/transitions/0")).unwrap();
    let batches: Vec<TransitionBatch> = (0..2).map(|i| batch(run, 3, i * 30, 30, i == 1)).collect();
    for b in &batches {
        out.put(b).unwrap();
    }
    let got = collect(&inbox, Duration::from_secs(20), |p| decode::<RewardedBatch>(p).ok(), |v| v.len() >= 2);
    assert_eq!(got.len(), 2, "expected 2 rewarded batches");
    let digest = sha256sum(&path);
    for r in &got {
        let e = &r.expert;
        assert_eq!((e.horizon, e.subsample, e.offsets_seed), (250, 10, 0), "{e}");
        assert_eq!(
            (e.alpha, e.beta, e.standardize, e.state_only, e.demos_count),
            (5.0, 5.0, true, false, None)
        );
        assert_eq!(e.demos_sha256, digest, "the fingerprint names the file by its SHA-256");
    }
    // The rewards are those of T = 250, computed here by the library.
    let expert =
        Arc::new(ExpertSet::build(&demos, &ExpertConfig { subsample: 10, ..Default::default() }, 0).unwrap());
    let reward = RewardConfig { horizon: Some(250), ..Default::default() };
    let mut rewarder = StreamRewarder::new(expert, &reward).unwrap();
    for (sent, got) in batches.iter().zip(&got) {
        for i in 0..sent.steps() {
            let r = rewarder.step(sent.observation(i), sent.action(i)).unwrap();
            assert!((got.r_g[i] as f64 - r.r_g).abs() <= 1e-5 * r.r_g.abs().max(1.0), "r_g at {i}");
        }
    }
    let record =
        collect(&metrics, Duration::from_secs(10), json, |v| v.iter().any(|m| m["kind"] == "progress"));
    let progress = record.iter().find(|m| m["kind"] == "progress").expect("reward server metrics");
    assert_eq!(progress["expert"]["horizon"], 250, "{progress}");
    assert_eq!(progress["expert"]["demos_sha256"], digest.as_str(), "{progress}");
}

#[test]
fn a_learner_refuses_rewards_of_another_expert_set_and_learns_from_the_one_that_agrees() {
    let run = "es-mismatch";
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = write_demos(dir.path());
    let router = Router::start();
    let metrics = router.subscribe(&format!("cemd/{run}/metrics/learner/0"));
    let server_metrics = router.subscribe(&format!("cemd/{run}/metrics/reward-server/*"));
    // Both servers reward every actor. The first builds the learner's set (subsample 20, T the
    // task's 1000, seed 0: the defaults); the second subsamples every 10th step.
    let _agrees = reward_server(&router, run, &path, &["--env", "inverted-pendulum"]);
    let _differs = reward_server(&router, run, &path, &["--env", "inverted-pendulum", "--subsample", "10"]);
    let mut learner_args: Vec<String> = ["run", "--run", run, "--env", "inverted-pendulum", "--demos"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    learner_args.push(path.display().to_string());
    learner_args.extend(["--run-dir".into(), dir.path().join("run").display().to_string()]);
    learner_args.extend(router.client_flags());
    let learner = Process::start(&binary("cemd-learner"), &learner_args);
    router.await_alive(&format!("cemd/{run}/alive/learner/*"), Duration::from_secs(60));
    // Both servers are up (subscribed) once each has published metrics with its own expert set.
    let seen = collect(&server_metrics, Duration::from_secs(30), json, |v| {
        [10, 20].iter().all(|k| v.iter().any(|m| m["expert"]["subsample"] == *k))
    });
    assert!(
        [10, 20].iter().all(|k| seen.iter().any(|m| m["expert"]["subsample"] == *k)),
        "both reward servers should report their expert sets: {seen:?}"
    );

    let out = Outbox::declare(&router.session, &format!("cemd/{run}/transitions/0")).unwrap();
    for i in 0..4 {
        out.put(&batch(run, 1, i * 25, 25, i == 3)).unwrap();
    }
    const MISMATCH: &str = "rewarded against another expert set";
    let records = collect(&metrics, Duration::from_secs(30), json, |v| {
        v.iter().any(|m| {
            m["received"]["malformed_by_reason"][MISMATCH].as_u64() == Some(4)
                && m["env_steps"].as_u64() == Some(100)
        })
    });
    let last = records.last().unwrap_or_else(|| panic!("no learner metrics:\n{}", learner.output()));
    assert_eq!(last["received"]["malformed_by_reason"][MISMATCH], 4, "{last}\n{}", learner.output());
    assert_eq!(last["env_steps"], 100, "the agreeing server's 100 steps are learned from: {last}");
    let log = learner.output();
    assert!(log.contains("differs in subsample"), "{log}");
    assert!(
        log.contains("reward server: demos sha256") && log.contains("subsample 10, offsets seed 0"),
        "{log}"
    );
    assert!(log.contains("learner: demos sha256") && log.contains("subsample 20, offsets seed 0"), "{log}");
}
