//! Component configs: a TOML file read into a config struct (refused with the file named), and
//! `section.key=value` assignments applied on top ([`apply_assignments`]): the one way every cemd
//! binary's settings are given, so every field of every config is settable from both.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    #[error("cannot read config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path} is not valid: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error("`--set {assignment}`: {reason}")]
    Assignment { assignment: String, reason: String },
    #[error("the config with {assignments} is not valid: {reason}")]
    Assigned { assignments: String, reason: String },
}

/// `base` with each `key=value` applied in order. The key is a dotted path through the config's
/// sections (`reward.alpha`); the value is TOML (`true`, `0.5`, `[1, 2]`, `"text"`), and a value
/// that is not TOML is a string (`env=hopper`, `router=tcp/10.0.0.2:7447`). Where the key holds a
/// string, the value is taken as written (`run=007` stays "007"); where it holds a float, an
/// integer becomes one (`reward.alpha=5`). Keys the config does not have are refused by its
/// deserializer (`deny_unknown_fields`), which names them.
pub fn apply_assignments<T>(base: &T, assignments: &[String]) -> Result<T, ConfigFileError>
where
    T: serde::Serialize + serde::de::DeserializeOwned,
{
    let assigned = || assignments.iter().map(|a| format!("`{a}`")).collect::<Vec<_>>().join(", ");
    let mut root = toml::Table::try_from(base).map_err(|e| ConfigFileError::Assigned {
        assignments: assigned(),
        reason: format!("the base config does not serialize to TOML: {e}"),
    })?;
    for assignment in assignments {
        let refuse = |reason: String| ConfigFileError::Assignment { assignment: assignment.clone(), reason };
        let (key, raw) =
            assignment.split_once('=').ok_or_else(|| refuse("expected `section.key=value`".into()))?;
        let path: Vec<&str> = key.trim().split('.').collect();
        if path.iter().any(|segment| segment.is_empty()) {
            return Err(refuse(format!("`{}` is not a dotted key", key.trim())));
        }
        let (last, sections) = path.split_last().expect("split yields at least one segment");
        let mut table = &mut root;
        for (depth, section) in sections.iter().enumerate() {
            let entry =
                table.entry(section.to_string()).or_insert_with(|| toml::Value::Table(Default::default()));
            table = entry
                .as_table_mut()
                .ok_or_else(|| refuse(format!("`{}` is a value, not a section", path[..=depth].join("."))))?;
        }
        let value = typed_value(raw.trim(), table.get(*last));
        table.insert(last.to_string(), value);
    }
    // Through text, so that a refusal quotes the offending line (the key and its value).
    let text = toml::to_string(&root)
        .map_err(|e| ConfigFileError::Assigned { assignments: assigned(), reason: e.to_string() })?;
    toml::from_str(&text)
        .map_err(|e| ConfigFileError::Assigned { assignments: assigned(), reason: e.to_string() })
}

/// `raw` as TOML, in the type of what the key holds now (see [`apply_assignments`]).
fn typed_value(raw: &str, current: Option<&toml::Value>) -> toml::Value {
    let parsed = toml::from_str::<toml::Table>(&format!("v = {raw}")).ok().and_then(|mut t| t.remove("v"));
    match (current, parsed) {
        (Some(toml::Value::String(_)), Some(toml::Value::String(s))) => toml::Value::String(s),
        (Some(toml::Value::String(_)), _) => toml::Value::String(raw.to_string()),
        (Some(toml::Value::Float(_)), Some(toml::Value::Integer(i))) => toml::Value::Float(i as f64),
        (_, Some(v)) => v,
        (_, None) => toml::Value::String(raw.to_string()),
    }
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

    #[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Inner {
        alpha: f64,
        on: bool,
        horizon: Option<usize>,
        ids: Vec<u32>,
    }

    #[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Outer {
        run: String,
        router: String,
        steps: u64,
        inner: Inner,
    }

    fn set(base: &Outer, assignments: &[&str]) -> Result<Outer, ConfigFileError> {
        apply_assignments(base, &assignments.iter().map(|a| a.to_string()).collect::<Vec<_>>())
    }

    #[test]
    fn assignments_reach_every_field_in_its_type() {
        let base = Outer { inner: Inner { on: true, ..Default::default() }, ..Default::default() };
        let c = set(
            &base,
            &[
                "run=007",
                "router = tcp/10.0.0.2:7447",
                "steps=30000",
                "inner.alpha=5",
                "inner.on=false",
                "inner.horizon=250",
                "inner.ids=[3, 1]",
            ],
        )
        .unwrap();
        let want = Outer {
            run: "007".into(),
            router: "tcp/10.0.0.2:7447".into(),
            steps: 30_000,
            inner: Inner { alpha: 5.0, on: false, horizon: Some(250), ids: vec![3, 1] },
        };
        assert_eq!(c, want);
        // Booleans both ways, and later assignments win.
        assert!(set(&c, &["inner.on=true"]).unwrap().inner.on);
        assert_eq!(set(&c, &["steps=1", "steps=2"]).unwrap().steps, 2);
        assert_eq!(set(&c, &["run=\"quoted\""]).unwrap().run, "quoted");
    }

    #[test]
    fn bad_assignments_are_refused_naming_the_key() {
        let base = Outer::default();
        for (bad, names) in [
            ("inner.alhpa=1", "alhpa"),
            ("stepz=1", "stepz"),
            ("steps=many", "steps"),
            ("steps", "expected `section.key=value`"),
            ("inner..alpha=1", "inner..alpha"),
            ("run.deeper=1", "`run` is a value"),
            ("inner.on=maybe", "on"),
        ] {
            let err = set(&base, &[bad]).unwrap_err().to_string();
            assert!(err.contains(names), "{bad}: {err}");
        }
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
