//! The paper's baselines beside the CEMD losses, on the same TD3 learner. What differs between
//! methods is where a minibatch's rows and rewards come from, and for BC the objective: each method
//! is one module, and [`Method`] is the only place the learner asks which one it runs.
//!
//! | variant | minibatch | reward | objective |
//! |---|---|---|---|
//! | `cemd1`..`cemd4`, `custom` (and `td3`) | uniform agent replay | stored `r_g` (the env's for `td3`) | TD3 + CEMD terms |
//! | `sqil` ([`sqil`]) | half agent, half expert | 0 agent, 1 expert | TD3 |
//! | `adril`, `adril-balanced` ([`adril`]) | agent and expert pooled (or half each) | by tag and iteration | TD3 |
//! | `dac` ([`dac`]) | agent replay with absorbing states | discriminator logit | TD3 (masked target), discriminator |
//! | `bc`, `bc-full` ([`bc`]) | expert pairs | none | regression of the actor |
//! | `constant` ([`constant`]) | uniform agent replay | `constant_reward` at every step | TD3 |
//! | `iq-learn` ([`iq_learn`], SAC only) | agent rows, then as many expert rows | none | IQ-Learn's inverse soft-Q critic, SAC's actor |
//!
//! A CEMD run can also start from PWIL's expert prefill ([`prefill`], `expert_prefill`): the
//! replay holds expert transitions at reward `alpha` before the agent's first step.
//!
//! The expert's transitions ([`expert`]) are the steps the reward server's expert set holds, so
//! every method imitates the same demonstrations.

pub mod adril;
pub mod bc;
pub mod constant;
pub mod dac;
pub mod discriminator;
pub mod expert;
pub mod iq_learn;
pub mod prefill;
pub mod sqil;

use rand_chacha::ChaCha8Rng;

use crate::config::{LearnerConfig, RewardSource, Variant};
use crate::replay::{Batch, ReplayBuffer, RewardField};
use crate::LearnerError;
use expert::ExpertTransitions;

/// What an update optimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Objective {
    /// A TD3 update (critic step; actor and targets every `policy_delay`) on the minibatch.
    Td3,
    /// A supervised step of the actor on expert pairs (BC).
    Regression,
}

/// The method a learner runs, resolved from its config.
#[derive(Debug, Clone, PartialEq)]
pub enum Method {
    /// Uniform agent replay with the stored reward: the paper's learner (and plain TD3).
    Replay {
        field: RewardField,
    },
    Sqil,
    Adril {
        config: adril::AdrilConfig,
        balanced: bool,
    },
    /// Its discriminator lives in the learner (`crate::Learner`), which updates it before each
    /// TD3 update and relabels the minibatch with it.
    Dac,
    Bc,
    Constant {
        reward: f32,
    },
    IqLearn {
        config: iq_learn::IqLearnConfig,
    },
}

/// The demonstration steps `variant` learns from: the expert set's (the reward server's atoms,
/// 5 x 50 by default) for every baseline, but every step of every episode for BC-full and every
/// step of the expert set's episodes for IQ-Learn.
pub fn expert_selection(
    variant: Variant,
    demos: &cemd_proto::demos::Demonstrations,
    set: &cemd_reward_server::ExpertSet,
    subsample: usize,
) -> expert::Selection {
    match variant {
        Variant::BcFull => expert::Selection::all(demos),
        Variant::IqLearn => expert::Selection::episodes_of_expert_set(set),
        _ => expert::Selection::of_expert_set(set, subsample),
    }
}

impl Method {
    pub fn of(cfg: &LearnerConfig) -> Method {
        match (cfg.reward_source, cfg.effective_variant()) {
            (RewardSource::Env, _) => Method::Replay { field: RewardField::Env },
            (_, Variant::Sqil) => Method::Sqil,
            (_, Variant::Adril) => Method::Adril { config: cfg.adril.clone(), balanced: false },
            (_, Variant::AdrilBalanced) => Method::Adril { config: cfg.adril.clone(), balanced: true },
            (_, Variant::Bc | Variant::BcFull) => Method::Bc,
            (_, Variant::Dac) => Method::Dac,
            (_, Variant::Constant) => Method::Constant { reward: cfg.constant_reward },
            (_, Variant::IqLearn) => Method::IqLearn { config: cfg.iq_learn.clone() },
            (_, Variant::Cemd1 | Variant::Cemd2 | Variant::Cemd3 | Variant::Cemd4 | Variant::Custom) => {
                Method::Replay { field: RewardField::Greedy }
            }
        }
    }

    pub fn objective(&self) -> Objective {
        match self {
            Method::Bc => Objective::Regression,
            _ => Objective::Td3,
        }
    }

    /// Whether its minibatches need the expert's transitions ([`crate::Learner::set_expert_transitions`]).
    pub fn needs_expert(&self) -> bool {
        !matches!(self, Method::Replay { .. } | Method::Constant { .. })
    }

    /// Extra observation dimensions the networks see (DAC's absorbing-state indicator).
    pub fn extra_obs_dims(&self) -> usize {
        match self {
            Method::Dac => 1,
            _ => 0,
        }
    }

    /// Draws one TD3 minibatch of `size` rows into `batch`; `n_step` (the CEMD lower bound's
    /// horizon and discount) only for the replay method, the only one with that term.
    pub fn sample(
        &self,
        replay: &ReplayBuffer,
        expert: Option<&ExpertTransitions>,
        rng: &mut ChaCha8Rng,
        size: usize,
        n_step: Option<(usize, f32)>,
        batch: &mut Batch,
    ) -> Result<(), LearnerError> {
        let expert = || {
            expert.ok_or_else(|| {
                LearnerError::Method(
                    "this method needs the expert's transitions (set the demonstrations)".into(),
                )
            })
        };
        match self {
            Method::Replay { field } => Ok(replay.sample_into(rng, size, *field, n_step, batch)?),
            Method::Sqil => sqil::sample(replay, expert()?, rng, size, batch),
            Method::Adril { config, balanced } => {
                adril::sample(replay, expert()?, config, *balanced, rng, size, batch)
            }
            Method::Dac => dac::sample(replay, rng, size, batch),
            Method::Constant { reward } => constant::sample(replay, *reward, rng, size, batch),
            Method::IqLearn { .. } => iq_learn::sample(replay, expert()?, rng, size, batch),
            Method::Bc => Err(LearnerError::Method("BC draws expert pairs, not TD3 minibatches".into())),
        }
    }
}
