//! The settings flags every cemd binary that runs a component shares: a TOML file (`--config`),
//! `--set section.key=value` on top of it (any field of the config, booleans both ways), and
//! `--print-config` to show what resolved. A binary's few shorthand flags (`--env`, `--run`, ...)
//! are assignments too, applied before the `--set`s, so there is one way settings combine:
//! defaults < file < shorthands < `--set`, later wins.

use std::path::PathBuf;

use cemd_proto::config_file::{apply_assignments, load_toml, ConfigFileError};
use serde::de::DeserializeOwned;
use serde::Serialize;

#[derive(Debug, Clone, Default, clap::Args)]
pub struct SettingsArgs {
    /// A config file (TOML); `--print-config` shows every key with its value.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Set any key of the config: `section.key=value` (TOML value; a bare word is a string),
    /// applied after the file and the shorthand flags. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print the resolved config (TOML) and exit.
    #[arg(long)]
    pub print_config: bool,
}

/// A shorthand flag's assignment: `key=value` with the value written as TOML (strings quoted,
/// enums by their config name, `Shard`-like structs as inline tables).
pub fn assign<V: Serialize>(key: &str, value: V) -> String {
    match toml::Value::try_from(&value) {
        Ok(v) => format!("{key}={v}"),
        // Not representable as a TOML value (none of the shorthands): left for the deserializer
        // to refuse with the key named.
        Err(e) => format!("{key}=<{e}>"),
    }
}

impl SettingsArgs {
    /// The file's config (or `defaults`), then `shorthands`, then every `--set`.
    pub fn resolve<T>(&self, defaults: T, shorthands: Vec<String>) -> Result<T, ConfigFileError>
    where
        T: Serialize + DeserializeOwned,
    {
        let base = match &self.config {
            Some(path) => load_toml(path)?,
            None => defaults,
        };
        let all: Vec<String> = shorthands.into_iter().chain(self.set.iter().cloned()).collect();
        if all.is_empty() {
            return Ok(base);
        }
        apply_assignments(&base, &all)
    }

    /// Prints `config` as TOML when `--print-config` was given; whether it did.
    pub fn printed<T: Serialize>(&self, config: &T) -> Result<bool, toml::ser::Error> {
        if self.print_config {
            print!("{}", toml::to_string(config)?);
        }
        Ok(self.print_config)
    }
}
