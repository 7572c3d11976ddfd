//! Component config files (TOML): read into a config struct, refused with the file named.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    #[error("cannot read config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path} is not valid: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

/// Reads `path` as TOML into `T` (unknown keys are refused where `T` says `deny_unknown_fields`).
pub fn load_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigFileError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ConfigFileError::Read { path: path.to_path_buf(), source })?;
    toml::from_str(&text)
        .map_err(|e| ConfigFileError::Invalid { path: path.to_path_buf(), reason: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct C {
        a: u32,
    }

    #[test]
    fn files_are_read_and_bad_ones_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.toml");
        std::fs::write(&good, "a = 3\n").unwrap();
        assert_eq!(load_toml::<C>(&good).unwrap(), C { a: 3 });
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "b = 3\n").unwrap();
        let err = load_toml::<C>(&bad).unwrap_err().to_string();
        assert!(err.contains("bad.toml") && err.contains('b'), "{err}");
        assert!(matches!(load_toml::<C>(&dir.path().join("none.toml")), Err(ConfigFileError::Read { .. })));
    }
}
