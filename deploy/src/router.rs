//! `cemd router`: the launcher's embedded Zenoh router on its own, for runs spread over machines
//! (the README's "across machines") without installing `zenohd`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use cemd_fabric::{open_session, ZenohArgs};

#[derive(Debug, Clone, clap::Args)]
pub struct RouterArgs {
    /// Endpoints to listen on (repeatable), e.g. `tcp/0.0.0.0:7447` to accept other machines.
    /// Default: the config file's, or `tcp/127.0.0.1:7447` without one.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 config file (TLS, users, access control), applied before `--listen`.
    #[arg(long = "zenoh-config", value_name = "FILE.json5")]
    pub zenoh_config: Option<std::path::PathBuf>,
    /// Multicast scouting (off unless given, or set by the config file).
    #[arg(long, value_name = "BOOL", num_args = 0..=1, require_equals = true, default_missing_value = "true")]
    pub multicast_scouting: Option<bool>,
}

/// Runs the router until `stop` (Ctrl-C).
pub fn run(args: &RouterArgs, stop: &AtomicBool) -> anyhow::Result<()> {
    let listen = match (&args.zenoh_config, args.listen.is_empty()) {
        (None, true) => vec![cemd_fabric::session::DEFAULT_ROUTER_ENDPOINT.to_string()],
        _ => args.listen.clone(),
    };
    let zenoh = ZenohArgs {
        listen: listen.clone(),
        mode: Some("router".into()),
        zenoh_config: args.zenoh_config.clone(),
        multicast_scouting: args.multicast_scouting,
        ..Default::default()
    };
    let session = open_session(&zenoh)?;
    // Said on stdout, so scripts can wait for it.
    let endpoints =
        if listen.is_empty() { "the config file's endpoints".to_string() } else { listen.join(", ") };
    println!("cemd router {} listening on {endpoints}", session.zid());
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(100));
    }
    drop(session);
    Ok(())
}
