//! `cemd up`: one whole run on this machine. The launcher embeds the Zenoh router, starts the reward
//! server, the learner and N actors as child processes (itself, in component mode), shows progress
//! from the metrics topic, and stops everything together.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{bail, Context};
use cemd_fabric::channel::wait_alive;
use cemd_fabric::{open_session, Inbox, ZenohArgs};
use cemd_learner::resume::RunState;
use cemd_learner::service::RunSummary;
use cemd_proto::demos::Demonstrations;
use cemd_proto::keys::{Component, Keys};
use serde::Serialize;

use crate::config::UpConfig;
use crate::supervisor::{Ending, Supervisor};

/// How long components get to come up before the launch is declared failed.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);

fn write_toml(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    std::fs::write(path, toml::to_string(value)?).with_context(|| format!("writing {}", path.display()))
}

/// Reads a TOML file into a config struct, naming the file in any error.
pub fn load_toml<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    Ok(cemd_proto::config_file::load_toml(path)?)
}

/// The progress line: what the metrics topic last said.
#[derive(Default)]
struct Progress {
    env_steps: u64,
    updates: u64,
    last_return: Option<f64>,
    last_emd: Option<f64>,
}

impl Progress {
    fn absorb(&mut self, payload: &[u8]) {
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(payload) else { return };
        if v["component"] != "learner" {
            return;
        }
        if let Some(s) = v["env_steps"].as_u64() {
            self.env_steps = s;
        }
        if let Some(u) = v["updates"].as_u64() {
            self.updates = u;
        }
        if v["kind"] == "evaluation" {
            self.last_return = v["eval"]["mean_return"].as_f64();
            self.last_emd = v["eval"]["mean_emd"].as_f64();
        }
    }
}

/// How the launcher and its children join Zenoh.
struct Fabric {
    /// The launcher's own session: the embedded router, or a client of an existing one.
    launcher: ZenohArgs,
    /// Each component's options, by kind (`actor`, `reward-server`, `learner`).
    children: std::collections::BTreeMap<&'static str, ZenohArgs>,
}

impl Fabric {
    fn of(config: &UpConfig) -> anyhow::Result<Fabric> {
        let kinds = ["actor", "reward-server", "learner"];
        let secured = match (&config.zenoh_configs, config.secure) {
            (Some(_), true) => bail!("`secure` and `zenoh_configs` exclude each other: pick one"),
            (Some(dir), false) => Some(crate::security::Configs::from_dir(dir)?),
            (None, true) => {
                let endpoint = tls_endpoint(&config.router)?;
                let host = endpoint.trim_start_matches("tls/").rsplit_once(':').map(|(h, _)| h).unwrap_or("");
                let names = [host, "localhost", "127.0.0.1"];
                let dir = config.run_dir.join("security");
                Some(crate::security::generate(&dir, &names, &endpoint, &endpoint, None)?.configs)
            }
            (None, false) => None,
        };
        let Some(configs) = secured else {
            let launcher = if config.embedded_router {
                ZenohArgs {
                    listen: vec![config.router.clone()],
                    mode: Some("router".into()),
                    ..Default::default()
                }
            } else {
                ZenohArgs::client_of(&config.router)
            };
            let child = ZenohArgs::client_of(&config.router);
            return Ok(Fabric { launcher, children: kinds.map(|k| (k, child.clone())).into() });
        };
        anyhow::ensure!(
            config.embedded_router,
            "a secured run joins an existing router through files: start the components by hand or with \
             `cemd node` (`embedded_router = false` is not supported with `secure`/`zenoh_configs`)"
        );
        // The files say everything (endpoints, mode, TLS, credentials); the flags add nothing.
        let launcher = ZenohArgs { zenoh_config: Some(configs.router.clone()), ..Default::default() };
        let mut children = std::collections::BTreeMap::new();
        for kind in kinds {
            let role = crate::security::Role::of_component(kind)?;
            children.insert(
                kind,
                ZenohArgs { zenoh_config: Some(configs.of(role)?.to_path_buf()), ..Default::default() },
            );
        }
        Ok(Fabric { launcher, children })
    }

    fn child(&self, kind: &str) -> anyhow::Result<&ZenohArgs> {
        self.children.get(kind).with_context(|| format!("no fabric options for component `{kind}`"))
    }
}

/// `tcp/host:port` (or already `tls/host:port`) as the TLS endpoint of a secured router.
fn tls_endpoint(router: &str) -> anyhow::Result<String> {
    match router.split_once('/') {
        Some(("tcp" | "tls", rest)) => Ok(format!("tls/{rest}")),
        _ => bail!("router endpoint `{router}`: a secured run needs tcp/host:port or tls/host:port"),
    }
}

/// Runs `config` to the end (or until `stop`), returning the learner's summary.
pub fn up(config: &UpConfig, stop: &AtomicBool, show_progress: bool) -> anyhow::Result<RunSummary> {
    // Refuse what can be refused before anything starts.
    let keys = Keys::new(&config.run)?;
    anyhow::ensure!(config.actors >= 1, "actors must be at least 1");
    anyhow::ensure!(config.learner_threads >= 1, "learner_threads must be at least 1");
    let env = cemd_actor::envs::make(&config.env)?;
    let horizon = env.spec().horizon;
    // From here on (and in `cemd.toml`) the task's settings where the config leaves them unset.
    let config = &config.for_task(env.spec());
    config.learner_config(horizon).check()?;
    if config.imitates() {
        let Some(demos) = &config.demos else {
            bail!("the emd reward source needs demonstrations: set `demos` (or --demos)");
        };
        // The expert set too (a few hundred atoms): its settings are refused here, not by the
        // reward server after every process started.
        cemd_reward_server::ExpertSet::build(&Demonstrations::read_npz(demos)?, &config.expert, config.seed)?;
    }
    if config.resume {
        match cemd_learner::resume::state(&config.run_dir)? {
            RunState::Fresh => bail!("nothing to resume: {} holds no checkpoint", config.run_dir.display()),
            RunState::Finished(p) if config.total_env_steps <= p.config.service.total_env_steps => {
                eprintln!(
                    "{}: the run is finished ({} env steps); nothing to resume",
                    config.run_dir.display(),
                    p.env_steps
                );
                return cemd_learner::service::read_summary(&config.run_dir);
            }
            RunState::Interrupted(_) | RunState::Finished(_) => {}
        }
    }
    let dirs = [config.run_dir.join("components"), config.run_dir.join("logs")];
    for d in &dirs {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    write_toml(&config.run_dir.join("cemd.toml"), config)?;

    // The fabric: an embedded router, or a client of an existing one; secured, each child joins
    // with its role's config.
    let fabric = Fabric::of(config)?;
    let session = open_session(&fabric.launcher).context("starting the Zenoh router")?;
    let metrics = Inbox::subscribe(&session, &keys.all_metrics())?;

    let exe = std::env::current_exe().context("locating the cemd executable")?;
    let mut children = Supervisor::new(config.restart);
    let component_args = |kind: &str, name: &str, cfg: &dyn erased::Toml| -> anyhow::Result<Vec<String>> {
        let path = config.run_dir.join("components").join(format!("{name}.toml"));
        std::fs::write(&path, cfg.to_toml()?).with_context(|| format!("writing {}", path.display()))?;
        let mut args =
            vec!["component".to_string(), kind.to_string(), "--config".into(), path.display().to_string()];
        args.extend(fabric.child(kind)?.to_flags());
        Ok(args)
    };
    let log_of = |name: &str| config.run_dir.join("logs").join(format!("{name}.log"));
    // The learner's matmul threads; every other component is single-threaded by design.
    let threads = |kind: &str| {
        [("RAYON_NUM_THREADS", if kind == "learner" { config.learner_threads } else { 1 }.to_string())]
    };
    let start =
        |children: &mut Supervisor, kind: &str, name: &str, cfg: &dyn erased::Toml| -> anyhow::Result<()> {
            let args = component_args(kind, name, cfg)?;
            children.spawn(name, &exe, &args, &threads(kind), &log_of(name))
        };
    let await_alive = |children: &mut Supervisor, component: Component, count: usize| -> anyhow::Result<()> {
        let key = keys.all_alive(component);
        let deadline = std::time::Instant::now() + STARTUP_TIMEOUT;
        loop {
            children.check_running()?;
            if wait_alive(&session, &key, count, Duration::from_millis(500))? >= count {
                return Ok(());
            }
            if std::time::Instant::now() > deadline {
                bail!("{} did not come up within {:?}", component.as_str(), STARTUP_TIMEOUT);
            }
        }
    };

    if let Some(server) = config.server_config(horizon) {
        if config.uses_reward_server() {
            start(&mut children, "reward-server", "reward-server-0", &server)?;
            await_alive(&mut children, Component::RewardServer, 1)?;
        }
    }
    // A dead learner comes back from its checkpoint (from scratch if it had none yet).
    let mut fresh = config.learner_config(horizon);
    fresh.service.resume = false;
    let resumed = cemd_learner::service::RunConfig {
        service: cemd_learner::service::ServiceConfig { resume: true, ..fresh.service.clone() },
        ..fresh.clone()
    };
    let fresh_args = component_args("learner", "learner", &fresh)?;
    let resume_args = component_args("learner", "learner-resume", &resumed)?;
    let first = if config.resume { resume_args.clone() } else { fresh_args.clone() };
    let run_dir = config.run_dir.clone();
    let restart_args: crate::supervisor::RestartArgs =
        Box::new(move || match cemd_learner::resume::state(&run_dir) {
            Ok(RunState::Fresh) => fresh_args.clone(),
            _ => resume_args.clone(),
        });
    children.spawn_restartable(
        "learner",
        &exe,
        &first,
        &threads("learner"),
        &log_of("learner"),
        restart_args,
    )?;
    await_alive(&mut children, Component::Learner, 1)?;
    for id in 0..config.actor_processes() as u32 {
        start(&mut children, "actor", &format!("actor-{id}"), &config.actor_config(id))?;
    }

    let bar = indicatif::ProgressBar::new(config.total_env_steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} {bar:30} {pos}/{len} env steps, {msg} [{elapsed_precise}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_prefix(config.run.clone());
    if !show_progress {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut progress = Progress::default();
    let started = std::time::Instant::now();
    let mut rss = (config.rss_every_s > 0.0)
        .then(|| crate::rss::RssLog::create(&config.run_dir.join("rss.csv"), config.rss_every_s))
        .transpose()?;
    let ending = children.watch("learner", stop, |children| {
        while let Some(d) = metrics.try_recv() {
            progress.absorb(&d.payload);
        }
        let failed = rss.as_mut().and_then(|log| log.sample(&children.pids(), progress.env_steps).err());
        if let Some(e) = failed {
            tracing::warn!(error = %e, "cannot write rss.csv; memory sampling stops");
            rss = None;
        }
        bar.set_position(progress.env_steps.min(config.total_env_steps));
        let rate = progress.updates as f64 / started.elapsed().as_secs_f64().max(1e-9);
        let fmt = |v: Option<f64>, p: usize| v.map(|x| format!("{x:.p$}")).unwrap_or_else(|| "-".into());
        bar.set_message(format!(
            "{rate:.0} updates/s, return {}, EMD {}",
            fmt(progress.last_return, 1),
            fmt(progress.last_emd, 3)
        ));
    });
    bar.finish_and_clear();
    let restarts = children.restarts();
    children.shutdown(Duration::from_secs(5));
    match ending? {
        Ending::Interrupted => bail!("interrupted"),
        Ending::Finished => {}
    }
    // The learner wrote the summary; the restarts are the launcher's to add.
    let mut summary = cemd_learner::service::read_summary(&config.run_dir)?;
    summary.restarts = restarts;
    let path = config.run_dir.join("summary.json");
    cemd_proto::durable::write_atomic(&path, serde_json::to_string_pretty(&summary)?.as_bytes())?;
    Ok(summary)
}

/// Component configs of different types, written the same way.
mod erased {
    pub trait Toml {
        fn to_toml(&self) -> anyhow::Result<String>;
    }

    impl<T: serde::Serialize> Toml for T {
        fn to_toml(&self) -> anyhow::Result<String> {
            Ok(toml::to_string(self)?)
        }
    }
}
