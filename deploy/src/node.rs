//! `cemd node ROLE`: one component of a cluster (the compose file's services, or processes started
//! by hand on several machines), configured from the same launcher config as `cemd up`, so the
//! pieces of a cluster derive their settings exactly as the one-machine launcher's children do.
//!
//! Unlike `cemd up`'s children, a node has no parent to order the start-up or to restart it:
//! - an actor waits until the learner (and, for EMD rewards, a reward server) are alive, since
//!   transitions sent before the reward server subscribes are lost;
//! - a learner whose run directory holds a checkpoint resumes from it, so a supervisor that just
//!   starts it again (compose's `restart: on-failure`) continues the run;
//! - `--actor-id auto` derives an actor's id from its host name, so replicas made by
//!   `docker-compose up --scale actor=N` differ without per-replica configuration.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use cemd_fabric::channel::wait_alive;
use cemd_fabric::{open_session, ZenohArgs};
use cemd_learner::resume::RunState;
use cemd_proto::keys::{Component, Keys};

use crate::cli::RunFlags;
use crate::config::UpConfig;

#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// Which component this process is.
    #[arg(value_parser = ["learner", "reward-server", "actor"])]
    pub role: String,
    /// The actor's id (its transitions' key, its seed): a number, or `auto` (from the host name).
    #[arg(long, default_value = "auto")]
    pub actor_id: String,
    #[command(flatten)]
    pub flags: RunFlags,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// An id in 0..1_000_000 from the host name (a container's is its unique short id).
pub fn actor_id_of_host(host: &str) -> u32 {
    (cemd_proto::durable::fnv1a64(host.as_bytes()) % 1_000_000) as u32
}

fn host_name() -> anyhow::Result<String> {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer outlives the call and its length is passed.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    anyhow::ensure!(rc == 0, "gethostname failed: {}", std::io::Error::last_os_error());
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    Ok(String::from_utf8_lossy(&buf[..end]).into_owned())
}

fn actor_id(arg: &str) -> anyhow::Result<u32> {
    if arg == "auto" {
        let host = host_name()?;
        let id = actor_id_of_host(&host);
        tracing::info!(%host, id, "actor id from the host name");
        return Ok(id);
    }
    arg.parse().with_context(|| format!("--actor-id `{arg}`: expected a number or `auto`"))
}

/// Waits until `count` components of `component` hold their liveliness tokens.
fn await_component(
    zenoh: &ZenohArgs,
    keys: &Keys,
    component: Component,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let session = open_session(zenoh)?;
    let key = keys.all_alive(component);
    let started = Instant::now();
    let mut said = false;
    while !stop.load(Ordering::Relaxed) {
        if wait_alive(&session, &key, 1, Duration::from_millis(500))? >= 1 {
            return Ok(());
        }
        if !said && started.elapsed() > Duration::from_secs(5) {
            tracing::info!(component = component.as_str(), "waiting for it to come up");
            said = true;
        }
    }
    bail!("stopped while waiting for the {}", component.as_str())
}

/// The environment variable naming a directory of role configs (`<role>.json5`, as `certs.sh`
/// renders them): set, it replaces the command line's Zenoh flags, so that one override file
/// (`docker-compose.secure.yml`) secures every service without repeating their commands.
pub const ZENOH_DIR_VAR: &str = "CEMD_ZENOH_DIR";

fn fabric_of(args: &NodeArgs) -> ZenohArgs {
    match std::env::var_os(ZENOH_DIR_VAR) {
        Some(dir) => {
            let file = std::path::Path::new(&dir).join(format!("{}.json5", args.role));
            tracing::info!(config = %file.display(), "zenoh config from {ZENOH_DIR_VAR}");
            ZenohArgs { zenoh_config: Some(file), ..Default::default() }
        }
        None => args.zenoh.clone(),
    }
}

/// The environment variable of settings for every service of a cluster at once: whitespace-
/// separated `section.key=value` assignments, applied before the command line's `--set`s (the
/// compose files pass it to every service, so that they cannot disagree).
pub const SET_VAR: &str = "CEMD_SET";

/// `CEMD_SET`'s assignments, then the command line's.
fn with_environment_settings(args: &NodeArgs) -> RunFlags {
    let mut flags = args.flags.clone();
    if let Some(value) = std::env::var_os(SET_VAR) {
        let mut set: Vec<String> = value.to_string_lossy().split_whitespace().map(str::to_string).collect();
        if !set.is_empty() {
            tracing::info!(settings = ?set, "settings from {SET_VAR}");
        }
        set.append(&mut flags.settings.set);
        flags.settings.set = set;
    }
    flags
}

pub fn run(args: &NodeArgs, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let mut config = with_environment_settings(args).resolve(UpConfig::default())?;
    // `--demos experts`: the shipped expert of the task (`experts/<task>/demos.npz`).
    if config.demos.as_deref() == Some(std::path::Path::new("experts")) {
        config.demos = Some(std::path::Path::new("experts").join(&config.env).join("demos.npz"));
    }
    let zenoh = fabric_of(args);
    if args.flags.print_config() {
        print!("{}", toml::to_string(&config)?);
        return Ok(());
    }
    let keys = Keys::new(&config.run)?;
    let horizon = cemd_actor::envs::make(&config.env)?.spec().horizon;
    match args.role.as_str() {
        "reward-server" => {
            let server = config
                .server_config(horizon)
                .context("a reward server needs demonstrations: set `demos` (or --demos)")?;
            cemd_reward_server::service::run(&server, &zenoh, stop)?;
        }
        "learner" => {
            let mut run = config.learner_config(horizon);
            run.service.resume = !matches!(cemd_learner::resume::state(&config.run_dir)?, RunState::Fresh);
            if run.service.resume {
                tracing::info!(run_dir = %config.run_dir.display(), "resuming from the checkpoint");
            }
            let summary = cemd_learner::service::run(run, &zenoh, stop)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        "actor" => {
            let id = actor_id(&args.actor_id)?;
            if config.uses_reward_server() {
                await_component(&zenoh, &keys, Component::RewardServer, &stop)?;
            }
            await_component(&zenoh, &keys, Component::Learner, &stop)?;
            cemd_actor::service::run(&config.actor_config(id), &zenoh, stop)?;
        }
        other => bail!("unknown role `{other}`"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_names_give_distinct_ids_in_range() {
        let ids: std::collections::BTreeSet<u32> =
            (0..200).map(|i| actor_id_of_host(&format!("{:012x}", 0x5eed_0000u64 + i * 7919))).collect();
        assert_eq!(ids.len(), 200);
        assert!(ids.iter().all(|&id| id < 1_000_000));
        assert_eq!(actor_id("17").unwrap(), 17);
        assert!(actor_id("x").unwrap_err().to_string().contains("`x`"));
    }
}
