//! Faults injected on purpose into whole runs: `cemd up` with its real components, joined through a
//! `cemd router` of the test's own on a loopback port (so that the test listens from before the
//! first message, and can kill the router and start it again on the same port).
//!
//! - The reward server killed with SIGKILL, twice: it is restarted, the episodes open when it died
//!   are dropped and counted by its successor, every rewarded transition is the one an offline
//!   recomputation with the reward-server library gives, and the run completes.
//! - The router killed with SIGKILL and started again on its port: every component reconnects and
//!   the run completes, with no component restarted.
//!
//! Halfcheetah, so that episodes are long (1000 steps, never ended early) and a fault lands in the
//! middle of one.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use cemd_fabric::Inbox;
use cemd_proto::demos::Demonstrations;
use cemd_proto::messages::{RewardedBatch, StreamId};
use cemd_proto::wire::decode;
use cemd_reward_server::service::ServerConfig;
use cemd_reward_server::{ExpertSet, StreamRewarder};
use cemd_tests::{
    binary, component_pid, json, kill9, logged_steps, noise, read_summary, restarted_component,
    wait_for_steps, Process, RouterProcess,
};

const ENV: &str = "halfcheetah";
const TOTAL_STEPS: u64 = 4000;

/// Five 1000-step episodes of halfcheetah under seeded random actions (any demonstrator will do:
/// the test checks rewards, not learning).
fn write_demos(path: &Path) {
    let mut env = cemd_actor::envs::make(ENV).unwrap();
    let act_dim = env.spec().act_dim;
    let (mut obs, mut act, mut ends) = (Vec::new(), Vec::new(), Vec::new());
    for episode in 0..5u64 {
        let mut o = env.reset(episode);
        for t in 0..10_000u64 {
            let a = noise(episode * 100_000 + t, act_dim);
            let step = env.step(&a).unwrap();
            obs.extend_from_slice(&o);
            act.extend_from_slice(&a);
            o = step.observation;
            if step.terminated || step.truncated {
                break;
            }
        }
        ends.push(act.len() / act_dim);
    }
    let obs_dim = env.spec().obs_dim;
    Demonstrations::new(obs_dim, act_dim, obs, act, ends, None).unwrap().write_npz(path).unwrap();
}

struct Run {
    dir: tempfile::TempDir,
    run_dir: PathBuf,
    config: PathBuf,
}

/// A CEMD-1 run of [`TOTAL_STEPS`] through the router at `endpoint`, evaluated every 500 steps.
fn run_config(run: &str, endpoint: &str) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("demos.npz");
    write_demos(&demos);
    let run_dir = dir.path().join("run");
    let config = dir.path().join("up.toml");
    std::fs::write(
        &config,
        format!(
            r#"
run = "{run}"
env = "{ENV}"
actors = 2
demos = "{demos}"
run_dir = "{run_dir}"
total_env_steps = {TOTAL_STEPS}
router = "{endpoint}"
embedded_router = false
eval_every = 500
eval_episodes = 1
[learner]
variant = "cemd1"
[rate]
min_inserts = 1000
"#,
            demos = demos.display(),
            run_dir = run_dir.display(),
        ),
    )
    .unwrap();
    Run { dir, run_dir, config }
}

fn start_up(run: &Run) -> Process {
    Process::start(&binary("cemd"), &["up".into(), "--config".into(), run.config.display().to_string()])
}

/// Kills the running reward server and waits until its successor runs; returns the new pid.
fn kill_reward_server(config: &Path, up: &mut Process) -> i32 {
    let old = component_pid(&config.display().to_string()).expect("the reward server runs");
    kill9(old);
    restarted_component(config, Some(old), up, 120)
}

fn drain(inbox: &Inbox) -> Vec<Vec<u8>> {
    std::iter::from_fn(|| inbox.try_recv()).map(|d| d.payload).collect()
}

#[test]
fn a_killed_reward_server_is_restarted_and_every_reward_that_reaches_replay_is_right() {
    let run_name = "faults-reward-server";
    let router = RouterProcess::start();
    let run = run_config(run_name, &router.endpoint);
    // Listening before any component starts: every rewarded batch of the run is seen.
    let session = router.client();
    let rewarded = Inbox::subscribe(&session, &format!("cemd/{run_name}/rewarded/*")).unwrap();
    let metrics = Inbox::subscribe(&session, &format!("cemd/{run_name}/metrics/reward-server/*")).unwrap();
    let mut up = start_up(&run);
    let server_config = run.run_dir.join("components").join("reward-server-0.toml");

    // Killed twice, each time in the middle of both actors' episodes (1000 steps long).
    wait_for_steps(&run.run_dir, 1000, &mut up);
    kill_reward_server(&server_config, &mut up);
    wait_for_steps(&run.run_dir, 2500, &mut up);
    kill_reward_server(&server_config, &mut up);
    let status = up.wait(Duration::from_secs(400));
    assert!(status.success(), "the run did not complete:\n{}", up.output());
    std::thread::sleep(Duration::from_millis(500));

    let s = read_summary(&run.run_dir);
    assert_eq!(s["restarts"]["reward-server-0"], 2, "{s}");
    assert!(s["env_steps"].as_u64().unwrap() >= TOTAL_STEPS, "{s}");
    assert_eq!(s["implausible"], 0, "no rewarded batch that reached the learner broke its episode: {s}");
    let steps = logged_steps(&run.run_dir);
    for planned in (500..=TOTAL_STEPS).step_by(500) {
        assert!(steps.contains(&planned), "no row at {planned}: {steps:?}");
    }

    // The open episodes a dead server left were dropped by its successor (their first batch it saw
    // did not start at step 0), and counted.
    let records: Vec<serde_json::Value> = drain(&metrics).iter().filter_map(|p| json(p)).collect();
    let missed_starts: Vec<u64> =
        records.iter().filter_map(|m| m["streams"]["dropped_batches"]["missed_start"].as_u64()).collect();
    assert!(
        missed_starts.iter().any(|&n| n >= 1),
        "no restarted reward server counted an episode open when its predecessor died: {:?}",
        records.last()
    );

    // Every rewarded step recomputed offline: the server's config, the library, each episode's
    // transitions from step 0 in order.
    let config: ServerConfig = cemd_proto::config_file::load_toml(&server_config).unwrap();
    let demos = Demonstrations::read_npz(&config.demos).unwrap();
    let expert = Arc::new(ExpertSet::build(&demos, &config.expert, config.seed).unwrap());
    let reward = config.task_reward().unwrap();
    let mut episodes: BTreeMap<StreamId, Vec<RewardedBatch>> = BTreeMap::new();
    for payload in drain(&rewarded) {
        let batch = decode::<RewardedBatch>(&payload).expect("the reward server sends valid batches");
        episodes.entry(batch.transitions.stream).or_default().push(batch);
    }
    let (mut checked, mut max_error) = (0usize, 0f64);
    for (stream, batches) in &mut episodes {
        batches.sort_by_key(|b| b.transitions.first_step);
        let mut next = 0u64;
        for b in batches.iter() {
            assert_eq!(b.transitions.first_step as u64, next, "{stream:?}: rewarded with a gap or a repeat");
            next = b.transitions.next_step();
        }
        let mut rewarder = StreamRewarder::new(expert.clone(), &reward).unwrap();
        for b in batches.iter() {
            let t = &b.transitions;
            for i in 0..t.steps() {
                let r = rewarder.step(t.observation(i), t.action(i)).unwrap();
                for (got, want, what) in [(b.r_g[i], r.r_g, "r_g"), (b.r_ub[i], r.r_ub, "r_ub")] {
                    let error = (got as f64 - want).abs();
                    assert!(
                        error <= 1e-5 * want.abs().max(1.0),
                        "{stream:?} step {}: {what} {got}, recomputed {want}",
                        t.first_step as usize + i
                    );
                    max_error = max_error.max(error);
                }
                checked += 1;
            }
        }
    }
    eprintln!(
        "{} episodes, {checked} rewarded steps recomputed (largest difference {max_error:e}); \
         missed starts counted: {missed_starts:?}",
        episodes.len()
    );
    assert!(checked >= 2000, "only {checked} rewarded steps seen");
    drop(run.dir);
}

#[test]
fn after_the_router_restarts_every_component_reconnects_and_the_run_completes() {
    let mut router = RouterProcess::start();
    let run = run_config("faults-router", &router.endpoint);
    let mut up = start_up(&run);

    wait_for_steps(&run.run_dir, 1000, &mut up);
    router.kill9();
    // Long enough for every component to see its connection gone and retry.
    std::thread::sleep(Duration::from_secs(3));
    assert!(up.is_running(), "cemd up ended when the router died:\n{}", up.output());
    router.restart();

    let status = up.wait(Duration::from_secs(400));
    assert!(status.success(), "the run did not complete after the router restarted:\n{}", up.output());
    let s = read_summary(&run.run_dir);
    assert!(s["env_steps"].as_u64().unwrap() >= TOTAL_STEPS, "{s}");
    let restarts = s["restarts"].as_object().expect("restarts in the summary");
    assert!(restarts.values().all(|n| n.as_u64() == Some(0)), "every component reconnected; none died: {s}");
    let steps = logged_steps(&run.run_dir);
    for planned in (1500..=TOTAL_STEPS).step_by(500) {
        assert!(steps.contains(&planned), "no row at {planned} after the restart: {steps:?}");
    }
    drop(run.dir);
}
