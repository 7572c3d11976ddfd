//! Reward as a service: the reward server answers queries on `cemd/<run>/score` with the score of a
//! rollout against its own expert set (the one every rewarded batch of the run was rewarded with),
//! so any tool that speaks Zenoh (zenoh-cli, Python) can score trajectories.
//!
//! The query's payload is JSON, one episode from its first step:
//!
//! ```json
//! {"observations": [[0.1, -0.2, ...], ...], "actions": [[0.5], ...]}
//! ```
//!
//! (`T` rows each, `T` at most the task's horizon). The reply is a [`ScoreReply`] in JSON: per-step
//! greedy cost, lower-bound cost, rewards `r_g` and `r_ub`, the greedy EMD and the exact EMD of the
//! episode, and the expert set's fingerprint. A query the server cannot score gets an error reply,
//! `{"error": "..."}` naming what was wrong; it never stops the server.
//!
//! ```sh
//! zenoh get -k 'cemd/RUN/score' -p "$(cat rollout.json)"
//! ```

use std::sync::Arc;

use cemd_proto::demos::Demonstrations;
use cemd_proto::expert_fingerprint::ExpertFingerprint;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::{score_with, ExpertSet, RewardConfig, ScoreReport};

/// One episode to score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScoreQuery {
    pub observations: Vec<Vec<f32>>,
    pub actions: Vec<Vec<f32>>,
}

/// What a score query gets back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreReply {
    #[serde(flatten)]
    pub score: ScoreReport,
    /// The expert set the rollout was scored against.
    pub expert: ExpertFingerprint,
}

#[derive(Debug, Error, PartialEq)]
pub enum ScoreQueryError {
    #[error("the query is not a score query (JSON {{\"observations\": [[..]], \"actions\": [[..]]}}): {0}")]
    Json(String),
    #[error("the rollout is empty")]
    Empty,
    #[error("the rollout has {observations} observation rows and {actions} action rows")]
    Rows { observations: usize, actions: usize },
    #[error("the rollout's {what} at step {step} has {got} values, the expert set's {expected}")]
    Width { what: &'static str, step: usize, got: usize, expected: usize },
    #[error("the rollout's {what} at step {step} is not finite")]
    NonFinite { what: &'static str, step: usize },
    #[error(
        "the rollout has {steps} steps, more than the horizon T = {horizon} the rewards are defined for"
    )]
    TooLong { steps: usize, horizon: usize },
    #[error("scoring failed: {0}")]
    Score(String),
}

/// Scores one query's payload against `expert` with the server's reward constants.
pub fn answer(
    expert: &Arc<ExpertSet>,
    reward: &RewardConfig,
    fingerprint: &ExpertFingerprint,
    payload: &[u8],
) -> Result<ScoreReply, ScoreQueryError> {
    let query: ScoreQuery =
        serde_json::from_slice(payload).map_err(|e| ScoreQueryError::Json(e.to_string()))?;
    let steps = query.observations.len();
    if steps == 0 {
        return Err(ScoreQueryError::Empty);
    }
    if query.actions.len() != steps {
        return Err(ScoreQueryError::Rows { observations: steps, actions: query.actions.len() });
    }
    let horizon = reward.horizon().map_err(|e| ScoreQueryError::Score(e.to_string()))?;
    if steps > horizon {
        return Err(ScoreQueryError::TooLong { steps, horizon });
    }
    let flatten = |what: &'static str, rows: &[Vec<f32>], width: usize| {
        let mut flat = Vec::with_capacity(rows.len() * width);
        for (step, row) in rows.iter().enumerate() {
            if row.len() != width {
                return Err(ScoreQueryError::Width { what, step, got: row.len(), expected: width });
            }
            if !row.iter().all(|v| v.is_finite()) {
                return Err(ScoreQueryError::NonFinite { what, step });
            }
            flat.extend_from_slice(row);
        }
        Ok(flat)
    };
    let observations = flatten("observation", &query.observations, expert.obs_dim())?;
    let actions = flatten("action", &query.actions, expert.act_dim())?;
    let rollout =
        Demonstrations::new(expert.obs_dim(), expert.act_dim(), observations, actions, vec![steps], None)
            .map_err(|e| ScoreQueryError::Score(e.to_string()))?;
    let score = score_with(expert, &rollout, reward).map_err(|e| ScoreQueryError::Score(e.to_string()))?;
    Ok(ScoreReply { score, expert: fingerprint.clone() })
}

/// The reply payload for an error.
pub fn error_json(e: &ScoreQueryError) -> Vec<u8> {
    serde_json::json!({ "error": e.to_string() }).to_string().into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{score, ExpertConfig, ScoreConfig};

    fn demos() -> Demonstrations {
        let obs: Vec<f32> = (0..40).map(|t| (t as f32 * 0.37).sin()).collect();
        let act: Vec<f32> = (0..20).map(|t| (t as f32 * 0.11).cos()).collect();
        Demonstrations::new(2, 1, obs, act, vec![20], None).unwrap()
    }

    fn config() -> ScoreConfig {
        let mut c =
            ScoreConfig { expert: ExpertConfig { subsample: 2, ..Default::default() }, ..Default::default() };
        c.reward.horizon = Some(20);
        c
    }

    fn fingerprint() -> ExpertFingerprint {
        let c = config();
        crate::fingerprint::fingerprint(b"demos", &c.expert, &c.reward, c.seed).unwrap()
    }

    #[test]
    fn a_query_scores_like_the_offline_score_command() {
        let c = config();
        let expert = Arc::new(ExpertSet::build(&demos(), &c.expert, c.seed).unwrap());
        // A rollout near the demonstration, as JSON rows.
        let rollout_obs: Vec<Vec<f32>> =
            (0..12).map(|t| vec![(t as f32 * 0.4).sin(), (t as f32 * 0.3).cos()]).collect();
        let rollout_act: Vec<Vec<f32>> = (0..12).map(|t| vec![(t as f32 * 0.1).cos()]).collect();
        let payload = serde_json::json!({"observations": rollout_obs, "actions": rollout_act}).to_string();
        let reply = answer(&expert, &c.reward, &fingerprint(), payload.as_bytes()).unwrap();
        // The same episode through the `score` command's path, from an NPZ-shaped set.
        let flat = |rows: &[Vec<f32>]| rows.iter().flatten().copied().collect::<Vec<_>>();
        let offline =
            Demonstrations::new(2, 1, flat(&rollout_obs), flat(&rollout_act), vec![12], None).unwrap();
        assert_eq!(reply.score, score(&demos(), &offline, &c).unwrap());
        assert_eq!(reply.score.r_g.len(), 12);
        let json: serde_json::Value = serde_json::from_str(&serde_json::to_string(&reply).unwrap()).unwrap();
        for key in ["greedy_cost", "lb_cost", "r_g", "r_ub", "emd_greedy", "emd_exact", "expert"] {
            assert!(json.get(key).is_some(), "{key} missing from {json}");
        }
    }

    #[test]
    fn bad_queries_get_an_error_naming_what_is_wrong() {
        let c = config();
        let expert = Arc::new(ExpertSet::build(&demos(), &c.expert, c.seed).unwrap());
        let ask = |payload: &str| answer(&expert, &c.reward, &fingerprint(), payload.as_bytes()).unwrap_err();
        assert!(matches!(ask("not json"), ScoreQueryError::Json(_)));
        assert!(matches!(ask(r#"{"observations": [], "actions": []}"#), ScoreQueryError::Empty));
        assert_eq!(
            ask(r#"{"observations": [[0, 0]], "actions": []}"#),
            ScoreQueryError::Rows { observations: 1, actions: 0 }
        );
        assert_eq!(
            ask(r#"{"observations": [[0, 0], [0]], "actions": [[0], [0]]}"#),
            ScoreQueryError::Width { what: "observation", step: 1, got: 1, expected: 2 }
        );
        assert_eq!(
            ask(r#"{"observations": [[0, 0]], "actions": [[1e39]]}"#),
            ScoreQueryError::NonFinite { what: "action", step: 0 }
        );
        let long =
            serde_json::json!({"observations": vec![[0.0f32, 0.0]; 21], "actions": vec![[0.0f32]; 21]});
        assert_eq!(ask(&long.to_string()), ScoreQueryError::TooLong { steps: 21, horizon: 20 });
        assert!(ask(r#"{"observations": [[0, 0]], "actions": [[0]], "x": 1}"#).to_string().contains("x"));
        let err: serde_json::Value = serde_json::from_slice(&error_json(&ScoreQueryError::Empty)).unwrap();
        assert_eq!(err["error"], "the rollout is empty");
    }
}
