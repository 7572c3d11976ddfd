//! Zenoh session options shared by all binaries.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use thiserror::Error;
use zenoh::{Config, Session, Wait};

/// The endpoint the `cemd` launcher's embedded router listens on by default.
pub const DEFAULT_ROUTER_ENDPOINT: &str = "tcp/127.0.0.1:7447";

#[derive(Debug, Error)]
pub enum FabricError {
    #[error("zenoh config file {path}: {reason}")]
    ConfigFile { path: PathBuf, reason: String },
    #[error("zenoh option {option} = {value}: {reason}")]
    Option { option: &'static str, value: String, reason: String },
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
    #[error("zenoh {what} on `{key}`: {reason}")]
    Declare { what: &'static str, key: String, reason: String },
    #[error("zenoh put on `{key}`: {reason}")]
    Put { key: String, reason: String },
}

/// How a process joins the Zenoh network. Flags override the config file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default)]
pub struct ZenohArgs {
    /// Endpoints to connect to, e.g. `tcp/10.0.0.5:7447` (repeatable). Defaults to the launcher's
    /// router on `tcp/127.0.0.1:7447` when no listen endpoint or config file is given.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh mode: `client` (default: everything goes through the router), `peer` or `router`.
    #[arg(long, value_name = "MODE")]
    pub mode: Option<String>,
    /// A Zenoh JSON5 config file (TLS, access control, ...), applied before the flags above.
    #[arg(long = "zenoh-config", value_name = "FILE.json5")]
    pub zenoh_config: Option<PathBuf>,
    /// Multicast scouting: `--multicast-scouting` (or `=true`) turns it on, `=false` off. Not
    /// given, a config file's setting stands; without a file it is off, so that nothing leaves
    /// the configured endpoints.
    #[arg(long, value_name = "BOOL", num_args = 0..=1, require_equals = true, default_missing_value = "true")]
    pub multicast_scouting: Option<bool>,
}

impl ZenohArgs {
    /// Options for a client of the router at `endpoint`.
    pub fn client_of(endpoint: &str) -> Self {
        ZenohArgs { connect: vec![endpoint.to_string()], mode: Some("client".into()), ..Default::default() }
    }

    /// The flags that reproduce these options on a child process's command line.
    pub fn to_flags(&self) -> Vec<String> {
        let mut flags = Vec::new();
        for e in &self.connect {
            flags.extend(["--connect".to_string(), e.clone()]);
        }
        for e in &self.listen {
            flags.extend(["--listen".to_string(), e.clone()]);
        }
        if let Some(mode) = &self.mode {
            flags.extend(["--mode".to_string(), mode.clone()]);
        }
        if let Some(path) = &self.zenoh_config {
            flags.extend(["--zenoh-config".to_string(), path.display().to_string()]);
        }
        if let Some(on) = self.multicast_scouting {
            flags.push(format!("--multicast-scouting={on}"));
        }
        flags
    }

    /// The resolved Zenoh configuration.
    pub fn to_config(&self) -> Result<Config, FabricError> {
        let mut config = match &self.zenoh_config {
            Some(path) => Config::from_file(path)
                .map_err(|e| FabricError::ConfigFile { path: path.clone(), reason: e.to_string() })?,
            None => Config::default(),
        };
        let set = |config: &mut Config, option: &'static str, key: &str, value: String| {
            config.insert_json5(key, &value).map_err(|e| FabricError::Option {
                option,
                value: value.clone(),
                reason: e.to_string(),
            })
        };
        let mode = match (&self.mode, &self.zenoh_config) {
            (Some(mode), _) => Some(mode.clone()),
            (None, None) => Some("client".to_string()),
            (None, Some(_)) => None,
        };
        if let Some(mode) = mode {
            if !matches!(mode.as_str(), "client" | "peer" | "router") {
                return Err(FabricError::Option {
                    option: "--mode",
                    value: mode,
                    reason: "expected client, peer or router".into(),
                });
            }
            set(&mut config, "--mode", "mode", json_string(&mode))?;
        }
        let connect = if self.connect.is_empty() && self.listen.is_empty() && self.zenoh_config.is_none() {
            vec![DEFAULT_ROUTER_ENDPOINT.to_string()]
        } else {
            self.connect.clone()
        };
        if !connect.is_empty() {
            set(&mut config, "--connect", "connect/endpoints", json_list(&connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut config, "--listen", "listen/endpoints", json_list(&self.listen))?;
        }
        let scouting = match (self.multicast_scouting, &self.zenoh_config) {
            (Some(on), _) => Some(on),
            (None, None) => Some(false),
            (None, Some(_)) => None,
        };
        if let Some(on) = scouting {
            set(&mut config, "--multicast-scouting", "scouting/multicast/enabled", on.to_string())?;
        }
        Ok(config)
    }
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

/// Opens a Zenoh session with these options (blocking; zenoh runs its own runtime).
pub fn open_session(args: &ZenohArgs) -> Result<Session, FabricError> {
    let config = args.to_config()?;
    zenoh::open(config).wait().map_err(|e| FabricError::Open(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_connect_to_the_local_router_as_a_client_without_multicast() {
        let config = ZenohArgs::default().to_config().unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"client\"");
        assert!(config.get_json("connect/endpoints").unwrap().contains("127.0.0.1:7447"));
        assert_eq!(config.get_json("scouting/multicast/enabled").unwrap(), "false");
    }

    #[test]
    fn flags_round_trip_and_bad_values_are_refused() {
        let args = ZenohArgs {
            connect: vec!["tcp/127.0.0.1:1234".into()],
            listen: vec!["tcp/127.0.0.1:1235".into()],
            mode: Some("peer".into()),
            ..Default::default()
        };
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            zenoh: ZenohArgs,
        }
        let mut argv = vec!["x".to_string()];
        argv.extend(args.to_flags());
        let parsed = <Cli as clap::Parser>::parse_from(argv);
        assert_eq!(parsed.zenoh, args);
        let bad = ZenohArgs { mode: Some("server".into()), ..Default::default() };
        assert!(matches!(bad.to_config(), Err(FabricError::Option { option: "--mode", .. })));
        let bad = ZenohArgs { connect: vec!["nonsense".into()], ..Default::default() };
        assert!(bad.to_config().is_err());
        let missing = ZenohArgs { zenoh_config: Some("/nonexistent/z.json5".into()), ..Default::default() };
        assert!(matches!(missing.to_config(), Err(FabricError::ConfigFile { .. })));
        for on in [Some(true), Some(false), None] {
            let args = ZenohArgs { multicast_scouting: on, ..Default::default() };
            let mut argv = vec!["x".to_string()];
            argv.extend(args.to_flags());
            assert_eq!(<Cli as clap::Parser>::parse_from(argv).zenoh, args);
        }
        let bare = <Cli as clap::Parser>::parse_from(["x", "--multicast-scouting"]);
        assert_eq!(bare.zenoh.multicast_scouting, Some(true));
    }

    #[test]
    fn a_config_files_scouting_stands_unless_the_flag_is_given() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(&file, "{ mode: \"client\", scouting: { multicast: { enabled: true } } }").unwrap();
        let scouting = |flag: Option<bool>| {
            let args = ZenohArgs {
                zenoh_config: Some(file.clone()),
                multicast_scouting: flag,
                ..Default::default()
            };
            args.to_config().unwrap().get_json("scouting/multicast/enabled").unwrap()
        };
        assert_eq!(scouting(None), "true");
        assert_eq!(scouting(Some(false)), "false");
        assert_eq!(scouting(Some(true)), "true");
    }
}
