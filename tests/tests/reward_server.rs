//! The reward server as a process: transitions in, rewarded batches out, in order and right; broken
//! streams and malformed messages counted and dropped while the server keeps serving.

use std::sync::Arc;
use std::time::Duration;

use cemd_fabric::Outbox;
use cemd_proto::demos::Demonstrations;
use cemd_proto::messages::{RewardedBatch, TransitionBatch};
use cemd_proto::wire::{decode, encode, FORMAT_VERSION};
use cemd_reward_server::{ExpertConfig, ExpertSet, RewardConfig, StreamRewarder};
use cemd_tests::{binary, collect, json, noise, synthetic_batch, Process, Router};

const OBS: usize = 5;
const ACT: usize = 1;
const HORIZON: usize = 100;
const SUBSAMPLE: usize = 10;

fn demos() -> Demonstrations {
    let t = 2 * HORIZON;
    Demonstrations::new(OBS, ACT, noise(1, t * OBS), noise(2, t * ACT), vec![HORIZON, t], None).unwrap()
}

fn batch(run: &str, episode: u64, first: u32, steps: usize, last: bool) -> TransitionBatch {
    synthetic_batch(run, (OBS, ACT), episode, first, steps, last)
}

struct Server {
    router: Router,
    _process: Process,
    _dir: tempfile::TempDir,
    demos: Demonstrations,
}

fn start_server(run: &str) -> Server {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demos.npz");
    let demos = demos();
    demos.write_npz(&path).unwrap();
    let router = Router::start();
    let mut args: Vec<String> = ["run", "--run", run, "--demos"].iter().map(|s| s.to_string()).collect();
    args.push(path.display().to_string());
    args.extend(["--horizon".into(), HORIZON.to_string(), "--subsample".into(), SUBSAMPLE.to_string()]);
    args.extend(router.client_flags());
    let process = Process::start(&binary("cemd-reward-server"), &args);
    router.await_alive(&format!("cemd/{run}/alive/reward-server/*"), Duration::from_secs(30));
    Server { router, _process: process, _dir: dir, demos }
}

fn rewarded(payload: &[u8]) -> Option<RewardedBatch> {
    decode::<RewardedBatch>(payload).ok()
}

#[test]
fn transitions_become_rewarded_batches_in_order_with_the_library_rewards() {
    let run = "rs-order";
    let server = start_server(run);
    let inbox = server.router.subscribe(&format!("cemd/{run}/rewarded/*"));
    let out = Outbox::declare(&server.router.session, &format!("cemd/{run}/transitions/0")).unwrap();
    let batches: Vec<TransitionBatch> = (0..4).map(|i| batch(run, 7, i * 25, 25, i == 3)).collect();
    for b in &batches {
        out.put(b).unwrap();
    }
    let got = collect(&inbox, Duration::from_secs(20), rewarded, |v| v.len() >= 4);
    assert_eq!(got.len(), 4, "expected 4 rewarded batches");
    let firsts: Vec<u32> = got.iter().map(|r| r.transitions.first_step).collect();
    assert_eq!(firsts, vec![0, 25, 50, 75]);

    // The same rewards from the library, computed here independently of the server.
    let cfg = ExpertConfig { subsample: SUBSAMPLE, ..Default::default() };
    let expert = Arc::new(ExpertSet::build(&server.demos, &cfg, 0).unwrap());
    let reward = RewardConfig { horizon: Some(HORIZON), ..Default::default() };
    let mut rewarder = StreamRewarder::new(expert, &reward).unwrap();
    for (sent, got) in batches.iter().zip(&got) {
        assert_eq!(&got.transitions, sent, "the transitions pass through unchanged");
        for i in 0..sent.steps() {
            let r = rewarder.step(sent.observation(i), sent.action(i)).unwrap();
            assert!((got.r_g[i] as f64 - r.r_g).abs() <= 1e-5 * r.r_g.abs().max(1.0), "r_g at {i}");
            assert!((got.r_ub[i] as f64 - r.r_ub).abs() <= 1e-5 * r.r_ub.abs().max(1.0), "r_ub at {i}");
            assert!(got.r_g[i] <= got.r_ub[i] + 1e-6);
        }
    }
}

#[test]
fn gaps_repeats_and_missing_starts_drop_the_episode_not_the_server() {
    let run = "rs-gaps";
    let server = start_server(run);
    let inbox = server.router.subscribe(&format!("cemd/{run}/rewarded/*"));
    let metrics = server.router.subscribe(&format!("cemd/{run}/metrics/reward-server/*"));
    let out = Outbox::declare(&server.router.session, &format!("cemd/{run}/transitions/0")).unwrap();
    // Episode 1 skips steps 10..20: its batch at 20 must not be rewarded, nor anything after.
    out.put(&batch(run, 1, 0, 10, false)).unwrap();
    out.put(&batch(run, 1, 20, 10, false)).unwrap();
    out.put(&batch(run, 1, 30, 10, true)).unwrap();
    // Episode 2 repeats its batch at 10.
    out.put(&batch(run, 2, 0, 10, false)).unwrap();
    out.put(&batch(run, 2, 10, 10, false)).unwrap();
    out.put(&batch(run, 2, 10, 10, false)).unwrap();
    // Episode 3 is first seen mid-way (its start was lost).
    out.put(&batch(run, 3, 40, 10, true)).unwrap();
    // Episode 4 is whole: the server is still rewarding.
    out.put(&batch(run, 4, 0, 10, false)).unwrap();
    out.put(&batch(run, 4, 10, 10, true)).unwrap();

    let got = collect(&inbox, Duration::from_secs(20), rewarded, |v| {
        v.iter().any(|r| r.transitions.stream.episode == 4 && r.transitions.first_step == 10)
    });
    let seen: Vec<(u64, u32)> =
        got.iter().map(|r| (r.transitions.stream.episode, r.transitions.first_step)).collect();
    assert_eq!(seen, vec![(1, 0), (2, 0), (2, 10), (4, 0), (4, 10)]);

    let record = collect(&metrics, Duration::from_secs(10), json, |v| {
        v.iter().any(|m| m["streams"]["episodes_dropped"].as_u64() == Some(3))
    });
    let last = record.last().expect("reward server metrics");
    let dropped = &last["streams"]["dropped_batches"];
    assert_eq!(last["streams"]["episodes_dropped"], 3, "{last}");
    assert_eq!(dropped["gap"], 1, "{last}");
    assert_eq!(dropped["closed_stream"], 1, "the batch after the gap is refused as closed: {last}");
    assert_eq!(dropped["repeat"], 1, "{last}");
    assert_eq!(dropped["missed_start"], 1, "{last}");
}

#[test]
fn malformed_messages_are_counted_and_dropped_while_the_run_continues() {
    let run = "rs-malformed";
    let server = start_server(run);
    let inbox = server.router.subscribe(&format!("cemd/{run}/rewarded/*"));
    let metrics = server.router.subscribe(&format!("cemd/{run}/metrics/reward-server/*"));
    let out = Outbox::declare(&server.router.session, &format!("cemd/{run}/transitions/0")).unwrap();
    let good = encode(&batch(run, 9, 0, 10, true));
    out.put_bytes(b"not a cemd message".to_vec()).unwrap();
    out.put_bytes(good[..good.len() / 2].to_vec()).unwrap();
    let mut wrong_version = good.clone();
    wrong_version[4..6].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    out.put_bytes(wrong_version).unwrap();
    let mut nan = batch(run, 8, 0, 10, true);
    nan.observations[3] = f32::NAN;
    out.put(&nan).unwrap();
    out.put_bytes(good).unwrap();

    let got = collect(&inbox, Duration::from_secs(20), rewarded, |v| !v.is_empty());
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].transitions.stream.episode, 9);
    let record = collect(&metrics, Duration::from_secs(10), json, |v| {
        v.iter().any(|m| m["received"]["malformed"].as_u64() == Some(4))
    });
    let last = record.last().expect("reward server metrics");
    assert_eq!(last["received"]["malformed"], 4, "{last}");
    assert_eq!(last["received"]["accepted"], 1, "{last}");
}

/// One `get` on the score queryable: the reply's JSON, or the error reply's.
fn ask_score(router: &Router, run: &str, payload: String) -> Result<serde_json::Value, serde_json::Value> {
    use zenoh::Wait;
    let replies = router
        .session
        .get(format!("cemd/{run}/score"))
        .payload(payload)
        .timeout(Duration::from_secs(20))
        .wait()
        .unwrap();
    let reply = replies.recv().expect("no reply from the score queryable");
    let parse = |b: Vec<u8>| serde_json::from_slice::<serde_json::Value>(&b).unwrap();
    match reply.result() {
        Ok(sample) => Ok(parse(sample.payload().to_bytes().into_owned())),
        Err(e) => Err(parse(e.payload().to_bytes().into_owned())),
    }
}

#[test]
fn the_score_queryable_scores_a_rollout_as_the_library_does_and_refuses_garbage() {
    let run = "rs-score";
    let server = start_server(run);
    let (obs, act) = (noise(11, 60 * OBS), noise(12, 60 * ACT));
    let rows = |v: &[f32], w: usize| v.chunks(w).map(<[f32]>::to_vec).collect::<Vec<_>>();
    let query = serde_json::json!({"observations": rows(&obs, OBS), "actions": rows(&act, ACT)});
    let got = ask_score(&server.router, run, query.to_string()).expect("an error reply to a good query");

    // The library's score of the same episode, against the expert set the server was started with.
    let config = cemd_reward_server::ScoreConfig {
        expert: ExpertConfig { subsample: SUBSAMPLE, ..Default::default() },
        reward: RewardConfig { horizon: Some(HORIZON), ..Default::default() },
        seed: 0,
    };
    let rollout = Demonstrations::new(OBS, ACT, obs, act, vec![60], None).unwrap();
    let want = cemd_reward_server::score(&server.demos, &rollout, &config).unwrap();
    let floats = |key: &str| -> Vec<f64> {
        got[key].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
    };
    // Equal up to JSON's decimal round trip (serde_json parses the last bit approximately).
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1.0);
    let same = |got: Vec<f64>, want: &[f64]| {
        got.len() == want.len() && got.iter().zip(want).all(|(a, b)| close(*a, *b))
    };
    assert!(same(floats("r_g"), &want.r_g), "r_g: {got}");
    assert!(same(floats("greedy_cost"), &want.greedy_cost), "greedy_cost: {got}");
    assert!(same(floats("lb_cost"), &want.lb_cost), "lb_cost: {got}");
    assert!(close(got["emd_exact"].as_f64().unwrap(), want.emd_exact), "{got}");
    assert!(want.emd_exact > 0.0, "{want:?}");
    assert_eq!(got["expert"]["subsample"], SUBSAMPLE as u64, "{got}");

    // Garbage and a rollout longer than T get error replies naming the problem; the server goes on.
    let garbage = ask_score(&server.router, run, "{\"observations\": 3}".into()).unwrap_err();
    assert!(garbage["error"].as_str().unwrap().contains("not a score query"), "{garbage}");
    let long = serde_json::json!({"observations": vec![vec![0.0; OBS]; HORIZON + 1], "actions": vec![vec![0.0; ACT]; HORIZON + 1]});
    let too_long = ask_score(&server.router, run, long.to_string()).unwrap_err();
    assert!(too_long["error"].as_str().unwrap().contains("horizon"), "{too_long}");
    let again = ask_score(&server.router, run, query.to_string()).unwrap();
    assert_eq!(again["emd_exact"], got["emd_exact"]);
}
