//! Every hyperparameter of the learner in one documented struct (serde, so a TOML file can set it).

use serde::{Deserialize, Serialize};

/// The loss variant: presets from the paper, or free weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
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
}

/// Which reward the TD targets use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RewardSource {
    /// The EMD rewards `r_g` / `r_UB` of the reward server, weighted by the variant.
    Emd,
    /// Plain TD3 on the environment's reward (for training experts): the variant is ignored and
    /// both extra loss weights are zero.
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
    /// Replay capacity in transitions.
    pub replay_capacity: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Hidden widths of the actor (ReLU layers, tanh output).
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each of the twin critics.
    pub critic_hidden: Vec<usize>,
    /// Action bound: the actor outputs `max_action * tanh(..)`; the noise scales with it.
    pub max_action: f32,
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
    /// Std of the target policy smoothing noise, times `max_action`.
    pub policy_noise: f32,
    /// Clip of that noise, times `max_action`.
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
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            replay_capacity: 1_000_000,
            batch_size: 256,
            actor_hidden: vec![256, 256],
            critic_hidden: vec![256, 256],
            max_action: 1.0,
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

    /// The loss weights the variant and reward source resolve to (REFERENCE.md section 1 table).
    pub fn loss_weights(&self) -> LossWeights {
        let (lambda_ub, lambda_lb, n_step) = match (self.reward_source, self.variant) {
            (RewardSource::Env, _) => (0.0, 0.0, 1),
            (_, Variant::Cemd1) => (0.0, 0.0, 1),
            (_, Variant::Cemd2) => (0.3, 0.0, 1),
            (_, Variant::Cemd3) => (0.0, 0.3, 6),
            (_, Variant::Cemd4) => (0.15, 0.15, 6),
            (_, Variant::Custom) => (self.lambda_ub, self.lambda_lb, self.n_step),
        };
        LossWeights { lambda_ub, lambda_lb, n_step }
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
        let positive = [
            ("max_action", self.max_action),
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("adam_eps", self.adam_eps),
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
        Ok(())
    }
}

/// Command-line settings of the learner: an optional TOML file, then per-field overrides.
/// Flatten it into a subcommand with `#[command(flatten)]`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConfigArgs {
    /// TOML file with any [`LearnerConfig`] fields (the rest keep their defaults).
    #[arg(long = "learner-config")]
    pub config_file: Option<std::path::PathBuf>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long, value_enum)]
    pub variant: Option<Variant>,
    #[arg(long, value_enum)]
    pub reward_source: Option<RewardSource>,
    /// Weight of `L_gUB` (sets the variant to `custom`).
    #[arg(long)]
    pub lambda_ub: Option<f32>,
    /// Weight of `L_LB` (sets the variant to `custom`).
    #[arg(long)]
    pub lambda_lb: Option<f32>,
    /// Lower-bound horizon (sets the variant to `custom`).
    #[arg(long)]
    pub n_step: Option<usize>,
    #[arg(long)]
    pub batch_size: Option<usize>,
    #[arg(long)]
    pub replay_capacity: Option<usize>,
    #[arg(long)]
    pub max_action: Option<f32>,
    #[arg(long)]
    pub gamma: Option<f32>,
    #[arg(long)]
    pub actor_lr: Option<f32>,
    #[arg(long)]
    pub critic_lr: Option<f32>,
}

impl ConfigArgs {
    /// The file's config (or the defaults), with every given flag applied, validated.
    pub fn resolve(&self) -> Result<LearnerConfig, ConfigError> {
        let mut cfg = match &self.config_file {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| ConfigError::Invalid(format!("cannot read {}: {e}", path.display())))?;
                LearnerConfig::from_toml(&text)?
            }
            None => LearnerConfig::default(),
        };
        if self.lambda_ub.is_some() || self.lambda_lb.is_some() || self.n_step.is_some() {
            // Free weights start from the chosen (or configured) preset's values.
            let preset =
                LearnerConfig { variant: self.variant.unwrap_or(cfg.variant), ..cfg.clone() }.loss_weights();
            cfg.variant = Variant::Custom;
            cfg.lambda_ub = self.lambda_ub.unwrap_or(preset.lambda_ub);
            cfg.lambda_lb = self.lambda_lb.unwrap_or(preset.lambda_lb);
            cfg.n_step = self.n_step.unwrap_or(preset.n_step);
        } else if let Some(v) = self.variant {
            cfg.variant = v;
        }
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field { cfg.$field = v; } )* };
        }
        set!(seed, reward_source, batch_size, replay_capacity, max_action, gamma, actor_lr, critic_lr);
        cfg.validate()?;
        Ok(cfg)
    }
}
