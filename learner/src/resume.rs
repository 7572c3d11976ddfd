//! Exact resume of a learner service run: a checkpoint that holds everything the run's future
//! depends on, written so that a kill at any moment leaves a usable one.
//!
//! ```text
//! <run_dir>/checkpoint/networks.safetensors  networks and Adam moments   (Learner::save_checkpoint)
//! <run_dir>/checkpoint/state.json            learner counters and RNG    (Learner::save_checkpoint)
//! <run_dir>/checkpoint/replay.safetensors    the replay buffer           (ReplayBuffer::save)
//! <run_dir>/checkpoint/progress.json         the service's own progress  ([`Progress`])
//! <run_dir>/checkpoint/manifest.json         size and checksum of each of the four, written last
//! ```
//!
//! A checkpoint is written whole into `checkpoint.partial/`, fsynced, and swapped in by two renames
//! (`checkpoint` -> `checkpoint.previous`, `checkpoint.partial` -> `checkpoint`). A kill between them
//! leaves `checkpoint.previous`, which [`load`] then uses; a checkpoint whose files disagree with its
//! manifest is refused, never half-used.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};

use crate::evaluation::EvalReport;
use crate::service::RunConfig;
use crate::{Learner, ReplayBuffer};

pub const CHECKPOINT_DIR: &str = "checkpoint";
const PARTIAL_DIR: &str = "checkpoint.partial";
const PREVIOUS_DIR: &str = "checkpoint.previous";
const PROGRESS_FILE: &str = "progress.json";
const REPLAY_FILE: &str = "replay.safetensors";
const MANIFEST_FILE: &str = "manifest.json";
const PROGRESS_FORMAT_VERSION: u32 = 1;

/// The best evaluation so far by the run's selection score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Best {
    pub score: f64,
    pub report: EvalReport,
    pub env_steps: u64,
}

/// The service's side of a checkpoint: where the run stands, beyond the learner's own state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub format_version: u32,
    /// The run's resolved configuration, to refuse a resume under different settings.
    pub config: RunConfig,
    /// Transitions learned from (in replay, whatever the ring has overwritten since).
    pub env_steps: u64,
    pub updates: u64,
    /// The version of the last broadcast policy.
    pub policy_version: u64,
    /// The env-step count of the next planned evaluation.
    pub next_eval: u64,
    pub last_eval_at: Option<u64>,
    pub last_eval: Option<EvalReport>,
    pub best: Option<Best>,
    /// Data rows of `metrics.csv` at the checkpoint (rows logged after it are dropped on resume).
    pub csv_rows: usize,
    /// Wall seconds the run has spent so far, across its earlier lives.
    pub wall_s: f64,
    pub malformed: u64,
    /// Batches refused by a plausibility rule (absent from checkpoints of earlier builds).
    #[serde(default)]
    pub implausible: u64,
    /// Training-episode returns completed since the last logged row.
    pub train_returns: Vec<f64>,
    /// The run reached its end (its steps, or `stop_at_return`).
    pub finished: bool,
}

/// What a run directory holds.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// No checkpoint: the run starts from scratch.
    Fresh,
    /// Killed or stopped before its end.
    Interrupted(Box<Progress>),
    /// At its end: resuming it changes nothing.
    Finished(Box<Progress>),
}

impl RunState {
    pub fn progress(&self) -> Option<&Progress> {
        match self {
            RunState::Fresh => None,
            RunState::Interrupted(p) | RunState::Finished(p) => Some(p),
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
struct Manifest {
    files: Vec<ManifestEntry>,
}

#[derive(Debug, Serialize, Deserialize)]
struct ManifestEntry {
    name: String,
    bytes: u64,
    fnv1a64: u64,
}

/// Writes a whole checkpoint of the run into `run_dir` (see the module doc for the protocol).
pub fn save(
    run_dir: &Path,
    learner: &Learner,
    replay: &ReplayBuffer,
    progress: &Progress,
) -> anyhow::Result<()> {
    let partial = run_dir.join(PARTIAL_DIR);
    if partial.exists() {
        std::fs::remove_dir_all(&partial).with_context(|| format!("clearing {}", partial.display()))?;
    }
    learner.save_checkpoint(&partial)?;
    let entry = |name: &str, bytes: &[u8]| ManifestEntry {
        name: name.into(),
        bytes: bytes.len() as u64,
        fnv1a64: cemd_proto::durable::fnv1a64(bytes),
    };
    let mut files = Vec::new();
    // The learner's two small files are read back to checksum them; the replay (up to a few
    // hundred MB) and the progress are checksummed from the bytes written, not read again.
    for name in [crate::checkpoint::NETWORKS_FILE, crate::checkpoint::STATE_FILE] {
        let path = partial.join(name);
        let bytes = std::fs::read(&path).with_context(|| format!("reading back {}", path.display()))?;
        std::fs::File::open(&path)?.sync_all()?;
        files.push(entry(name, &bytes));
    }
    for (name, bytes) in
        [(REPLAY_FILE, replay.snapshot()), (PROGRESS_FILE, serde_json::to_vec_pretty(progress)?)]
    {
        cemd_proto::durable::write_atomic(&partial.join(name), &bytes)?;
        files.push(entry(name, &bytes));
    }
    cemd_proto::durable::write_atomic(
        &partial.join(MANIFEST_FILE),
        &serde_json::to_vec_pretty(&Manifest { files })?,
    )?;
    let (current, previous) = (run_dir.join(CHECKPOINT_DIR), run_dir.join(PREVIOUS_DIR));
    if current.exists() {
        if previous.exists() {
            std::fs::remove_dir_all(&previous)?;
        }
        std::fs::rename(&current, &previous)?;
    }
    std::fs::rename(&partial, &current)?;
    cemd_proto::durable::sync_dir(run_dir)?;
    if previous.exists() {
        std::fs::remove_dir_all(&previous)?;
    }
    Ok(())
}

/// The checkpoint directory to resume from: `checkpoint`, or `checkpoint.previous` when a kill
/// fell between the two renames of [`save`]. `None` when the run never checkpointed.
fn checkpoint_in(run_dir: &Path) -> Option<PathBuf> {
    [CHECKPOINT_DIR, PREVIOUS_DIR].iter().map(|d| run_dir.join(d)).find(|d| d.join(MANIFEST_FILE).is_file())
}

/// Checks every file of `dir` against its manifest (`full`: sizes and checksums; else sizes and the
/// progress file's checksum only, for a quick status).
fn verify(dir: &Path, full: bool) -> anyhow::Result<()> {
    let path = dir.join(MANIFEST_FILE);
    let text = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let manifest: Manifest = serde_json::from_slice(&text)
        .with_context(|| format!("checkpoint manifest {} is malformed", path.display()))?;
    for entry in &manifest.files {
        let file = dir.join(&entry.name);
        let len = std::fs::metadata(&file)
            .with_context(|| format!("checkpoint file {} is missing", file.display()))?
            .len();
        if len != entry.bytes {
            bail!("checkpoint file {} has {len} bytes, its manifest says {}", file.display(), entry.bytes);
        }
        if full || entry.name == PROGRESS_FILE {
            let bytes = std::fs::read(&file)?;
            if cemd_proto::durable::fnv1a64(&bytes) != entry.fnv1a64 {
                bail!("checkpoint file {} does not match its manifest's checksum (corrupt)", file.display());
            }
        }
    }
    Ok(())
}

fn read_progress(dir: &Path) -> anyhow::Result<Progress> {
    let path = dir.join(PROGRESS_FILE);
    let text = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let progress: Progress = serde_json::from_slice(&text)
        .with_context(|| format!("{} is not a run's progress", path.display()))?;
    if progress.format_version != PROGRESS_FORMAT_VERSION {
        bail!(
            "{}: progress format version {} (this build reads {PROGRESS_FORMAT_VERSION})",
            path.display(),
            progress.format_version
        );
    }
    Ok(progress)
}

/// Where the run in `run_dir` stands, from its checkpoint (sizes and progress checked, not the
/// whole replay: [`load`] does that).
pub fn state(run_dir: &Path) -> anyhow::Result<RunState> {
    let Some(dir) = checkpoint_in(run_dir) else { return Ok(RunState::Fresh) };
    verify(&dir, false)?;
    let progress = read_progress(&dir)?;
    Ok(if progress.finished {
        RunState::Finished(Box::new(progress))
    } else {
        RunState::Interrupted(Box::new(progress))
    })
}

/// Everything a resumed run starts from.
pub struct Restored {
    pub learner: Learner,
    pub replay: ReplayBuffer,
    pub progress: Progress,
}

/// Loads the checkpoint of `run_dir`, fully verified, with the replay sized as `config` says.
pub fn load(run_dir: &Path, obs_dim: usize, act_dim: usize, capacity: usize) -> anyhow::Result<Restored> {
    let Some(dir) = checkpoint_in(run_dir) else {
        bail!("{} holds no checkpoint to resume from", run_dir.display());
    };
    verify(&dir, true)?;
    let progress = read_progress(&dir)?;
    let learner = Learner::load_checkpoint(&dir).with_context(|| format!("loading {}", dir.display()))?;
    if learner.num_updates() != progress.updates {
        bail!(
            "checkpoint {}: the learner made {} updates, its progress says {}",
            dir.display(),
            learner.num_updates(),
            progress.updates
        );
    }
    let replay = ReplayBuffer::load(&dir.join(REPLAY_FILE), capacity, obs_dim, act_dim)?;
    Ok(Restored { learner, replay, progress })
}

/// The settings a resume may change: how long the run goes on, how often it checkpoints, where its
/// files live and what its fabric is called. Everything else must equal the checkpoint's.
fn normalised(config: &RunConfig) -> RunConfig {
    let mut c = config.clone();
    c.service.resume = false;
    c.service.total_env_steps = 0;
    c.service.checkpoint_every = 0;
    c.service.run_dir = PathBuf::new();
    c.service.run = String::new();
    c
}

/// Refuses to resume under settings other than the checkpoint's, naming every key that differs.
pub fn check_same_settings(saved: &RunConfig, now: &RunConfig) -> anyhow::Result<()> {
    let (a, b) = (normalised(saved), normalised(now));
    if a == b {
        return Ok(());
    }
    let flat = |c: &RunConfig| -> anyhow::Result<Vec<(String, String)>> {
        let mut out = Vec::new();
        flatten("", &toml::Value::try_from(c)?, &mut out);
        Ok(out)
    };
    let (fa, fb) = (flat(&a)?, flat(&b)?);
    let mut differences = Vec::new();
    for (key, va) in &fa {
        let vb = fb.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str()).unwrap_or("(absent)");
        if va != vb {
            differences.push(format!("{key}: checkpoint {va}, now {vb}"));
        }
    }
    for (key, vb) in &fb {
        if !fa.iter().any(|(k, _)| k == key) {
            differences.push(format!("{key}: checkpoint (absent), now {vb}"));
        }
    }
    bail!("the checkpoint was made with other settings; refusing to resume ({})", differences.join("; "))
}

fn flatten(prefix: &str, value: &toml::Value, out: &mut Vec<(String, String)>) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&key, v, out);
            }
        }
        other => out.push((prefix.to_string(), other.to_string())),
    }
}
