//! Every Zenoh key expression cemd uses, built in one place so publishers and subscribers agree.
//!
//! ```text
//! cemd/<run>/transitions/<actor>            actor -> reward server
//! cemd/<run>/rewarded/<actor>               reward server -> learner
//! cemd/<run>/policy                         learner -> actors (put, and a queryable for late joiners)
//! cemd/<run>/pace                           learner -> actors (rate limiter credit)
//! cemd/<run>/metrics/<component>/<id>       everyone (JSON)
//! cemd/<run>/alive/<component>/<id>         liveliness tokens
//! ```

use thiserror::Error;

#[derive(Debug, Error, PartialEq, Eq)]
pub enum KeyError {
    #[error("{what} `{value}` is not a valid key chunk: use letters, digits, '-', '_' or '.' (non-empty)")]
    InvalidChunk { what: &'static str, value: String },
}

/// One key chunk: non-empty, no separators or wildcards, so a run id can never widen a subscription.
fn check_chunk(what: &'static str, value: &str) -> Result<(), KeyError> {
    let ok =
        !value.is_empty() && value.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(KeyError::InvalidChunk { what, value: value.to_string() })
    }
}

/// Components that publish metrics and hold liveliness tokens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Component {
    Actor,
    RewardServer,
    Learner,
    Launcher,
}

impl Component {
    pub fn as_str(self) -> &'static str {
        match self {
            Component::Actor => "actor",
            Component::RewardServer => "reward-server",
            Component::Learner => "learner",
            Component::Launcher => "launcher",
        }
    }
}

/// The key expressions of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    run: String,
}

impl Keys {
    pub fn new(run: &str) -> Result<Self, KeyError> {
        check_chunk("run id", run)?;
        Ok(Keys { run: run.to_string() })
    }

    pub fn run(&self) -> &str {
        &self.run
    }

    pub fn transitions(&self, actor: u32) -> String {
        format!("cemd/{}/transitions/{actor}", self.run)
    }

    pub fn all_transitions(&self) -> String {
        format!("cemd/{}/transitions/*", self.run)
    }

    pub fn rewarded(&self, actor: u32) -> String {
        format!("cemd/{}/rewarded/{actor}", self.run)
    }

    pub fn all_rewarded(&self) -> String {
        format!("cemd/{}/rewarded/*", self.run)
    }

    pub fn policy(&self) -> String {
        format!("cemd/{}/policy", self.run)
    }

    pub fn pace(&self) -> String {
        format!("cemd/{}/pace", self.run)
    }

    pub fn metrics(&self, component: Component, id: &str) -> Result<String, KeyError> {
        check_chunk("component id", id)?;
        Ok(format!("cemd/{}/metrics/{}/{id}", self.run, component.as_str()))
    }

    pub fn all_metrics(&self) -> String {
        format!("cemd/{}/metrics/**", self.run)
    }

    pub fn alive(&self, component: Component, id: &str) -> Result<String, KeyError> {
        check_chunk("component id", id)?;
        Ok(format!("cemd/{}/alive/{}/{id}", self.run, component.as_str()))
    }

    pub fn all_alive(&self, component: Component) -> String {
        format!("cemd/{}/alive/{}/*", self.run, component.as_str())
    }

    /// The reward server's queryable: a rollout in (JSON), its EMD score out.
    pub fn score(&self) -> String {
        format!("cemd/{}/score", self.run)
    }

    /// The actor id at the end of a `transitions/<actor>` or `rewarded/<actor>` key.
    pub fn actor_of(key: &str) -> Option<u32> {
        key.rsplit('/').next()?.parse().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_have_the_documented_shape() {
        let k = Keys::new("run-1").unwrap();
        assert_eq!(k.transitions(3), "cemd/run-1/transitions/3");
        assert_eq!(k.rewarded(0), "cemd/run-1/rewarded/0");
        assert_eq!(k.policy(), "cemd/run-1/policy");
        assert_eq!(k.metrics(Component::RewardServer, "0").unwrap(), "cemd/run-1/metrics/reward-server/0");
        assert_eq!(k.alive(Component::Actor, "7").unwrap(), "cemd/run-1/alive/actor/7");
        assert_eq!(Keys::actor_of(&k.transitions(42)), Some(42));
    }

    #[test]
    fn wildcards_and_separators_are_refused() {
        for bad in ["", "a/b", "*", "**", "a$b", "run?", "x#"] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
        let k = Keys::new("r").unwrap();
        assert!(k.metrics(Component::Learner, "a/b").is_err());
    }
}
