//! Where a sweep writes down the plan that made its results. `RESULTS/plan.toml` is the protocol
//! a reader of the results wants, so a plan only replaces it when it covers every run the recorded
//! one names (the grid grew by a slice); a plan that runs a part of it (a private copy that splits
//! the grid between two sweeps, a retry of one run) is kept beside it, under
//! `RESULTS/plans/<file stem>-<content hash>.toml`, and the recorded protocol stays.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::plan::Plan;

/// Records `text` (the plan file as given, read from `given`) in `results`; returns where it went.
pub fn record_plan(results: &Path, given: &Path, text: &[u8], plan: &Plan) -> anyhow::Result<PathBuf> {
    let main = results.join("plan.toml");
    let replaces = match std::fs::read(&main) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => true,
        Err(e) => return Err(e).with_context(|| format!("reading {}", main.display())),
        Ok(old) if old == text => true,
        // A recorded plan that no longer parses describes nothing: the given one replaces it.
        Ok(_) => match Plan::read(&main).and_then(|old| run_dirs(&old)) {
            Ok(old) => old.is_subset(&run_dirs(plan)?),
            Err(_) => true,
        },
    };
    let target = if replaces {
        main
    } else {
        let stem =
            given.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "plan".into());
        let dir = results.join("plans");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        dir.join(format!("{stem}-{:016x}.toml", fnv1a(text)))
    };
    cemd_proto::durable::write_atomic(&target, text)?;
    Ok(target)
}

/// The `<task>/<method>/seed<k>` of every run a plan names.
fn run_dirs(plan: &Plan) -> anyhow::Result<BTreeSet<PathBuf>> {
    Ok(plan.runs()?.into_iter().map(|r| r.rel_dir).collect())
}

/// FNV-1a, 64 bits: a stable name for a plan's contents (not a security hash).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
}

#[cfg(test)]
mod tests {
    use super::*;

    const FULL: &str = r#"name = "p"
tasks = ["hopper", "halfcheetah"]
methods = ["cemd1", "cemd4"]
seeds = [0, 1]
env_steps = 1000
demos = "experts"
"#;

    fn write_plan(dir: &Path, name: &str, text: &str) -> (PathBuf, Plan) {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let plan = Plan::read(&path).unwrap();
        (path, plan)
    }

    fn record(results: &Path, dir: &Path, name: &str, text: &str) -> PathBuf {
        let (path, plan) = write_plan(dir, name, text);
        record_plan(results, &path, text.as_bytes(), &plan).unwrap()
    }

    #[test]
    fn a_part_of_the_recorded_plan_is_kept_beside_it_and_a_grown_plan_replaces_it() {
        let dir = tempfile::tempdir().unwrap();
        let results = dir.path().join("results");
        std::fs::create_dir_all(&results).unwrap();
        let main = results.join("plan.toml");

        assert_eq!(record(&results, dir.path(), "full.toml", FULL), main);
        assert_eq!(std::fs::read_to_string(&main).unwrap(), FULL);

        // A private copy running one task: the protocol stays, the copy is kept beside it.
        let part = FULL.replace(r#"tasks = ["hopper", "halfcheetah"]"#, r#"tasks = ["hopper"]"#);
        let kept = record(&results, dir.path(), "mine.toml", &part);
        assert_eq!(kept.parent().unwrap(), results.join("plans"));
        assert!(kept.file_name().unwrap().to_string_lossy().starts_with("mine-"), "{}", kept.display());
        assert_eq!(std::fs::read_to_string(&kept).unwrap(), part);
        assert_eq!(std::fs::read_to_string(&main).unwrap(), FULL);
        // The same copy again lands on the same file; a different one on another.
        assert_eq!(record(&results, dir.path(), "mine.toml", &part), kept);
        let other = part.replace("seeds = [0, 1]", "seeds = [1]");
        assert_ne!(record(&results, dir.path(), "mine.toml", &other), kept);

        // Overlapping but not covering (a new task, one fewer method): still a part.
        let sideways = FULL
            .replace(r#"methods = ["cemd1", "cemd4"]"#, r#"methods = ["cemd1"]"#)
            .replace(r#"tasks = ["hopper", "halfcheetah"]"#, r#"tasks = ["hopper", "halfcheetah", "ant"]"#);
        assert_ne!(record(&results, dir.path(), "side.toml", &sideways), main);
        assert_eq!(std::fs::read_to_string(&main).unwrap(), FULL);

        // The next slice (a task and a seed more, with a comment changed): it replaces the protocol.
        let grown = format!(
            "# slice 2\n{}",
            FULL.replace(
                r#"tasks = ["hopper", "halfcheetah"]"#,
                r#"tasks = ["hopper", "halfcheetah", "ant"]"#
            )
            .replace("seeds = [0, 1]", "seeds = [0, 1, 2]")
        );
        assert_eq!(record(&results, dir.path(), "full.toml", &grown), main);
        assert_eq!(std::fs::read_to_string(&main).unwrap(), grown);
    }

    #[test]
    fn a_recorded_plan_that_no_longer_parses_is_replaced() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("plan.toml"), "ignored = true\n").unwrap();
        assert_eq!(record(dir.path(), dir.path(), "full.toml", FULL), dir.path().join("plan.toml"));
        assert_eq!(std::fs::read_to_string(dir.path().join("plan.toml")).unwrap(), FULL);
    }
}
