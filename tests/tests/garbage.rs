//! Garbage on the wire and on disk: every decoder fed thousands of seeded mutations of real
//! encoded bytes (the property-test version of the fuzz targets in `fuzz/`, which needs no
//! `cargo fuzz`). Zero panics; every refusal is a typed error with a message.
//!
//! Decoders: the four wire messages, policy safetensors, the demonstrations NPZ reader, learner
//! checkpoints, and the TOML configs of `cemd up` and of each component. Each is used as its
//! receiver would (see `cemd_proto::fuzzing`); decoded transition batches also go through the
//! reward server's stream table.

use std::sync::Arc;

use cemd_proto::demos::{Demonstrations, DemosProblem};
use cemd_proto::expert_fingerprint::ExpertFingerprint;
use cemd_proto::fuzzing;
use cemd_proto::messages::{Pace, PolicyWeights, RewardedBatch, TransitionBatch};
use cemd_proto::plausible::{Plausibility, PlausibilityConfig};
use cemd_proto::policy::{PolicyNet, PolicySpec};
use cemd_proto::wire::{decode, encode};
use cemd_reward_server::streams::StreamTable;
use cemd_reward_server::{ExpertConfig, ExpertSet, RewardConfig};
use cemd_tests::{fuzz, noise, synthetic_batch};

/// Mutations per decoder (the `cargo fuzz` runs of BENCHMARKS.md "Faults" go much further).
const ITERATIONS: usize = 20_000;

fn fingerprint() -> ExpertFingerprint {
    ExpertFingerprint {
        demos_sha256: "0123456789abcdef".repeat(4),
        demos_count: Some(5),
        subsample: 20,
        offsets_seed: 0,
        state_only: false,
        standardize: true,
        min_std: 0.0,
        alpha: 5.0,
        beta: 5.0,
        horizon: 1000,
        mass_epsilon: 1e-6,
    }
}

fn batches() -> Vec<TransitionBatch> {
    let mut ended = synthetic_batch("garbage", (3, 1), 2, 5, 4, true);
    ended.truncated = false;
    ended.terminated = true;
    vec![
        synthetic_batch("garbage", (3, 1), 1, 0, 5, false),
        ended,
        synthetic_batch("garbage", (17, 6), 3, 40, 2, true),
    ]
}

fn rewarded(batch: &TransitionBatch) -> RewardedBatch {
    let steps = batch.steps();
    let r_g: Vec<f32> = noise(7, steps).iter().map(|x| 2.0 + x).collect();
    let r_ub = r_g.iter().map(|r| r + 0.5).collect();
    RewardedBatch { transitions: batch.clone(), r_g, r_ub, expert: fingerprint() }
}

/// Two small policies: a symmetric box (format version 1) and an offset one (version 2).
fn policies() -> Vec<PolicyNet> {
    let net = |spec: PolicySpec, seed: u64| {
        let layers = spec
            .layer_dims()
            .iter()
            .enumerate()
            .map(|(l, &(i, o))| (noise(seed + l as u64, i * o), noise(seed + 10 + l as u64, o)))
            .collect();
        PolicyNet::from_layers(spec, layers).unwrap()
    };
    let symmetric = PolicySpec { hidden: vec![4], ..PolicySpec::new(3, 1) };
    let offset = PolicySpec {
        hidden: vec![3, 2],
        action_scale: vec![1.0, 0.5],
        action_center: vec![0.0, 1.5],
        ..PolicySpec::new(2, 2)
    };
    vec![net(symmetric, 1), net(offset, 2)]
}

fn report(name: &str, tally: &cemd_tests::FuzzTally) {
    eprintln!("{name}: {} accepted, refused {:?}", tally.accepted, tally.refused);
}

#[test]
fn wire_messages_never_panic_on_mutated_bytes() {
    let transitions: Vec<Vec<u8>> = batches().iter().map(encode).collect();
    let tally = fuzz("transition-batch", &transitions, ITERATIONS, 1, fuzzing::transition_batch);
    assert!(tally.accepted >= transitions.len(), "the seeds themselves decode");
    report("transition batches", &tally);

    let rewarded: Vec<Vec<u8>> = batches().iter().map(|b| encode(&rewarded(b))).collect();
    report("rewarded batches", &fuzz("rewarded-batch", &rewarded, ITERATIONS, 2, fuzzing::rewarded_batch));

    let paces: Vec<Vec<u8>> = [
        Pace { env_steps_received: 0, env_steps_allowed: 1500, learner_step: 0, received_by_actor: vec![] },
        Pace {
            env_steps_received: 5000,
            env_steps_allowed: 5500,
            learner_step: 4001,
            received_by_actor: vec![(0, 2600), (1, 2400)],
        },
    ]
    .iter()
    .map(encode)
    .collect();
    report("pace", &fuzz("pace", &paces, ITERATIONS, 3, fuzzing::pace));

    let weights: Vec<Vec<u8>> = policies()
        .iter()
        .enumerate()
        .map(|(i, net)| {
            let version = 100 * (i as u64 + 1);
            encode(&PolicyWeights {
                run: "garbage".into(),
                version,
                learner_step: version + 7,
                safetensors: net.to_safetensors(version),
            })
        })
        .collect();
    report("policy weights", &fuzz("policy-weights", &weights, ITERATIONS, 4, fuzzing::policy_weights));
}

#[test]
fn policy_safetensors_never_panic_on_mutated_bytes() {
    let seeds: Vec<Vec<u8>> = policies().iter().map(|n| n.to_safetensors(42)).collect();
    let tally =
        fuzz("policy-safetensors", &seeds, ITERATIONS, 5, |b| fuzzing::policy_safetensors(b).map(|_| ()));
    assert!(tally.accepted >= seeds.len());
    report("policy safetensors", &tally);
}

fn demos() -> Demonstrations {
    Demonstrations::new(3, 1, noise(1, 12 * 3), noise(2, 12), vec![5, 12], Some(noise(3, 12))).unwrap()
}

#[test]
fn the_demonstrations_reader_never_panics_on_mutated_archives() {
    let dir = tempfile::tempdir().unwrap();
    let mut seeds = Vec::new();
    let without_rewards = Demonstrations { rewards: None, ..demos() };
    for (i, d) in [demos(), without_rewards].iter().enumerate() {
        let path = dir.path().join(format!("{i}.npz"));
        d.write_npz(&path).unwrap();
        seeds.push(std::fs::read(&path).unwrap());
    }
    seeds.push(fuzzing::npz_with_nested_header(24));
    let tally = fuzz("demos-npz", &seeds, ITERATIONS / 4, 6, fuzzing::demos_npz);
    assert!(tally.accepted >= seeds.len() - 1);
    report("demos npz", &tally);
}

/// The fuzzer's hang: 24 nested `{` made the NPY header parser try 2^24 dict-or-set readings.
/// Refused by the header check before that parser runs (this test would not end otherwise).
#[test]
fn a_demonstrations_header_nested_deep_is_refused_before_parsing() {
    for depth in [3, 24, 4000] {
        let err = fuzzing::demos_npz(&fuzzing::npz_with_nested_header(depth)).unwrap_err();
        assert!(
            matches!(err.problem, DemosProblem::BadHeader { key: "observations", .. }),
            "depth {depth}: {err}"
        );
        assert!(err.to_string().contains(&format!("nest {depth} deep")), "{err}");
    }
}

#[test]
fn the_reward_servers_stream_table_takes_whatever_decodes() {
    // What the reward server does with a delivery: decode, plausibility, then its stream table.
    let expert = Arc::new(
        ExpertSet::build(&demos(), &ExpertConfig { subsample: 2, ..Default::default() }, 0).unwrap(),
    );
    let reward = RewardConfig { horizon: Some(100), ..Default::default() };
    let table = std::cell::RefCell::new(StreamTable::new(expert, reward, fingerprint()).unwrap());
    let rules = Plausibility::new(PlausibilityConfig::default())
        .with_action_bounds(&[-1.0], &[1.0])
        .with_horizon(100);
    let mut episode = batches()[0].clone();
    let seeds: Vec<Vec<u8>> = (0..4)
        .map(|i| {
            episode.first_step = 5 * i;
            episode.truncated = i == 3;
            encode(&episode)
        })
        .collect();
    let tally = fuzz("stream-table", &seeds, ITERATIONS, 7, |bytes| -> Result<(), String> {
        let batch = decode::<TransitionBatch>(bytes).map_err(|e| e.to_string())?;
        rules.check_transitions(&batch).map_err(|e| e.to_string())?;
        let mut table = table.borrow_mut();
        let stream = batch.stream;
        if table.offer(batch).is_err() {
            table.drop_failed(stream);
        }
        table.expire_idle(std::time::Duration::from_secs(3600));
        Ok(())
    });
    report("stream table", &tally);
    let stats = table.borrow().stats().clone();
    assert!(stats.rewarded_batches >= 1, "{stats:?}");
}

/// A tiny learner's checkpoint files: (state.json, networks.safetensors).
fn checkpoint_files(dir: &std::path::Path) -> (Vec<u8>, Vec<u8>) {
    let cfg = cemd_learner::LearnerConfig {
        actor_hidden: vec![4],
        critic_hidden: vec![5],
        batch_size: 8,
        ..Default::default()
    };
    let learner = cemd_learner::Learner::new(&cfg, 3, 1).unwrap();
    learner.save_checkpoint(dir).unwrap();
    (std::fs::read(dir.join("state.json")).unwrap(), std::fs::read(dir.join("networks.safetensors")).unwrap())
}

fn load_checkpoint(dir: &std::path::Path, state: &[u8], networks: &[u8]) -> Result<(), String> {
    std::fs::write(dir.join("state.json"), state).unwrap();
    std::fs::write(dir.join("networks.safetensors"), networks).unwrap();
    cemd_learner::Learner::load_checkpoint(dir).map(|_| ()).map_err(|e| e.to_string())
}

#[test]
fn learner_checkpoints_never_panic_on_mutated_files() {
    let dir = tempfile::tempdir().unwrap();
    let (state, networks) = checkpoint_files(dir.path());
    assert_eq!(load_checkpoint(dir.path(), &state, &networks), Ok(()));
    let work = tempfile::tempdir().unwrap();
    let states = fuzz("checkpoint-state", std::slice::from_ref(&state), 1000, 8, |s| {
        load_checkpoint(work.path(), s, &networks)
    });
    report("checkpoint state.json", &states);
    let nets = fuzz("checkpoint-networks", std::slice::from_ref(&networks), 1000, 9, |n| {
        load_checkpoint(work.path(), &state, n)
    });
    report("checkpoint networks", &nets);
}

#[test]
fn a_checkpoint_naming_networks_larger_than_its_file_is_refused_before_allocating_them() {
    let dir = tempfile::tempdir().unwrap();
    let (state, networks) = checkpoint_files(dir.path());
    let text = String::from_utf8(state).unwrap();
    // Before the check, each of these made the learner allocate networks of that size first
    // (terabytes: the process aborted) or overflow its size arithmetic.
    for (from, to) in [
        ("\"obs_dim\": 3", "\"obs_dim\": 1000000000000"),
        ("\"act_dim\": 1", "\"act_dim\": 18446744073709551615"),
        ("\"batch_size\": 8", "\"batch_size\": 1000000000000"),
    ] {
        assert!(text.contains(from), "{from} in {text}");
        let err = load_checkpoint(dir.path(), text.replace(from, to).as_bytes(), &networks).unwrap_err();
        assert!(err.contains("do not fit") || err.contains("beyond"), "{to}: {err}");
    }
    let huge_hidden = text.replacen(
        "\"actor_hidden\": [\n      4\n    ]",
        "\"actor_hidden\": [\n      4000000000\n    ]",
        1,
    );
    assert_ne!(huge_hidden, text, "the actor_hidden entry of {text}");
    let err = load_checkpoint(dir.path(), huge_hidden.as_bytes(), &networks).unwrap_err();
    assert!(err.contains("do not fit"), "{err}");
}

/// What the launcher and each component do with a config file's text before running it.
fn use_config(text: &str) -> Result<(), String> {
    let s = |e: &dyn std::fmt::Display| e.to_string();
    if let Ok(up) = toml::from_str::<cemd::config::UpConfig>(text) {
        if let Ok(env) = cemd_actor::envs::make(&up.env) {
            let resolved = up.for_task(env.spec());
            let _ = resolved.learner_config(env.spec().horizon).check();
            let _ = resolved.server_config(env.spec().horizon).map(|c| c.plausibility_rules().map(|_| ()));
            let _ = resolved.left_to_the_task(env.spec());
        }
        return Ok(());
    }
    if let Ok(actor) = toml::from_str::<cemd_actor::service::ActorConfig>(text) {
        return actor.plausibility.validate();
    }
    if let Ok(server) = toml::from_str::<cemd_reward_server::service::ServerConfig>(text) {
        server.task_reward().map_err(|e| s(&e))?;
        return server.plausibility_rules().map(|_| ()).map_err(|e| s(&e));
    }
    let run = toml::from_str::<cemd_learner::service::RunConfig>(text).map_err(|e| s(&e))?;
    run.check().map_err(|e| s(&e))
}

#[test]
fn config_files_never_panic_when_mutated() {
    let up = cemd::config::UpConfig { demos: Some("demos.npz".into()), ..Default::default() };
    let env = cemd_actor::envs::make(&up.env).unwrap();
    let horizon = env.spec().horizon;
    let seeds: Vec<Vec<u8>> = [
        toml::to_string(&up).unwrap(),
        toml::to_string(&up.actor_config(0)).unwrap(),
        toml::to_string(&up.server_config(horizon).unwrap()).unwrap(),
        toml::to_string(&up.for_task(env.spec()).learner_config(horizon)).unwrap(),
    ]
    .into_iter()
    .map(String::into_bytes)
    .collect();
    let tally = fuzz("config-toml", &seeds, ITERATIONS / 4, 10, |bytes| match std::str::from_utf8(bytes) {
        Ok(text) => use_config(text),
        Err(e) => Err(e.to_string()),
    });
    assert!(tally.accepted >= seeds.len());
    report("config toml", &tally);
}

/// Writes the seed inputs of the fuzz targets (`fuzz/seeds/<target>/`): run with
/// `CEMD_FUZZ_SEEDS=fuzz/seeds cargo test --release --workspace --test garbage -- --ignored`.
#[test]
#[ignore = "writes fuzz/seeds; run by hand after a format change"]
fn write_fuzz_seeds() {
    let Some(root) = std::env::var_os("CEMD_FUZZ_SEEDS") else {
        panic!("set CEMD_FUZZ_SEEDS to the seeds directory (fuzz/seeds)");
    };
    let root = std::path::PathBuf::from(root);
    let dir = tempfile::tempdir().unwrap();
    let (state, networks) = checkpoint_files(dir.path());
    let mut checkpoint = (state.len() as u32).to_le_bytes().to_vec();
    checkpoint.extend(&state);
    checkpoint.extend(&networks);
    let npz = dir.path().join("demos.npz");
    demos().write_npz(&npz).unwrap();
    let up = cemd::config::UpConfig { demos: Some("demos.npz".into()), ..Default::default() };
    let policy = &policies()[1];
    let targets: Vec<(&str, Vec<Vec<u8>>)> = vec![
        ("transition_batch", batches().iter().take(2).map(encode).collect()),
        ("rewarded_batch", batches().iter().take(1).map(|b| encode(&rewarded(b))).collect()),
        (
            "pace",
            vec![encode(&Pace {
                env_steps_received: 5000,
                env_steps_allowed: 5500,
                learner_step: 4001,
                received_by_actor: vec![(0, 2600), (1, 2400)],
            })],
        ),
        (
            "policy_weights",
            vec![encode(&PolicyWeights {
                run: "garbage".into(),
                version: 100,
                learner_step: 107,
                safetensors: policy.to_safetensors(100),
            })],
        ),
        ("policy_safetensors", policies().iter().map(|n| n.to_safetensors(42)).collect()),
        ("demos_npz", vec![std::fs::read(&npz).unwrap(), fuzzing::npz_with_nested_header(24)]),
        ("checkpoint", vec![checkpoint]),
        (
            "config_toml",
            vec![
                toml::to_string(&up).unwrap().into_bytes(),
                toml::to_string(&up.actor_config(0)).unwrap().into_bytes(),
                toml::to_string(&up.server_config(250).unwrap()).unwrap().into_bytes(),
            ],
        ),
    ];
    for (target, seeds) in targets {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir).unwrap();
        for (i, seed) in seeds.iter().enumerate() {
            std::fs::write(dir.join(format!("seed-{i}")), seed).unwrap();
        }
    }
}
