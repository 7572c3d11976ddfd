//! What a receiver does with bytes it did not make, one call per decoder, for the fuzz targets
//! (`fuzz/`) and the garbage tests (`tests/tests/garbage.rs`), which feed them arbitrary bytes.
//!
//! Each call decodes the bytes as the receiving component does and, where that succeeds, goes on
//! to use the value as the component would (plausibility rules, accessors, the policy's forward
//! pass), and checks that it re-encodes to itself. None may panic whatever the bytes: a refusal is
//! a typed error, returned.

use std::io::Cursor;

use crate::demos::{Demonstrations, DemosError};
use crate::messages::{Pace, PolicyWeights, RewardedBatch, TransitionBatch};
use crate::plausible::{check_continues, check_policy_version, Plausibility, PlausibilityConfig};
use crate::policy::{PolicyError, PolicyNet};
use crate::wire::{decode, encode, DecodeError, Message};

/// A decoded message encodes to bytes that decode to the same message.
fn round_trip<M: Message + PartialEq + std::fmt::Debug>(message: &M) {
    let again = decode::<M>(&encode(message)).expect("a decoded message re-encodes to a valid one");
    assert_eq!(&again, message, "a decoded message re-encodes to itself");
}

/// The rules the learner and reward server apply, for a task with `act_dim` actions in [-1, 1].
fn rules(act_dim: usize) -> Plausibility {
    let (low, high) = (vec![-1.0; act_dim], vec![1.0; act_dim]);
    Plausibility::new(PlausibilityConfig::default())
        .with_action_bounds(&low, &high)
        .with_horizon(1000)
        .with_reward_scale(5.0)
}

fn use_transitions(batch: &TransitionBatch) {
    let _ = rules(batch.act_dim as usize).check_transitions(batch);
    let _ = check_continues(None, batch);
    let _ = check_continues(Some(batch.next_step()), batch);
    for i in 0..batch.steps() {
        let _ = (batch.observation(i), batch.action(i), batch.next_observation(i));
    }
    let _ = (batch.ends_episode(), batch.next_step());
}

/// The transitions an actor publishes, as the reward server (and the learner, for env rewards)
/// takes them.
pub fn transition_batch(bytes: &[u8]) -> Result<(), DecodeError> {
    let batch = decode::<TransitionBatch>(bytes)?;
    use_transitions(&batch);
    round_trip(&batch);
    Ok(())
}

/// A rewarded batch, as the learner takes it.
pub fn rewarded_batch(bytes: &[u8]) -> Result<(), DecodeError> {
    let rewarded = decode::<RewardedBatch>(bytes)?;
    use_transitions(&rewarded.transitions);
    let _ = rules(rewarded.transitions.act_dim as usize).check_rewards(&rewarded.r_g, &rewarded.r_ub);
    let _ = rewarded.expert.expect_same(&rewarded.expert);
    round_trip(&rewarded);
    Ok(())
}

/// The learner's pace, as an actor takes it.
pub fn pace(bytes: &[u8]) -> Result<(), DecodeError> {
    let pace = decode::<Pace>(bytes)?;
    for &(actor, received) in pace.received_by_actor.iter().take(16) {
        for sent in [0, received, received.saturating_add(1), u64::MAX] {
            let _ = pace.holds_back(actor, sent);
        }
        let _ = pace.received_of(actor);
    }
    let _ = pace.holds_back(u32::MAX, u64::MAX);
    round_trip(&pace);
    Ok(())
}

/// Why policy bytes were refused: the envelope, or the safetensors inside it.
#[derive(Debug, thiserror::Error)]
pub enum PolicyRefused {
    #[error(transparent)]
    Wire(#[from] DecodeError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// A policy broadcast, as an actor takes it: the envelope, the safetensors inside, the version
/// rules, and one action.
pub fn policy_weights(bytes: &[u8]) -> Result<(), PolicyRefused> {
    let weights = decode::<PolicyWeights>(bytes)?;
    let embedded = policy_safetensors(&weights.safetensors)?;
    let config = PlausibilityConfig::default();
    for held in [None, Some(0), Some(weights.version), Some(u64::MAX)] {
        let _ = check_policy_version(&config, held, &weights, embedded);
    }
    round_trip(&weights);
    Ok(())
}

/// Policy safetensors (a broadcast's payload, or `policy.safetensors` of a run), as an actor or
/// `cemd evaluate` takes them: decoded, then one action; returns the embedded version.
pub fn policy_safetensors(bytes: &[u8]) -> Result<u64, PolicyError> {
    let (net, version) = PolicyNet::from_safetensors(bytes)?;
    let spec = net.spec();
    // The forward pass costs in*out per layer: run it on networks of a size a real one has.
    let cost: usize =
        spec.layer_dims().iter().map(|(i, o)| i.saturating_mul(*o)).fold(0, usize::saturating_add);
    if cost <= 1 << 22 {
        let obs = vec![0.5; spec.obs_dim];
        let mut action = vec![0.0; spec.act_dim];
        net.act(&obs, &mut action)?;
        assert!(net.act(&obs[1..], &mut action).is_err(), "a short observation is refused");
    }
    let again = PolicyNet::from_safetensors(&net.to_safetensors(version))?;
    assert_eq!(again, (net, version), "decoded policy bytes re-encode to the same policy");
    Ok(version)
}

/// A demonstrations NPZ archive, as the reward server and learner read it.
pub fn demos_npz(bytes: &[u8]) -> Result<(), DemosError> {
    let demos = Demonstrations::<f32>::read_npz_from(Cursor::new(bytes), "<fuzz input>")?;
    for e in 0..demos.num_episodes() {
        let range = demos.episode_range(e);
        let _ = (demos.observation(range.start), demos.action(range.end - 1));
    }
    let again = Demonstrations::<f32>::read_npz_from(Cursor::new(bytes), "<fuzz input>")?;
    assert_eq!(again, demos, "reading is deterministic");
    Ok(())
}

/// An NPY member of `header` (a Python dict literal, padded as numpy pads it) and raw `data`:
/// hand-made arrays for the decoders' tests and seeds.
pub fn npy_member(header: &str, data: &[u8]) -> Vec<u8> {
    let mut header = header.to_string();
    while !(10 + header.len() + 1).is_multiple_of(64) {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.bytes());
    out.extend(data);
    out
}

/// An NPZ archive in memory holding `members` (array name, NPY bytes as [`npy_member`] makes).
pub fn npz_archive(members: &[(&str, Vec<u8>)]) -> Vec<u8> {
    let mut npz = npyz::npz::NpzWriter::new(Cursor::new(Vec::new()));
    let zip = npz.zip_writer();
    for (name, bytes) in members {
        zip.start_file(format!("{name}.npy"), Default::default()).expect("writing to memory");
        std::io::Write::write_all(zip, bytes).expect("writing to memory");
    }
    zip.finish().expect("writing to memory").into_inner()
}

/// A demonstrations archive whose `observations` header nests `{` `depth` deep: the shape of the
/// input on which the fuzzer found the NPY header parser spinning for minutes (a dict or a set to
/// try at every level). A seed for the fuzzer and the garbage tests.
pub fn npz_with_nested_header(depth: usize) -> Vec<u8> {
    let nested = format!("{}1{}", "{".repeat(depth), "}".repeat(depth));
    npz_archive(&[("observations", npy_member(&nested, &[]))])
}
