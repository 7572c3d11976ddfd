//! Every hyperparameter of the learner in one documented struct (serde, so a TOML file can set it).

use cemd_proto::action_bounds::ActionBounds;
use serde::{Deserialize, Serialize};

/// The method: a CEMD loss preset from the paper, free CEMD weights, or one of the paper's
/// baselines (`crate::methods`), each of which takes its reward from its own rule instead of the
/// reward server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// `L_g` only: TD3 on the greedy-coupling reward (PWIL).
    Cemd1,
    /// `L_g + 0.3 L_gUB`.
    Cemd2,
    /// `L_g + 0.3 L_LB` with n = 6.
    Cemd3,
    /// `L_g + 0.15 L_gUB + 0.15 L_LB` with n = 6.
    Cemd4,
    /// `L_g + lambda_ub L_gUB + lambda_lb L_LB` with the config's `lambda_ub`, `lambda_lb`, `n_step`.
    Custom,
    /// Behavioural cloning on the expert set's (s, a) pairs (5 x 50 subsampled by default): no
    /// environment interaction, `crate::methods::bc`.
    Bc,
    /// Behavioural cloning on every step of the demonstrations (`expert.subsample` not applied).
    BcFull,
    /// SQIL on TD3: half agent replay with reward 0, half expert transitions with reward 1,
    /// `crate::methods::sqil`.
    Sqil,
    /// AdRIL on TD3: rewards from per-transition tags, expert transitions in the same pool,
    /// `crate::methods::adril`.
    Adril,
    /// AdRIL with SQIL's 50/50 minibatches.
    AdrilBalanced,
    /// DAC on TD3: absorbing states, reward the logit of a discriminator trained with a gradient
    /// penalty, `crate::methods::dac`.
    Dac,
    /// TD3 on a constant reward, `constant_reward` at every step, whatever the agent does
    /// (`crate::methods::constant`): no imitation at all, only survival on a robot whose episode
    /// ends when it falls. The control that tells how much of a reward's success is survival.
    Constant,
    /// IQ-Learn on SAC (`algo = "sac"`): no reward, an inverse soft-Q critic objective on agent and
    /// expert rows, `crate::methods::iq_learn`.
    IqLearn,
}

impl Variant {
    /// A CEMD loss (preset or custom): its TD rewards are the reward server's EMD rewards.
    pub fn is_cemd(self) -> bool {
        matches!(self, Variant::Cemd1 | Variant::Cemd2 | Variant::Cemd3 | Variant::Cemd4 | Variant::Custom)
    }

    /// Learns from the demonstrations alone, without any environment step (BC).
    pub fn is_offline(self) -> bool {
        matches!(self, Variant::Bc | Variant::BcFull)
    }

    /// The name in configs, plans and result directories (`cemd4`, `adril-balanced`).
    pub fn name(self) -> &'static str {
        match self {
            Variant::Cemd1 => "cemd1",
            Variant::Cemd2 => "cemd2",
            Variant::Cemd3 => "cemd3",
            Variant::Cemd4 => "cemd4",
            Variant::Custom => "custom",
            Variant::Bc => "bc",
            Variant::BcFull => "bc-full",
            Variant::Sqil => "sqil",
            Variant::Adril => "adril",
            Variant::AdrilBalanced => "adril-balanced",
            Variant::Dac => "dac",
            Variant::Constant => "constant",
            Variant::IqLearn => "iq-learn",
        }
    }
}

/// The RL base the TD updates run on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// TD3 (Fujimoto et al. 2018): a deterministic actor, target policy smoothing, delayed updates.
    #[default]
    Td3,
    /// Soft actor-critic (Haarnoja et al. 2018) with a learned temperature (`crate::sac`).
    Sac,
}

impl Algo {
    pub fn name(self) -> &'static str {
        match self {
            Algo::Td3 => "td3",
            Algo::Sac => "sac",
        }
    }
}

/// Which reward the TD targets use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RewardSource {
    /// Imitation of the demonstrations, as the variant says: the EMD rewards `r_g` / `r_UB` of the
    /// reward server for a CEMD variant, the method's own rule for a baseline (`crate::methods`).
    Emd,
    /// Plain RL (TD3 or SAC, as `algo` says) on the environment's reward (for training experts):
    /// the variant is ignored and both extra loss weights are zero.
    Env,
}

/// The resolved loss weights: `L = L_g + lambda_ub L_gUB + lambda_lb L_LB`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    pub lambda_ub: f32,
    pub lambda_lb: f32,
    /// Horizon of the lower-bound target.
    pub n_step: usize,
}

/// The learner's configuration: TD3 (sfujim defaults), the CEMD loss, replay and seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Seed of the learner's RNG (weight init, minibatch sampling, target-policy noise).
    pub seed: u64,
    /// The RL base: `td3` (the paper's) or `sac` (its own settings in `sac`).
    pub algo: Algo,
    /// Replay capacity in transitions.
    pub replay_capacity: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Hidden widths of the actor (ReLU layers, tanh output).
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each of the twin critics.
    pub critic_hidden: Vec<usize>,
    /// The task's action box (the learner service sets it from the task): a number m for
    /// `[-m, m]` in every dimension (TD3's `max_action`, the key's former name, still read), or
    /// `{ low = [..], high = [..] }` per dimension. The actor outputs `center + half_range * tanh(..)`
    /// per dimension; target smoothing noise scales with each half range and is clamped to the box.
    #[serde(alias = "max_action")]
    pub action_bounds: ActionBounds,
    /// Adam learning rate of the actor.
    pub actor_lr: f32,
    /// Adam learning rate of the critics.
    pub critic_lr: f32,
    /// Adam first-moment decay.
    pub adam_beta1: f32,
    /// Adam second-moment decay.
    pub adam_beta2: f32,
    /// Adam epsilon (PyTorch's placement: added to the bias-corrected sqrt of the second moment).
    pub adam_eps: f32,
    /// Discount.
    pub gamma: f32,
    /// Polyak rate of the target networks.
    pub tau: f32,
    /// Std of the target policy smoothing noise, times each action dimension's half range.
    pub policy_noise: f32,
    /// Clip of that noise, times each action dimension's half range.
    pub noise_clip: f32,
    /// Actor and target updates happen every `policy_delay` critic updates.
    pub policy_delay: u64,
    /// Which reward the TD targets use.
    pub reward_source: RewardSource,
    /// Loss preset, or `custom` for the three fields below.
    pub variant: Variant,
    /// Weight of `L_gUB` (variant `custom` only).
    pub lambda_ub: f32,
    /// Weight of `L_LB` (variant `custom` only).
    pub lambda_lb: f32,
    /// Horizon of the lower-bound target (variant `custom` only).
    pub n_step: usize,
    /// An update whose critic loss, or actor loss in magnitude, is not finite or above this is
    /// skipped and counted (`skipped_updates`), leaving weights and Adam moments as they were
    /// (default 1e10). Healthy training stays many orders below: the benchmark runs' critic losses
    /// average under 20 and their actor losses under 500 in magnitude.
    pub max_loss: f32,
    /// Likewise for the gradient norm of a step, over all parameters of its networks (default 1e10).
    pub max_grad_norm: f32,
    /// This many skipped updates in a row stop the learner with an error (default 100): the
    /// weights would never move again, and the last checkpoint holds the last good ones.
    pub max_skipped_in_a_row: u64,
    /// The TD reward of every step for variant `constant` (default 5, PWIL's alpha: the most the
    /// EMD reward pays).
    pub constant_reward: f32,
    /// `L_g`'s TD target from `td_n_step`-step returns along the stored trajectory (PWIL's D4PG
    /// learns from 5-step returns) instead of TD3's one-step target; 1 (the default): one step.
    /// The walk is the lower bound's (`crate::replay::ReplayBuffer::n_step`): it stops at a terminal
    /// and where the trajectory's stored steps end. With `L_LB` on, it must equal its `n_step`.
    pub td_n_step: usize,
    /// PWIL's expert prefill (`crate::methods::prefill`; PWIL: 50000): a fresh CEMD run starts
    /// with this many of the expert set's transitions in replay, at reward `alpha`, before the
    /// agent's first step. 0 (the default, the paper's learner): an empty replay. Not env steps.
    pub expert_prefill: usize,
    /// Behavioural cloning (variants `bc`, `bc-full`).
    pub bc: crate::methods::bc::BcConfig,
    /// AdRIL (variants `adril`, `adril-balanced`).
    pub adril: crate::methods::adril::AdrilConfig,
    /// DAC (variant `dac`).
    pub dac: crate::methods::dac::DacConfig,
    /// SAC (`algo = "sac"`).
    pub sac: crate::sac::SacConfig,
    /// IQ-Learn (variant `iq-learn`): its regulariser, value term, actor learning rate and fixed
    /// temperature, which replace SAC's own.
    pub iq_learn: crate::methods::iq_learn::IqLearnConfig,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            algo: Algo::Td3,
            replay_capacity: 1_000_000,
            batch_size: 256,
            actor_hidden: vec![256, 256],
            critic_hidden: vec![256, 256],
            action_bounds: ActionBounds::Symmetric(1.0),
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            reward_source: RewardSource::Emd,
            variant: Variant::Cemd4,
            lambda_ub: 0.0,
            lambda_lb: 0.0,
            n_step: 6,
            max_loss: 1e10,
            max_grad_norm: 1e10,
            max_skipped_in_a_row: 100,
            constant_reward: 5.0,
            td_n_step: 1,
            expert_prefill: 0,
            bc: Default::default(),
            adril: Default::default(),
            dac: Default::default(),
            sac: Default::default(),
            iq_learn: Default::default(),
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("invalid learner config: {0}")]
    Invalid(String),
    #[error("cannot parse learner config TOML: {0}")]
    Toml(#[from] toml::de::Error),
}

impl LearnerConfig {
    /// Parses a TOML document; absent keys keep their defaults.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The TD rewards are the reward server's (a CEMD variant on the `emd` source): the learner
    /// takes rewarded batches and a reward server must run. Otherwise it takes the actors' plain
    /// transitions (an expert's env reward, or a baseline's own reward rule).
    pub fn uses_reward_server(&self) -> bool {
        self.reward_source == RewardSource::Emd && self.variant.is_cemd()
    }

    /// The method that draws minibatches and sets their rewards (`crate::methods`): the variant,
    /// unless the reward source is the environment's (then plain TD3, whatever the variant).
    pub fn effective_variant(&self) -> Variant {
        match self.reward_source {
            RewardSource::Env => Variant::Cemd1,
            RewardSource::Emd => self.variant,
        }
    }

    /// The name of what this config trains: `td3` or `sac` on the env's reward, else the variant's.
    pub fn method_name(&self) -> &'static str {
        match self.reward_source {
            RewardSource::Env => self.algo.name(),
            RewardSource::Emd => self.variant.name(),
        }
    }

    /// The loss weights the variant and reward source resolve to (REFERENCE.md section 1 table);
    /// a baseline's TD3 loss is `L_g` alone on the method's reward.
    pub fn loss_weights(&self) -> LossWeights {
        let (lambda_ub, lambda_lb, n_step) = match (self.reward_source, self.variant) {
            (RewardSource::Env, _) => (0.0, 0.0, 1),
            (_, Variant::Cemd1) => (0.0, 0.0, 1),
            (_, Variant::Cemd2) => (0.3, 0.0, 1),
            (_, Variant::Cemd3) => (0.0, 0.3, 6),
            (_, Variant::Cemd4) => (0.15, 0.15, 6),
            (_, Variant::Custom) => (self.lambda_ub, self.lambda_lb, self.n_step),
            (
                _,
                Variant::Bc
                | Variant::BcFull
                | Variant::Sqil
                | Variant::Adril
                | Variant::AdrilBalanced
                | Variant::Dac
                | Variant::Constant
                | Variant::IqLearn,
            ) => (0.0, 0.0, 1),
        };
        LossWeights { lambda_ub, lambda_lb, n_step }
    }

    /// The trajectory walk an update needs, `(n, gamma)`: the lower bound's, or `L_g`'s n-step
    /// target's; `None` when both are one-step.
    pub fn n_step_walk(&self) -> Option<(usize, f32)> {
        let w = self.loss_weights();
        if w.lambda_lb > 0.0 {
            Some((w.n_step, self.gamma))
        } else {
            (self.td_n_step > 1).then_some((self.td_n_step, self.gamma))
        }
    }

    /// This config as a record of what a run used: `lambda_ub`, `lambda_lb` and `n_step` set to the
    /// weights its variant resolves to ([`Self::loss_weights`]). A preset ignores those keys, so the
    /// record reads back as the same run.
    pub fn recorded(&self) -> Self {
        let w = self.loss_weights();
        Self { lambda_ub: w.lambda_ub, lambda_lb: w.lambda_lb, n_step: w.n_step, ..self.clone() }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |msg: String| Err(ConfigError::Invalid(msg));
        if self.batch_size == 0 || self.replay_capacity == 0 {
            return bad("batch_size and replay_capacity must be positive".into());
        }
        if self.actor_hidden.is_empty() || self.actor_hidden.contains(&0) {
            return bad(format!(
                "actor_hidden must be non-empty positive widths, got {:?}",
                self.actor_hidden
            ));
        }
        if self.critic_hidden.is_empty() || self.critic_hidden.contains(&0) {
            return bad(format!(
                "critic_hidden must be non-empty positive widths, got {:?}",
                self.critic_hidden
            ));
        }
        if self.policy_delay == 0 {
            return bad("policy_delay must be at least 1".into());
        }
        if self.max_skipped_in_a_row == 0 {
            return bad("max_skipped_in_a_row must be at least 1".into());
        }
        let positive = [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("adam_eps", self.adam_eps),
            ("max_loss", self.max_loss),
            ("max_grad_norm", self.max_grad_norm),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} must be positive and finite, got {v}"));
            }
        }
        let unit = [
            ("adam_beta1", self.adam_beta1),
            ("adam_beta2", self.adam_beta2),
            ("gamma", self.gamma),
            ("tau", self.tau),
        ];
        for (name, v) in unit {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("{name} must lie in [0, 1], got {v}"));
            }
        }
        // The dimension is the task's (checked by `Learner::new`); here the bounds themselves.
        let dims = match &self.action_bounds {
            ActionBounds::Symmetric(_) => 1,
            ActionBounds::PerDimension { low, .. } => low.len(),
        };
        if let Err(e) = self.action_bounds.to_box(dims) {
            return bad(format!("action_bounds: {e}"));
        }
        if !(self.policy_noise >= 0.0 && self.noise_clip >= 0.0) {
            return bad("policy_noise and noise_clip must be non-negative".into());
        }
        let w = self.loss_weights();
        if !(w.lambda_ub >= 0.0 && w.lambda_lb >= 0.0 && w.lambda_ub.is_finite() && w.lambda_lb.is_finite()) {
            return bad(format!("loss weights must be non-negative, got {w:?}"));
        }
        if w.n_step == 0 {
            return bad("n_step must be at least 1".into());
        }
        if !self.constant_reward.is_finite() {
            return bad(format!("constant_reward must be finite, got {}", self.constant_reward));
        }
        if self.td_n_step == 0 {
            return bad("td_n_step must be at least 1".into());
        }
        if self.algo == Algo::Sac {
            if self.reward_source == RewardSource::Emd && self.variant.is_offline() {
                return bad(format!(
                    "`{}` trains no RL base: algo = \"sac\" does not apply",
                    self.variant.name()
                ));
            }
            self.sac.validate().map_err(ConfigError::Invalid)?;
        }
        if self.reward_source == RewardSource::Emd && self.variant == Variant::IqLearn {
            if self.algo != Algo::Sac {
                return bad("`iq-learn` runs on SAC: set learner.algo = \"sac\"".into());
            }
            self.iq_learn.validate().map_err(ConfigError::Invalid)?;
        }
        if self.td_n_step > 1 {
            if !matches!(crate::methods::Method::of(self), crate::methods::Method::Replay { .. }) {
                return bad(format!(
                    "td_n_step ({}) is for the CEMD variants and td3 (a walk along the agent's replay), not `{}`",
                    self.td_n_step,
                    self.method_name()
                ));
            }
            if w.lambda_lb > 0.0 && w.n_step != self.td_n_step {
                return bad(format!(
                    "td_n_step ({}) must equal the lower bound's n_step ({}): one walk serves both",
                    self.td_n_step, w.n_step
                ));
            }
        }
        if self.expert_prefill > 0 && !self.uses_reward_server() {
            return bad(format!(
                "expert_prefill ({}) is for the CEMD variants on the emd reward source (the baselines mix in the expert's transitions their own way), not `{}`",
                self.expert_prefill,
                self.method_name()
            ));
        }
        if self.expert_prefill >= self.replay_capacity {
            return bad(format!(
                "expert_prefill ({}) must be below replay_capacity ({}): the agent's steps need room",
                self.expert_prefill, self.replay_capacity
            ));
        }
        self.bc.validate().map_err(ConfigError::Invalid)?;
        self.adril.validate().map_err(ConfigError::Invalid)?;
        self.dac.validate().map_err(ConfigError::Invalid)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn action_bounds_read_as_the_former_max_action_or_per_dimension() {
        let former = LearnerConfig::from_toml("max_action = 2.0\n").unwrap();
        assert_eq!(former.action_bounds, ActionBounds::Symmetric(2.0), "checkpoints and configs of before");
        let per =
            LearnerConfig::from_toml("action_bounds = { low = [0.0, -3.0], high = [2.0, 1.0] }\n").unwrap();
        assert_eq!(
            per.action_bounds,
            ActionBounds::PerDimension { low: vec![0.0, -3.0], high: vec![2.0, 1.0] }
        );
        let written = toml::to_string(&per).unwrap();
        assert_eq!(LearnerConfig::from_toml(&written).unwrap(), per);
        for bad in ["max_action = 0.0\n", "action_bounds = { low = [1.0], high = [1.0] }\n"] {
            let err = LearnerConfig::from_toml(bad).unwrap_err().to_string();
            assert!(err.contains("action_bounds"), "{bad}: {err}");
        }
    }

    #[test]
    fn the_record_states_the_weights_the_variant_resolves_to_and_reads_back_the_same() {
        let cemd4 = LearnerConfig { variant: Variant::Cemd4, ..Default::default() };
        let r = cemd4.recorded();
        // REFERENCE.md section 1: CEMD-4 is L_g + 0.15 L_gUB + 0.15 L_LB, n = 6.
        assert_eq!((r.lambda_ub, r.lambda_lb, r.n_step), (0.15, 0.15, 6));
        assert_eq!(r.loss_weights(), cemd4.loss_weights());
        let back = LearnerConfig::from_toml(&toml::to_string(&r).unwrap()).unwrap();
        assert_eq!(back.loss_weights(), cemd4.loss_weights());
        let td3 = LearnerConfig { reward_source: RewardSource::Env, lambda_ub: 0.3, ..Default::default() };
        assert_eq!(td3.recorded().lambda_ub, 0.0, "an expert's TD3 has no bound term");
    }

    #[test]
    fn the_walk_is_the_lower_bounds_or_the_n_step_targets_and_bad_combinations_are_refused() {
        let cfg = |text: &str| LearnerConfig::from_toml(text);
        assert_eq!(cfg("variant = \"cemd1\"\n").unwrap().n_step_walk(), None);
        assert_eq!(cfg("variant = \"cemd1\"\ntd_n_step = 6\n").unwrap().n_step_walk(), Some((6, 0.99)));
        assert_eq!(cfg("variant = \"cemd3\"\n").unwrap().n_step_walk(), Some((6, 0.99)));
        assert_eq!(cfg("variant = \"cemd3\"\ntd_n_step = 6\n").unwrap().n_step_walk(), Some((6, 0.99)));
        for (text, says) in [
            ("variant = \"cemd4\"\ntd_n_step = 5\n", "n_step (6)"),
            ("variant = \"dac\"\ntd_n_step = 5\n", "`dac`"),
            ("td_n_step = 0\n", "at least 1"),
        ] {
            let err = cfg(text).unwrap_err().to_string();
            assert!(err.contains("td_n_step") && err.contains(says), "{text}: {err}");
        }
    }

    #[test]
    fn the_expert_prefill_is_refused_where_it_has_no_meaning() {
        assert_eq!(LearnerConfig::from_toml("expert_prefill = 500\n").unwrap().expert_prefill, 500);
        for (text, names) in [
            ("expert_prefill = 500\nvariant = \"sqil\"\n", "`sqil`"),
            ("expert_prefill = 500\nreward_source = \"env\"\n", "`td3`"),
            ("expert_prefill = 500\nreplay_capacity = 500\n", "replay_capacity (500)"),
        ] {
            let err = LearnerConfig::from_toml(text).unwrap_err().to_string();
            assert!(err.contains("expert_prefill") && err.contains(names), "{text}: {err}");
        }
    }
}
