//! Pacing: the rate limiter between env steps and updates, seen from both sides. The learner may
//! update only as far as the env steps in replay allow; the actors are told (the [`Pace`]) how far
//! ahead of the updates they may run; and the stretches in which the learner waits for data are
//! timed ([`DataWait`]).

use std::time::{Duration, Instant};

use cemd_fabric::Outbox;
use cemd_proto::messages::Pace;

use super::intake::Intake;
use super::schedule::Clock;
use crate::data_wait::DataWait;
use crate::rate_limiter::RateLimiter;

/// How often the actors are told their credit.
const PACE_EVERY: Duration = Duration::from_millis(50);

/// The rate limiter, the actors' pace and the learner's waits for data.
pub(super) struct Pacing {
    limiter: RateLimiter,
    clock: Clock,
    /// `service.total_env_steps`: no actor is allowed past the run's end.
    total_env_steps: u64,
    out: Outbox,
    last_pace: Instant,
    data_wait: DataWait,
}

impl Pacing {
    pub fn new(limiter: RateLimiter, clock: Clock, total_env_steps: u64, out: Outbox) -> Self {
        Pacing {
            limiter,
            clock,
            total_env_steps,
            out,
            last_pace: Instant::now() - Duration::from_secs(1),
            data_wait: DataWait::default(),
        }
    }

    /// Whether the rate limiter lets the learner make an update after `env_steps` (BC, which
    /// takes no env step: always).
    pub fn may_update(&self, env_steps: u64, updates: u64) -> bool {
        self.clock.offline || self.limiter.can_update(env_steps, updates)
    }

    /// Whether the updates have caught up with the env steps (nothing more is owed to them).
    pub fn caught_up(&self, env_steps: u64, updates: u64) -> bool {
        self.clock.offline || !self.limiter.can_update(env_steps, updates)
    }

    /// Whether `updates` include every update owed to `env_steps` env steps.
    pub fn owed_updates_made(&self, env_steps: u64, updates: u64) -> bool {
        self.clock.offline || updates >= self.limiter.updates_allowed(env_steps)
    }

    /// Notes whether the learner, at a point where it `may` or may not go on, is held back for
    /// want of data. Waiting counts for an online learner past its first update and short of its
    /// end: from where it would block for data to the first point it may update again.
    pub fn note_wait(&mut self, env_steps: u64, updates: u64, may: bool) {
        let counts = !self.clock.offline && updates > 0 && env_steps < self.clock.total;
        self.data_wait.observe(counts && !may, Instant::now());
    }

    /// Tells the actors how far they may run ahead, every [`PACE_EVERY`].
    pub fn publish(&mut self, intake: &Intake, updates: u64) -> anyhow::Result<()> {
        if self.last_pace.elapsed() >= PACE_EVERY {
            let allowed = self.limiter.inserts_allowed(updates).min(self.total_env_steps);
            self.out.put(&Pace {
                env_steps_received: intake.env_steps,
                env_steps_allowed: allowed,
                learner_step: updates,
                received_by_actor: intake.by_actor.iter().map(|(a, n)| (*a, *n)).collect(),
            })?;
            self.last_pace = Instant::now();
        }
        Ok(())
    }

    /// The longest wait for data since the previous call (`longest_data_wait_s` of a row).
    pub fn take_window_wait_s(&mut self) -> f64 {
        self.data_wait.take_window_s(Instant::now())
    }

    /// The longest wait for data since the process started (the summary's).
    pub fn longest_wait_s(&self) -> f64 {
        self.data_wait.longest_s(Instant::now())
    }
}
