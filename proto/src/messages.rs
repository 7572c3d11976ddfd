//! The messages cemd processes exchange. Metrics are JSON (see [`metrics`]) so that Zenoh's
//! command-line tools show them readably; everything else travels in the [`crate::wire`] envelope.

use serde::{Deserialize, Serialize};

use crate::expert_fingerprint::ExpertFingerprint;
use crate::wire::{check_finite, check_len, DecodeError, Message, MessageKind};

/// Most steps one batch may carry (an episode of the longest horizon, with room to spare).
pub const MAX_BATCH_STEPS: usize = 100_000;
/// Widest observation or action accepted.
pub const MAX_DIM: usize = 4096;

/// Which episode a batch belongs to. `incarnation` distinguishes restarts of the same actor id, so a
/// restarted actor's episode 0 is a new stream rather than a repeat of the old one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct StreamId {
    pub actor: u32,
    pub incarnation: u64,
    pub episode: u64,
}

/// Consecutive steps of one episode, as an actor observed them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransitionBatch {
    pub run: String,
    pub stream: StreamId,
    /// Index within the episode of the first step in this batch.
    pub first_step: u32,
    /// Version of the policy that chose these actions (0: uniform random warm-up).
    pub policy_version: u64,
    pub obs_dim: u32,
    pub act_dim: u32,
    /// Row-major `[steps, obs_dim]`.
    pub observations: Vec<f32>,
    /// Row-major `[steps, act_dim]`.
    pub actions: Vec<f32>,
    /// Row-major `[steps, obs_dim]`.
    pub next_observations: Vec<f32>,
    pub env_rewards: Vec<f32>,
    /// The last step of this batch ended the episode in a terminal state.
    pub terminated: bool,
    /// The last step of this batch ended the episode by the time limit.
    pub truncated: bool,
}

impl TransitionBatch {
    pub fn steps(&self) -> usize {
        self.env_rewards.len()
    }

    /// The last step of this batch is the last of its episode.
    pub fn ends_episode(&self) -> bool {
        self.terminated || self.truncated
    }

    /// The index one past this batch's last step: where the next batch of the stream must start.
    pub fn next_step(&self) -> u64 {
        self.first_step as u64 + self.steps() as u64
    }

    pub fn observation(&self, i: usize) -> &[f32] {
        let d = self.obs_dim as usize;
        &self.observations[i * d..(i + 1) * d]
    }

    pub fn action(&self, i: usize) -> &[f32] {
        let d = self.act_dim as usize;
        &self.actions[i * d..(i + 1) * d]
    }

    pub fn next_observation(&self, i: usize) -> &[f32] {
        let d = self.obs_dim as usize;
        &self.next_observations[i * d..(i + 1) * d]
    }
}

impl Message for TransitionBatch {
    const KIND: MessageKind = MessageKind::TransitionBatch;

    fn validate(&self) -> Result<(), DecodeError> {
        crate::keys::Keys::new(&self.run)
            .map_err(|e| DecodeError::Invalid { field: "run", reason: e.to_string() })?;
        let (obs, act) = (self.obs_dim as usize, self.act_dim as usize);
        for (field, dim) in [("obs_dim", obs), ("act_dim", act)] {
            if dim == 0 || dim > MAX_DIM {
                return Err(DecodeError::Invalid { field, reason: format!("{dim} is not in 1..={MAX_DIM}") });
            }
        }
        let steps = self.steps();
        if steps == 0 || steps > MAX_BATCH_STEPS {
            return Err(DecodeError::Invalid {
                field: "env_rewards",
                reason: format!("{steps} steps is not in 1..={MAX_BATCH_STEPS}"),
            });
        }
        // Step indices are u32 along an episode: a batch that would run past u32::MAX is no
        // producer's (it would wrap in every consumer's arithmetic).
        if self.next_step() > u32::MAX as u64 {
            return Err(DecodeError::Invalid {
                field: "first_step",
                reason: format!("{} + {steps} steps runs past the last step index", self.first_step),
            });
        }
        if self.terminated && self.truncated {
            return Err(DecodeError::Invalid {
                field: "terminated",
                reason: "an episode ends either terminated or truncated, not both".into(),
            });
        }
        check_len("observations", self.observations.len(), steps * obs)?;
        check_len("actions", self.actions.len(), steps * act)?;
        check_len("next_observations", self.next_observations.len(), steps * obs)?;
        check_finite("observations", &self.observations)?;
        check_finite("actions", &self.actions)?;
        check_finite("next_observations", &self.next_observations)?;
        check_finite("env_rewards", &self.env_rewards)
    }
}

/// A transition batch with the reward server's two EMD rewards per step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardedBatch {
    pub transitions: TransitionBatch,
    /// Greedy-coupling reward per step.
    pub r_g: Vec<f32>,
    /// Upper-bound (lower-bound coupling) reward per step.
    pub r_ub: Vec<f32>,
    /// The expert set and reward mapping these rewards were computed with (the learner refuses a
    /// batch whose fingerprint is not its own).
    pub expert: ExpertFingerprint,
}

impl Message for RewardedBatch {
    const KIND: MessageKind = MessageKind::RewardedBatch;

    fn validate(&self) -> Result<(), DecodeError> {
        self.transitions.validate()?;
        let steps = self.transitions.steps();
        check_len("r_g", self.r_g.len(), steps)?;
        check_len("r_ub", self.r_ub.len(), steps)?;
        check_finite("r_g", &self.r_g)?;
        check_finite("r_ub", &self.r_ub)?;
        self.expert.validate()
    }
}

/// The learner's policy broadcast: actor weights as `cemd_proto::policy` safetensors bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyWeights {
    pub run: String,
    /// Increases with every broadcast; 0 is never broadcast (it means "random warm-up").
    pub version: u64,
    /// Learner updates made when these weights were taken.
    pub learner_step: u64,
    pub safetensors: Vec<u8>,
}

impl Message for PolicyWeights {
    const KIND: MessageKind = MessageKind::PolicyWeights;

    fn validate(&self) -> Result<(), DecodeError> {
        if self.version == 0 {
            return Err(DecodeError::Invalid { field: "version", reason: "version 0 is reserved".into() });
        }
        if self.safetensors.is_empty() {
            return Err(DecodeError::Invalid { field: "safetensors", reason: "empty".into() });
        }
        Ok(())
    }
}

/// The learner's rate-limiter credit: actors pause while the learner has received as many env steps
/// as it allows, so learning curves do not depend on how many actors run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pace {
    /// Env steps (replay-bound transitions) the learner has received from all actors.
    pub env_steps_received: u64,
    /// Env steps the learner accepts before it has caught up with its updates.
    pub env_steps_allowed: u64,
    pub learner_step: u64,
    /// Env steps received per actor id, so each actor knows how many of its own are still in flight.
    pub received_by_actor: Vec<(u32, u64)>,
}

impl Pace {
    /// Env steps the learner has received from `actor` (in its present life: a restarted learner
    /// counts afresh, which is how an actor tells that it restarted).
    pub fn received_of(&self, actor: u32) -> u64 {
        self.received_by_actor.iter().find(|(a, _)| *a == actor).map_or(0, |(_, n)| *n)
    }

    /// Whether an actor that has sent `sent` steps in total must pause: the learner's count plus
    /// this actor's steps in flight reach the allowance.
    pub fn holds_back(&self, actor: u32, sent: u64) -> bool {
        let received = self.received_of(actor);
        self.env_steps_received.saturating_add(sent.saturating_sub(received)) >= self.env_steps_allowed
    }
}

/// More actors than any run has (a bound on what one pace message may list).
pub const MAX_PACED_ACTORS: usize = 65_536;

impl Message for Pace {
    const KIND: MessageKind = MessageKind::Pace;

    /// What the learner sends: each actor once, and per-actor counts that sum to at most the total
    /// (less after a resume, whose receipts start again).
    fn validate(&self) -> Result<(), DecodeError> {
        let invalid = |reason: String| DecodeError::Invalid { field: "received_by_actor", reason };
        if self.received_by_actor.len() > MAX_PACED_ACTORS {
            return Err(invalid(format!(
                "{} actors (at most {MAX_PACED_ACTORS})",
                self.received_by_actor.len()
            )));
        }
        let mut actors: Vec<u32> = self.received_by_actor.iter().map(|(a, _)| *a).collect();
        actors.sort_unstable();
        if actors.windows(2).any(|w| w[0] == w[1]) {
            return Err(invalid("an actor is listed twice".into()));
        }
        let sum = self.received_by_actor.iter().try_fold(0u64, |acc, (_, n)| acc.checked_add(*n));
        match sum {
            Some(sum) if sum <= self.env_steps_received => Ok(()),
            _ => {
                Err(invalid(format!("the per-actor counts exceed the {} received", self.env_steps_received)))
            }
        }
    }
}

/// JSON metrics messages: an object with the component, its id and the values.
pub mod metrics {
    use serde::Serialize;

    /// Encodes a metrics record as JSON bytes `{"component":..,"id":..,..values}`.
    pub fn encode(component: crate::keys::Component, id: &str, values: &impl Serialize) -> Vec<u8> {
        let mut object = match serde_json::to_value(values) {
            Ok(serde_json::Value::Object(map)) => map,
            Ok(other) => {
                let mut map = serde_json::Map::new();
                map.insert("value".into(), other);
                map
            }
            Err(e) => {
                let mut map = serde_json::Map::new();
                map.insert("error".into(), e.to_string().into());
                map
            }
        };
        object.insert("component".into(), component.as_str().into());
        object.insert("id".into(), id.into());
        serde_json::Value::Object(object).to_string().into_bytes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expert_fingerprint::tests::fingerprint;
    use crate::wire::{decode, encode, FORMAT_VERSION};

    pub(crate) fn batch(steps: usize) -> TransitionBatch {
        TransitionBatch {
            run: "r".into(),
            stream: StreamId { actor: 1, incarnation: 9, episode: 4 },
            first_step: 10,
            policy_version: 2,
            obs_dim: 3,
            act_dim: 2,
            observations: (0..steps * 3).map(|i| i as f32).collect(),
            actions: (0..steps * 2).map(|i| -(i as f32)).collect(),
            next_observations: (0..steps * 3).map(|i| i as f32 + 0.5).collect(),
            env_rewards: vec![1.0; steps],
            terminated: false,
            truncated: true,
        }
    }

    #[test]
    fn every_message_round_trips() {
        let b = batch(5);
        assert_eq!(decode::<TransitionBatch>(&encode(&b)).unwrap(), b);
        let r =
            RewardedBatch { transitions: b, r_g: vec![0.5; 5], r_ub: vec![0.7; 5], expert: fingerprint() };
        assert_eq!(decode::<RewardedBatch>(&encode(&r)).unwrap(), r);
        let p = PolicyWeights { run: "r".into(), version: 3, learner_step: 100, safetensors: vec![1, 2, 3] };
        assert_eq!(decode::<PolicyWeights>(&encode(&p)).unwrap(), p);
        let pace = Pace {
            env_steps_received: 5,
            env_steps_allowed: 9,
            learner_step: 1,
            received_by_actor: vec![(0, 5)],
        };
        assert_eq!(decode::<Pace>(&encode(&pace)).unwrap(), pace);
        assert_eq!(b_accessors(), (vec![3.0, 4.0, 5.0], vec![-2.0, -3.0], 15));
    }

    fn b_accessors() -> (Vec<f32>, Vec<f32>, u64) {
        let b = batch(5);
        (b.observation(1).to_vec(), b.action(1).to_vec(), b.next_step())
    }

    #[test]
    fn wrong_version_kind_magic_and_truncation_are_refused() {
        let bytes = encode(&batch(4));
        let mut wrong_version = bytes.clone();
        wrong_version[4..6].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
        assert_eq!(
            decode::<TransitionBatch>(&wrong_version),
            Err(DecodeError::WrongVersion { got: FORMAT_VERSION + 1, expected: FORMAT_VERSION })
        );
        assert!(matches!(decode::<RewardedBatch>(&bytes), Err(DecodeError::WrongKind { got: 1, .. })));
        let mut bad_magic = bytes.clone();
        bad_magic[0] = b'X';
        assert_eq!(decode::<TransitionBatch>(&bad_magic), Err(DecodeError::BadMagic));
        assert_eq!(decode::<TransitionBatch>(&bytes[..3]), Err(DecodeError::TooShort { len: 3 }));
        for cut in [8, bytes.len() / 2, bytes.len() - 1] {
            assert!(
                matches!(decode::<TransitionBatch>(&bytes[..cut]), Err(DecodeError::Malformed(_))),
                "truncated at {cut} accepted"
            );
        }
        let mut trailing = bytes.clone();
        trailing.push(0);
        assert_eq!(decode::<TransitionBatch>(&trailing), Err(DecodeError::TrailingBytes(1)));
        let huge = vec![0u8; crate::wire::MAX_MESSAGE_BYTES + 1];
        assert!(matches!(decode::<TransitionBatch>(&huge), Err(DecodeError::Oversized { .. })));
    }

    #[test]
    fn wrong_dimensions_and_non_finite_numbers_are_refused() {
        let mut b = batch(4);
        b.actions.pop();
        assert!(matches!(
            decode::<TransitionBatch>(&encode(&b)),
            Err(DecodeError::Invalid { field: "actions", .. })
        ));
        let mut b = batch(4);
        b.obs_dim = 0;
        assert!(matches!(
            decode::<TransitionBatch>(&encode(&b)),
            Err(DecodeError::Invalid { field: "obs_dim", .. })
        ));
        let mut b = batch(4);
        b.next_observations[7] = f32::NAN;
        assert_eq!(
            decode::<TransitionBatch>(&encode(&b)),
            Err(DecodeError::NonFinite { field: "next_observations", index: 7 })
        );
        let mut b = batch(4);
        b.run = "a/*".into();
        assert!(matches!(
            decode::<TransitionBatch>(&encode(&b)),
            Err(DecodeError::Invalid { field: "run", .. })
        ));
        let r = RewardedBatch {
            transitions: batch(4),
            r_g: vec![0.0; 3],
            r_ub: vec![0.0; 4],
            expert: fingerprint(),
        };
        assert!(matches!(
            decode::<RewardedBatch>(&encode(&r)),
            Err(DecodeError::Invalid { field: "r_g", .. })
        ));
        let r = RewardedBatch {
            transitions: batch(4),
            r_g: vec![0.0; 4],
            r_ub: vec![f32::INFINITY; 4],
            expert: fingerprint(),
        };
        assert_eq!(
            decode::<RewardedBatch>(&encode(&r)),
            Err(DecodeError::NonFinite { field: "r_ub", index: 0 })
        );
        let p = PolicyWeights { run: "r".into(), version: 0, learner_step: 0, safetensors: vec![1] };
        assert!(decode::<PolicyWeights>(&encode(&p)).is_err());
    }

    #[test]
    fn a_rewarded_batch_carries_its_expert_fingerprint_and_older_layouts_are_refused() {
        let r = RewardedBatch {
            transitions: batch(2),
            r_g: vec![1.0; 2],
            r_ub: vec![1.0; 2],
            expert: fingerprint(),
        };
        assert_eq!(decode::<RewardedBatch>(&encode(&r)).unwrap().expert, fingerprint());
        let bad = RewardedBatch {
            expert: ExpertFingerprint { demos_sha256: "not a digest".into(), ..fingerprint() },
            ..r.clone()
        };
        assert!(matches!(
            decode::<RewardedBatch>(&encode(&bad)),
            Err(DecodeError::Invalid { field: "expert.demos_sha256", .. })
        ));
        // Format 1's rewarded batch had no fingerprint: under its own version it is refused by
        // version; relabelled as this version it does not decode (it ends early).
        #[derive(Serialize, Deserialize)]
        struct RewardedBatchV1 {
            transitions: TransitionBatch,
            r_g: Vec<f32>,
            r_ub: Vec<f32>,
        }
        impl Message for RewardedBatchV1 {
            const KIND: MessageKind = MessageKind::RewardedBatch;
            fn validate(&self) -> Result<(), DecodeError> {
                Ok(())
            }
        }
        let old = encode(&RewardedBatchV1 { transitions: r.transitions, r_g: r.r_g, r_ub: r.r_ub });
        assert!(matches!(decode::<RewardedBatch>(&old), Err(DecodeError::Malformed(_))));
        let mut as_v1 = old;
        as_v1[4..6].copy_from_slice(&1u16.to_le_bytes());
        assert_eq!(
            decode::<RewardedBatch>(&as_v1),
            Err(DecodeError::WrongVersion { got: 1, expected: FORMAT_VERSION })
        );
    }

    #[test]
    fn pace_counts_only_the_actors_own_steps_in_flight() {
        let pace = Pace {
            env_steps_received: 100,
            env_steps_allowed: 150,
            learner_step: 0,
            received_by_actor: vec![(1, 60), (2, 40)],
        };
        assert!(!pace.holds_back(1, 100), "40 in flight: 140 < 150");
        assert!(pace.holds_back(1, 110), "50 in flight: 150 >= 150");
        assert!(pace.holds_back(3, 50), "an actor the learner has not heard of has all its steps in flight");
        assert!(!pace.holds_back(2, 10), "fewer sent than received (a restart) counts as none in flight");
        let huge = Pace { env_steps_received: u64::MAX - 1, env_steps_allowed: u64::MAX, ..pace.clone() };
        assert!(huge.holds_back(3, u64::MAX), "no overflow: the sum saturates and holds the actor back");
    }

    #[test]
    fn implausible_pace_and_step_indices_are_refused() {
        let pace = Pace {
            env_steps_received: 100,
            env_steps_allowed: 150,
            learner_step: 0,
            received_by_actor: vec![],
        };
        assert!(decode::<Pace>(&encode(&pace)).is_ok());
        for bad in [vec![(1, 60), (1, 40)], vec![(1, 60), (2, 41)], vec![(1, u64::MAX), (2, 2)]] {
            let p = Pace { received_by_actor: bad.clone(), ..pace.clone() };
            let err = decode::<Pace>(&encode(&p)).unwrap_err();
            assert!(
                matches!(err, DecodeError::Invalid { field: "received_by_actor", .. }),
                "{bad:?}: {err:?}"
            );
        }
        let mut b = batch(4);
        b.first_step = u32::MAX - 2;
        assert!(matches!(
            decode::<TransitionBatch>(&encode(&b)),
            Err(DecodeError::Invalid { field: "first_step", .. })
        ));
        b.first_step = u32::MAX - 4;
        assert!(decode::<TransitionBatch>(&encode(&b)).is_ok(), "the last four step indices are fine");
    }

    #[test]
    fn metrics_are_readable_json() {
        #[derive(Serialize)]
        struct M {
            updates: u64,
        }
        let bytes = metrics::encode(crate::keys::Component::Learner, "0", &M { updates: 7 });
        let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(v["updates"], 7);
        assert_eq!(v["component"], "learner");
    }
}
