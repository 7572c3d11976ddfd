//! When the run does what: its clock (env steps learned from, or BC's updates), the plan of
//! evaluations, the version of the broadcast policy and the best evaluation so far. With the
//! intake's counters, this is what a checkpoint's progress records of the loop.

use std::time::Instant;

use crate::evaluation::EvalReport;
use crate::resume::{Best, Progress};
use crate::LearnerConfig;

/// The run's clock and its end. BC takes no environment step: its clock is its updates (the
/// evaluation schedule and the end count `bc.updates`).
#[derive(Debug, Clone, Copy)]
pub(super) struct Clock {
    /// No actor feeds the run (BC).
    pub offline: bool,
    /// Where the clock ends: `total_env_steps`, or BC's `bc.updates`.
    pub total: u64,
}

impl Clock {
    pub fn of(learner: &LearnerConfig, total_env_steps: u64) -> Self {
        let offline = learner.effective_variant().is_offline();
        Clock { offline, total: if offline { learner.bc.updates } else { total_env_steps } }
    }

    /// The clock's reading: env steps learned from (BC: updates made).
    pub fn now(&self, env_steps: u64, updates: u64) -> u64 {
        if self.offline {
            updates
        } else {
            env_steps
        }
    }
}

/// Wall seconds the run has spent, across its earlier lives.
pub(super) struct WallClock {
    started: Instant,
    earlier_s: f64,
}

impl WallClock {
    pub fn start(progress: Option<&Progress>) -> Self {
        WallClock { started: Instant::now(), earlier_s: progress.map_or(0.0, |p| p.wall_s) }
    }

    pub fn seconds(&self) -> f64 {
        self.earlier_s + self.started.elapsed().as_secs_f64()
    }
}

/// The loop's own state beyond learner, replay and intake: what a checkpoint's progress records.
pub(super) struct Schedule {
    /// The version of the last broadcast policy (its update count).
    pub version: u64,
    /// The env-step count of the next planned evaluation.
    pub next_eval: u64,
    pub last_eval_at: Option<u64>,
    pub last_eval: Option<EvalReport>,
    pub best: Option<Best>,
}

impl Schedule {
    /// A fresh run's schedule, or a resumed one's where its checkpoint left it.
    pub fn start(progress: Option<&Progress>, eval_every: u64) -> Self {
        match progress {
            Some(p) => Schedule {
                version: p.policy_version,
                next_eval: p.next_eval,
                last_eval_at: p.last_eval_at,
                last_eval: p.last_eval.clone(),
                best: p.best.clone(),
            },
            None => Schedule {
                version: 0,
                next_eval: eval_every,
                last_eval_at: None,
                last_eval: None,
                best: None,
            },
        }
    }

    /// Whether update `updates` is one to broadcast: the first, then every `every`. The version is
    /// the update count, so it keeps increasing across a --resume and actors (which only take
    /// newer versions) follow a resumed learner.
    pub fn broadcast_due(&self, updates: u64, every: u64) -> bool {
        self.version == 0 || updates.is_multiple_of(every)
    }

    /// The env-step count to log an evaluation at, when one is to be made at clock `now`, and the
    /// plan moved past it. Due once the updates owed to `next_eval` env steps are made
    /// (`owed_updates_made`), so every evaluation point sits at the same (env steps, updates)
    /// however fast the actors run; and once more at the end (`finished`) unless the last one
    /// already stands there.
    pub fn take_due(
        &mut self,
        now: u64,
        finished: bool,
        eval_every: u64,
        owed_updates_made: impl FnOnce(u64) -> bool,
    ) -> Option<u64> {
        let due = now >= self.next_eval && owed_updates_made(self.next_eval);
        let evaluated_here = self.last_eval_at == Some(now);
        if !(due || (finished && !evaluated_here)) {
            return None;
        }
        self.last_eval_at = Some(now);
        // A planned evaluation is logged at its planned env-step count: the policy has made
        // exactly the updates owed to it, whatever the actors delivered meanwhile (up to the
        // rate limiter's slack more; `replay_size` shows it), so every run and every resumed
        // run logs the same x values. The last one is logged where the run ended.
        let logged_at = if due { self.next_eval } else { now };
        self.next_eval = if due { self.next_eval + eval_every } else { logged_at + eval_every };
        Some(logged_at)
    }
}
