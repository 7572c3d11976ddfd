//! `cemd-learner run`: the networked learner. Read [`run`] top to bottom, one loop iteration:
//!
//! 1. move what arrived (rewarded batches, or plain transitions for the `env` reward source) into
//!    replay ([`intake`]);
//! 2. tell the actors how far they may run ahead ([`Pace`]: the rate limiter's credit, [`pacing`]);
//! 3. make one TD3/CEMD update if the rate limiter allows it, broadcasting weights every K updates
//!    ([`fabric`]);
//! 4. evaluate every E env steps ([`schedule`]), log a row to the run directory ([`outputs`]),
//!    checkpoint;
//! 5. stop once `total_env_steps` have been learned from (or, for an expert, once an evaluation
//!    reaches `stop_at_return`).
//!
//! BC (`crate::methods::bc`) runs the same loop without actors: no batch arrives, every iteration
//! makes one regression update, and its clock (evaluation schedule, end) counts updates up to
//! `bc.updates` instead of env steps.
//!
//! What the loop starts from ([`start`]) and what it is told ([`config`]) have their own modules.
//!
//! [`Pace`]: cemd_proto::messages::Pace

mod config;
mod fabric;
mod intake;
mod outputs;
mod pacing;
mod schedule;
mod start;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use cemd_actor::env::{Env, EnvSpec};
use cemd_fabric::{Inbox, ZenohArgs};
use zenoh::liveliness::LivelinessToken;
use zenoh::Session;

pub use config::{RunArgs, RunConfig, ServiceConfig};
pub use intake::EXPERT_SET_MISMATCH;
pub use outputs::{read_summary, selection_score, RunSummary};

use crate::evaluation::{evaluate, EvalReport, ExpertScoring};
use crate::resume::{self, Best, Progress, Restored};
use crate::{Learner, ReplayBuffer, RewardSource};
use fabric::{Broadcast, Fabric};
use intake::{Intake, ABANDONED_AFTER};
use outputs::{Outputs, Standing};
use pacing::Pacing;
use schedule::{Clock, Schedule, WallClock};
use start::{Checked, Start};

/// The target of the service's log lines, whichever of its modules writes one: the one name that
/// `RUST_LOG` filters and log readers know it by.
const LOG_TARGET: &str = "cemd_learner::service";

/// Runs the learner until `total_env_steps` are learned from, or `stop` is set.
pub fn run(config: RunConfig, zenoh: &ZenohArgs, stop: Arc<AtomicBool>) -> anyhow::Result<RunSummary> {
    // Everything that can be refused is checked before any work starts.
    let checked = start::check(config)?;
    let restored = match start::restore(&checked)? {
        Start::Fresh => None,
        Start::Resumed(r) => Some(*r),
        Start::Finished => return read_summary(&checked.config.service.run_dir),
    };
    let mut service = Service::start(checked, restored, zenoh)?;
    let finished = loop {
        if stop.load(Ordering::Relaxed) {
            tracing::info!("stop requested");
            break false;
        }
        service.take_arrivals();
        service.pace()?;
        service.learn()?;
        let finished = service.evaluate_when_due()?;
        service.publish_progress()?;
        if finished {
            break true;
        }
    };
    service.finish(finished)
}

/// A running learner service: its parts, each of which does one of the loop's duties.
struct Service {
    // The fabric's ends drop first, the liveliness token before all: whoever watches it knows
    // no batch reaches this learner any more.
    _alive: LivelinessToken,
    broadcast: Broadcast,
    inbox: Inbox,
    pacing: Pacing,
    outputs: Outputs,
    _session: Session,
    /// The config resolved for the task.
    config: RunConfig,
    spec: EnvSpec,
    eval_env: Box<dyn Env>,
    /// The true EMD of evaluation episodes, where there are demonstrations.
    scoring: Option<ExpertScoring>,
    learner: Learner,
    replay: ReplayBuffer,
    intake: Intake,
    schedule: Schedule,
    clock: Clock,
    wall: WallClock,
    /// What the inbox carries: rewarded batches for a CEMD variant, the actors' transitions
    /// otherwise.
    carried: RewardSource,
}

impl Service {
    /// Opens the run directory with the learner and replay (new, or `restored`), gives the method
    /// its expert data, declares the fabric and sets up the loop's parts where the checkpoint left
    /// them.
    fn start(checked: Checked, restored: Option<Restored>, zenoh: &ZenohArgs) -> anyhow::Result<Self> {
        let (run_dir, mut learner, mut replay, progress) =
            start::open(&checked.config, &checked.spec, restored)?;
        let fresh = progress.is_none();
        let scoring = start::expert_data(&checked, &mut learner, &mut replay, fresh)?;
        let Checked { eval_env, spec, config, keys, limiter, expert_fingerprint, .. } = checked;
        let clock = Clock::of(&config.learner, config.service.total_env_steps);
        let carried = if config.learner.uses_reward_server() { RewardSource::Emd } else { RewardSource::Env };
        let fabric = Fabric::open(zenoh, &keys, carried)?;
        // A resumed run continues every counter of its checkpoint.
        let wall = WallClock::start(progress.as_ref());
        let reward_alpha = config.learner.uses_reward_server().then_some(config.service.reward.alpha);
        let rules = intake::rules(&config.service.plausibility, &spec, reward_alpha);
        let intake = Intake::new(rules, expert_fingerprint, progress.as_ref());
        let schedule = Schedule::start(progress.as_ref(), config.service.eval_every);
        let pacing = Pacing::new(limiter, clock, config.service.total_env_steps, fabric.pace);
        let outputs =
            Outputs::new(run_dir, fabric.metrics, clock.total, intake.env_steps, learner.num_updates());
        let service = Service {
            _alive: fabric.alive,
            broadcast: fabric.broadcast,
            inbox: fabric.inbox,
            pacing,
            outputs,
            _session: fabric.session,
            config,
            spec,
            eval_env,
            scoring,
            learner,
            replay,
            intake,
            schedule,
            clock,
            wall,
            carried,
        };
        if service.schedule.version > 0 {
            // Resumed: actors (new or waiting) act with the checkpoint's policy at once.
            service.broadcast.publish(&service.learner, service.schedule.version)?;
        }
        Ok(service)
    }

    /// Step 1: moves what arrived into replay, blocking briefly only when there is nothing else to do.
    fn take_arrivals(&mut self) {
        let (env_steps, updates) = (self.intake.env_steps, self.learner.num_updates());
        let may_update = self.pacing.may_update(env_steps, updates);
        self.pacing.note_wait(env_steps, updates, may_update);
        let first = if may_update {
            self.inbox.try_recv()
        } else {
            self.inbox.recv_timeout(Duration::from_millis(20))
        };
        if let Some(d) = first {
            self.intake.take(&d, self.carried, &mut self.replay);
            while let Some(d) = self.inbox.try_recv() {
                self.intake.take(&d, self.carried, &mut self.replay);
            }
        }
        self.outputs.show_position(self.clock.now(self.intake.env_steps, self.learner.num_updates()));
    }

    /// Step 2: paces the actors.
    fn pace(&mut self) -> anyhow::Result<()> {
        self.pacing.publish(&self.intake, self.learner.num_updates())
    }

    /// Step 3: makes one update if the rate limiter allows it (BC: until its last), broadcasting the
    /// policy every `broadcast_every` updates and checkpointing every `checkpoint_every`. A
    /// skipped update (its loss exploded) changes nothing: no broadcast, no checkpoint.
    fn learn(&mut self) -> anyhow::Result<()> {
        let (env_steps, updates) = (self.intake.env_steps, self.learner.num_updates());
        let may_learn = if self.clock.offline {
            updates < self.clock.total
        } else {
            self.pacing.may_update(env_steps, updates) && !self.replay.is_empty()
        };
        self.pacing.note_wait(env_steps, updates, may_learn);
        if !(may_learn && self.learner.update(&self.replay)?) {
            return Ok(());
        }
        let updates = self.learner.num_updates();
        let service = &self.config.service;
        if self.schedule.broadcast_due(updates, service.broadcast_every) {
            self.schedule.version = updates;
            self.broadcast.publish(&self.learner, self.schedule.version)?;
        }
        if service.checkpoint_every > 0 && updates.is_multiple_of(service.checkpoint_every) {
            self.checkpoint(false)?;
        }
        Ok(())
    }

    /// Step 4: evaluates when one is due (and at the end), logs its row, keeps the best policy and
    /// checkpoints. Returns whether the run is finished: its clock at the end and the updates
    /// caught up, or an expert at `stop_at_return`.
    fn evaluate_when_due(&mut self) -> anyhow::Result<bool> {
        let (env_steps, updates) = (self.intake.env_steps, self.learner.num_updates());
        let now = self.clock.now(env_steps, updates);
        let mut finished = now >= self.clock.total && self.pacing.caught_up(env_steps, updates);
        let pacing = &self.pacing;
        let owed_updates_made = |at| pacing.owed_updates_made(at, updates);
        let Some(logged_at) =
            self.schedule.take_due(now, finished, self.config.service.eval_every, owed_updates_made)
        else {
            return Ok(finished);
        };
        let service = &self.config.service;
        let report = evaluate(
            self.eval_env.as_mut(),
            &self.learner.policy()?,
            service.eval_episodes,
            self.config.learner.seed ^ 0xE7A1,
            service.eval_noise,
            self.scoring.as_ref(),
        )?;
        let m = self.learner.metrics()?;
        let row = outputs::evaluation_row(&self.standing(logged_at), &report, &m);
        self.outputs.log(row)?;
        self.intake.forget_abandoned(ABANDONED_AFTER);
        self.outputs.plot(&format!("{} ({})", self.spec.name, self.config.service.run));
        self.outputs.show_evaluation(&report);
        self.outputs.publish(&serde_json::json!({
            "kind": "evaluation",
            "env_steps": self.intake.env_steps,
            "updates": self.learner.num_updates(),
            "eval": &report,
            "train": &m,
        }))?;
        self.keep_if_best(&report)?;
        if self.config.service.stop_at_return.is_some_and(|target| report.mean_return >= target) {
            tracing::info!(
                env_steps = self.intake.env_steps,
                mean_return = report.mean_return,
                "stop_at_return reached"
            );
            finished = true;
        }
        self.schedule.last_eval = Some(report);
        self.outputs.restart_window(self.intake.env_steps, self.learner.num_updates());
        // After every logged row, so a resume never logs a row twice nor loses one.
        if !finished {
            self.checkpoint(false)?;
        }
        Ok(finished)
    }

    /// Where the loop stands at a row logged at `logged_at`; the intake's and the data waits'
    /// windows start again here.
    fn standing(&mut self, logged_at: u64) -> Standing {
        let (env_steps, updates) = (self.intake.env_steps, self.learner.num_updates());
        let (updates_per_s, env_steps_per_s) = self.outputs.window_rates(env_steps, updates);
        let learner_cfg = &self.config.learner;
        // A baseline makes its TD rewards when it samples: what the intake saw is the env's.
        let stored_rewards_are_td =
            learner_cfg.reward_source == RewardSource::Env || learner_cfg.uses_reward_server();
        Standing {
            // BC logs its (zero) env steps; its schedule's position is the `updates` column.
            env_steps: if self.clock.offline { env_steps } else { logged_at },
            updates,
            wall_s: self.wall.seconds(),
            updates_per_s,
            env_steps_per_s,
            replay_size: self.replay.len(),
            malformed: self.intake.counters.malformed,
            implausible: self.intake.counters.implausible,
            skipped_updates: self.learner.skipped_updates(),
            longest_data_wait_s: self.pacing.take_window_wait_s(),
            reward_scale: self.intake.take_reward_scale().filter(|_| stored_rewards_are_td),
            train_return: self.intake.take_train_return(),
        }
    }

    /// Writes `best_policy.safetensors` when `report` beats the best so far by the run's
    /// [`selection_score`].
    fn keep_if_best(&mut self, report: &EvalReport) -> anyhow::Result<()> {
        let score = selection_score(self.config.learner.reward_source, report);
        if let Some(score) = score.filter(|s| self.schedule.best.as_ref().is_none_or(|b| *s > b.score)) {
            self.outputs.run_dir.write_file(
                "best_policy.safetensors",
                &self.learner.policy()?.to_safetensors(self.schedule.version.max(1)),
            )?;
            self.schedule.best =
                Some(Best { score, report: report.clone(), env_steps: self.intake.env_steps });
        }
        Ok(())
    }

    /// Publishes where the run stands, every second.
    fn publish_progress(&mut self) -> anyhow::Result<()> {
        let (intake, learner, schedule) = (&self.intake, &self.learner, &self.schedule);
        let replay = &self.replay;
        self.outputs.publish_progress(|| {
            serde_json::json!({
                "kind": "progress",
                "env_steps": intake.env_steps,
                "updates": learner.num_updates(),
                "replay": replay.len(),
                "skipped_updates": learner.skipped_updates(),
                "policy_version": schedule.version,
                "received": &intake.counters,
                "last_eval_return": schedule.last_eval.as_ref().map(|e| e.mean_return),
                "last_eval_emd": schedule.last_eval.as_ref().and_then(|e| e.mean_emd),
            })
        })
    }

    /// Writes the run's checkpoint: the learner, replay and where the loop stands (`finished`: at
    /// its end).
    fn checkpoint(&self, finished: bool) -> anyhow::Result<()> {
        let (intake, schedule, run_dir) = (&self.intake, &self.schedule, &self.outputs.run_dir);
        let progress = Progress {
            format_version: 1,
            config: self.config.clone(),
            env_steps: intake.env_steps,
            updates: self.learner.num_updates(),
            policy_version: schedule.version,
            next_eval: schedule.next_eval,
            last_eval_at: schedule.last_eval_at,
            last_eval: schedule.last_eval.clone(),
            best: schedule.best.clone(),
            csv_rows: run_dir.rows().len(),
            wall_s: self.wall.seconds(),
            malformed: intake.counters.malformed,
            implausible: intake.counters.implausible,
            train_returns: intake.train_returns.clone(),
            finished,
        };
        resume::save(run_dir.root(), &self.learner, &self.replay, &progress).context("writing the checkpoint")
    }

    /// Step 5: leaves the results: a stopped run its checkpoint, a finished one its summary too.
    fn finish(self, finished: bool) -> anyhow::Result<RunSummary> {
        self.outputs.finish_bar();
        let policy_bytes = self.learner.policy()?.to_safetensors(self.schedule.version.max(1));
        self.outputs.run_dir.write_file("policy.safetensors", &policy_bytes)?;
        self.checkpoint(finished)?;
        let wall = self.wall.seconds();
        let root = self.outputs.run_dir.root();
        let best = self.schedule.best.as_ref();
        let summary = RunSummary {
            env_steps: self.intake.env_steps,
            updates: self.learner.num_updates(),
            wall_s: wall,
            updates_per_s: self.learner.num_updates() as f64 / wall.max(1e-9),
            final_eval: self.schedule.last_eval.clone(),
            malformed: self.intake.counters.malformed,
            implausible: self.intake.counters.implausible,
            skipped_updates: self.learner.skipped_updates(),
            policy_path: root.join("policy.safetensors"),
            best_policy_path: best.map(|_| root.join("best_policy.safetensors")),
            best_eval: best.map(|b| b.report.clone()),
            best_at_env_steps: best.map(|b| b.env_steps),
            restarts: Default::default(),
            longest_data_wait_s: self.pacing.longest_wait_s(),
        };
        if finished {
            self.outputs.write_summary(&summary)?;
        }
        Ok(summary)
    }
}
