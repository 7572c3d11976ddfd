//! The actor as a process: a late joiner fetches the newest policy, new versions reach it, and the
//! learner's pace message holds it back.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cemd_fabric::Outbox;
use cemd_proto::messages::{Pace, PolicyWeights, TransitionBatch};
use cemd_proto::policy::{PolicyNet, PolicySpec};
use cemd_proto::wire::{decode, encode};
use cemd_tests::{binary, collect, Process, Router};
use zenoh::Wait;

const ENV: &str = "inverted-pendulum";

fn policy(version: u64, run: &str) -> Vec<u8> {
    let spec = PolicySpec { hidden: vec![4], ..PolicySpec::new(5, 1) };
    let scale = version as f32 * 0.1;
    let net =
        PolicyNet::from_layers(spec, vec![(vec![scale; 20], vec![0.0; 4]), (vec![scale; 4], vec![0.0])])
            .unwrap();
    encode(&PolicyWeights {
        run: run.into(),
        version,
        learner_step: version * 100,
        safetensors: net.to_safetensors(version),
    })
}

fn start_actor(router: &Router, run: &str, id: u32) -> Process {
    let mut args: Vec<String> =
        ["run", "--run", run, "--id", &id.to_string(), "--env", ENV].iter().map(|s| s.to_string()).collect();
    args.extend(router.client_flags());
    Process::start(&binary("cemd-actor"), &args)
}

fn transitions(payload: &[u8]) -> Option<TransitionBatch> {
    decode::<TransitionBatch>(payload).ok()
}

#[test]
fn a_late_actor_fetches_the_newest_policy_and_follows_new_versions() {
    let run = "actor-policy";
    let router = Router::start();
    // The learner's side: a queryable serving version 1, and a pace that lets actors run.
    let latest = Arc::new(Mutex::new(policy(1, run)));
    let served = latest.clone();
    let key = format!("cemd/{run}/policy");
    let reply_key = key.clone();
    let _queryable = router
        .session
        .declare_queryable(&key)
        .callback(move |q| {
            let bytes = served.lock().unwrap().clone();
            let _ = q.reply(reply_key.clone(), bytes).wait();
        })
        .wait()
        .unwrap();
    let pace = Outbox::declare(&router.session, &format!("cemd/{run}/pace")).unwrap();
    let policy_out = Outbox::declare(&router.session, &key).unwrap();
    let inbox = router.subscribe(&format!("cemd/{run}/transitions/*"));
    let mut actor = start_actor(&router, run, 3);
    router.await_alive(&format!("cemd/{run}/alive/actor/3"), Duration::from_secs(30));

    let free = Pace {
        env_steps_received: 0,
        env_steps_allowed: u64::MAX / 2,
        learner_step: 0,
        received_by_actor: vec![],
    };
    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut sent_v2 = false;
    while Instant::now() < deadline {
        pace.put(&free).unwrap();
        got.extend(collect(&inbox, Duration::from_millis(100), transitions, |_| false));
        if !sent_v2 && !got.is_empty() {
            policy_out.put_bytes(policy(2, run)).unwrap();
            sent_v2 = true;
        }
        if got.iter().any(|b| b.policy_version == 2) {
            break;
        }
    }
    assert!(actor.is_running(), "actor died:\n{}", actor.output());
    assert!(!got.is_empty(), "no transitions arrived:\n{}", actor.output());
    assert_eq!(got[0].policy_version, 1, "the late joiner fetched version 1 before its first step");
    assert!(got.iter().any(|b| b.policy_version == 2), "version 2 never reached the actor");
    let versions: Vec<u64> = got.iter().map(|b| b.policy_version).collect();
    assert!(versions.windows(2).all(|w| w[0] <= w[1]), "versions went back: {versions:?}");
    assert!(got.iter().all(|b| b.stream.actor == 3 && b.obs_dim == 5 && b.act_dim == 1));
}

#[test]
fn the_pace_message_holds_actors_back() {
    let run = "actor-pace";
    let router = Router::start();
    let pace = Outbox::declare(&router.session, &format!("cemd/{run}/pace")).unwrap();
    let inbox = router.subscribe(&format!("cemd/{run}/transitions/*"));
    let mut actor = start_actor(&router, run, 0);
    router.await_alive(&format!("cemd/{run}/alive/actor/0"), Duration::from_secs(30));
    // Nothing before the first pace: the actor waits for a learner.
    let early = collect(&inbox, Duration::from_secs(1), transitions, |_| false);
    assert!(early.is_empty(), "the actor ran before any learner paced it");
    // Allow 120 steps: the actor must stop there (plus at most one batch in flight).
    let allowed =
        Pace { env_steps_received: 0, env_steps_allowed: 120, learner_step: 0, received_by_actor: vec![] };
    let mut steps = 0usize;
    for _ in 0..20 {
        pace.put(&allowed).unwrap();
        steps += collect(&inbox, Duration::from_millis(100), transitions, |_| false)
            .iter()
            .map(|b| b.steps())
            .sum::<usize>();
    }
    assert!(actor.is_running(), "actor died:\n{}", actor.output());
    assert!(steps > 0, "the actor never ran");
    assert!(steps <= 120 + 50, "the actor ran {steps} steps past an allowance of 120");
}
