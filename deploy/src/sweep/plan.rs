//! A sweep plan (`cemd sweep PLAN.toml`): tasks x methods x seeds, each run a [`UpConfig`] built
//! from the plan's shared settings and its per-task and per-method overrides.
//!
//! ```toml
//! name = "smoke"
//! tasks = ["inverted-pendulum"]
//! methods = ["cemd1", "cemd4"]   # "td3" or "sac" (env reward, an expert), a CEMD preset or a baseline
//!                                # ("bc", "bc-full", "sqil", "adril", "adril-balanced", "dac"),
//!                                # or "constant" (a constant reward: survival only); "sqil-sac",
//!                                # "adril-sac", "adril-balanced-sac": those baselines on SAC;
//!                                # "iq-learn" (on SAC, the only base it has)
//! seeds = [0, 1]               # or a table per method: { cemd2 = [0, 1, 2], default = [0, 1, 2, 3, 4] }
//! env_steps = 3000               # or a table per task: { hopper = 200000, default = 100000 }
//! demos = "experts"              # experts/<task>/demos.npz, or one file, or a table per task
//! jobs = 2                       # runs at once (one learner thread each)
//! eval_every = 5000              # evaluation schedule during training
//! eval_episodes = 10
//! final_episodes = 40            # the final policy's evaluation (return and true EMD)
//! [base]                         # any `cemd up --print-config` keys, for every run
//! [task.hopper]                  # ... for one task's runs
//! [method.cemd4]                 # ... for one method's runs
//! ```
//!
//! Overrides apply in that order (base, task, method); the plan's own keys (env, seed, demos,
//! steps, evaluation, run ids, directories) are set last, so a plan says each of them once.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use cemd_learner::{RewardSource, Variant};
use serde::{Deserialize, Serialize};

use crate::config::UpConfig;

/// One value for every run, or a table by name (a task's or a method's; `default` for the names
/// not in it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerName<T> {
    All(T),
    ByName(BTreeMap<String, T>),
}

impl<T: Clone + std::fmt::Debug> PerName<T> {
    /// The value for `name` (a `kind`: task or method) of the plan's key `what`.
    fn of(&self, kind: &str, name: &str, what: &str) -> anyhow::Result<T> {
        match self {
            PerName::All(v) => Ok(v.clone()),
            PerName::ByName(map) => {
                map.get(name).or_else(|| map.get("default")).cloned().with_context(|| {
                    format!("the plan's `{what}` names no value for {kind} `{name}` (and no `default`)")
                })
            }
        }
    }
}

/// The plan file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// The sweep's name: its results and work directories, and the prefix of every run id.
    pub name: String,
    pub tasks: Vec<String>,
    pub methods: Vec<String>,
    /// Seeds of every method, or per method (the paper runs fewer seeds of its ablations).
    pub seeds: PerName<Vec<u64>>,
    pub env_steps: PerName<u64>,
    /// `"experts"` for the shipped `experts/<task>/demos.npz`, a file, or a table per task. Absent:
    /// only methods that need none (`td3`) can run.
    #[serde(default)]
    pub demos: Option<PerName<String>>,
    /// Runs at once (each one learner thread, one reward server, its actors).
    #[serde(default = "default_jobs")]
    pub jobs: usize,
    #[serde(default = "default_eval_every")]
    pub eval_every: u64,
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    /// Episodes of the final policy's evaluation: Table 1's return and Table 2's true EMD.
    #[serde(default = "default_final_episodes")]
    pub final_episodes: usize,
    /// Checkpoint every this many updates, besides after each evaluation.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// Embedded routers listen on 127.0.0.1 from this port on, one port per job slot.
    #[serde(default = "default_port")]
    pub port: u16,
    /// `cemd up` keys for every run.
    #[serde(default)]
    pub base: toml::Table,
    /// `cemd up` keys per task.
    #[serde(default)]
    pub task: BTreeMap<String, toml::Table>,
    /// `cemd up` keys per method.
    #[serde(default)]
    pub method: BTreeMap<String, toml::Table>,
}

fn default_jobs() -> usize {
    2
}
fn default_eval_every() -> u64 {
    5000
}
fn default_eval_episodes() -> usize {
    10
}
fn default_final_episodes() -> usize {
    40
}
fn default_checkpoint_every() -> u64 {
    5000
}
fn default_port() -> u16 {
    7560
}

/// The methods a plan can name, and what each sets.
pub const METHODS: &[&str] = &[
    "td3",
    "sac",
    "cemd1",
    "cemd2",
    "cemd3",
    "cemd4",
    "bc",
    "bc-full",
    "sqil",
    "adril",
    "adril-balanced",
    "dac",
    "constant",
    "sqil-sac",
    "adril-sac",
    "adril-balanced-sac",
    "iq-learn",
];

/// The methods that run a baseline on SAC, as its authors did (pillbox ran SQIL and AdRIL on SAC):
/// the name without `-sac` is the variant.
const ON_SAC: &str = "-sac";

/// One run of the sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    pub task: String,
    pub method: String,
    pub seed: u64,
    /// `<task>/<method>/seed<k>`: where it lives under the work and results directories.
    pub rel_dir: PathBuf,
    /// Its whole configuration (run dir and router port are set when it is scheduled).
    pub config: UpConfig,
}

impl RunSpec {
    pub fn label(&self) -> String {
        format!("{} {} seed {}", self.task, self.method, self.seed)
    }
}

fn merge(into: &mut toml::Table, from: &toml::Table) {
    for (k, v) in from {
        match (into.get_mut(k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                into.insert(k.clone(), v.clone());
            }
        }
    }
}

impl Plan {
    pub fn read(path: &Path) -> anyhow::Result<Plan> {
        let plan: Plan = cemd_proto::config_file::load_toml(path)?;
        plan.check().with_context(|| format!("plan {}", path.display()))?;
        Ok(plan)
    }

    fn check(&self) -> anyhow::Result<()> {
        let id_ok =
            |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
        anyhow::ensure!(id_ok(&self.name), "name `{}` must be letters, digits, '-', '_' or '.'", self.name);
        anyhow::ensure!(
            !self.tasks.is_empty() && !self.methods.is_empty(),
            "tasks and methods must each name at least one"
        );
        for m in &self.methods {
            let seeds = self.seeds.of("method", m, "seeds")?;
            anyhow::ensure!(!seeds.is_empty(), "the plan's `seeds` names none for method `{m}`");
        }
        anyhow::ensure!(self.jobs >= 1, "jobs must be at least 1");
        anyhow::ensure!(self.final_episodes >= 1, "final_episodes must be at least 1");
        for m in &self.methods {
            if !METHODS.contains(&m.as_str()) {
                bail!("unknown method `{m}` (known: {})", METHODS.join(", "));
            }
        }
        for t in &self.tasks {
            cemd_actor::envs::make(t).with_context(|| format!("task `{t}`"))?;
        }
        for (what, keys) in [("task", self.task.keys()), ("method", self.method.keys())] {
            let names: Vec<&String> = keys.collect();
            for k in names {
                let listed = if what == "task" { self.tasks.contains(k) } else { self.methods.contains(k) };
                anyhow::ensure!(listed, "[{what}.{k}] overrides a {what} the plan does not run");
            }
        }
        Ok(())
    }

    /// The demonstrations of `task`'s runs, if the plan names any.
    pub fn demos_for(&self, task: &str) -> anyhow::Result<Option<PathBuf>> {
        let Some(demos) = &self.demos else { return Ok(None) };
        let named = demos.of("task", task, "demos")?;
        Ok(Some(if named == "experts" {
            PathBuf::from("experts").join(task).join("demos.npz")
        } else {
            PathBuf::from(named)
        }))
    }

    /// Every run, in plan order (task, then method, then seed), with its resolved configuration.
    pub fn runs(&self) -> anyhow::Result<Vec<RunSpec>> {
        let mut runs = Vec::new();
        for task in &self.tasks {
            let demos = self.demos_for(task)?;
            let steps = self.env_steps.of("task", task, "env_steps")?;
            for method in &self.methods {
                for seed in self.seeds.of("method", method, "seeds")? {
                    let mut table = toml::Table::try_from(UpConfig::default())?;
                    merge(&mut table, &self.base);
                    if let Some(t) = self.task.get(task) {
                        merge(&mut table, t);
                    }
                    if let Some(m) = self.method.get(method) {
                        merge(&mut table, m);
                    }
                    let mut config: UpConfig = table.try_into().with_context(|| {
                        format!("the overrides of {task} / {method} are not `cemd up` keys")
                    })?;
                    config.run = format!("{}-{task}-{method}-s{seed}", self.name);
                    config.env = task.clone();
                    config.seed = seed;
                    config.total_env_steps = steps;
                    config.eval_every = self.eval_every;
                    config.eval_episodes = self.eval_episodes;
                    config.checkpoint_every = self.checkpoint_every;
                    config.embedded_router = true;
                    config.demos = demos.clone();
                    match method.as_str() {
                        // An expert on the env's reward; "sac" trains it with SAC.
                        "td3" => config.learner.reward_source = RewardSource::Env,
                        "sac" => {
                            config.learner.reward_source = RewardSource::Env;
                            config.learner.algo = cemd_learner::Algo::Sac;
                        }
                        named => {
                            // A CEMD preset or a baseline: each its `Variant` of the same name,
                            // on SAC for the names that end in `-sac`.
                            let variant = match named.strip_suffix(ON_SAC) {
                                Some(variant) => {
                                    config.learner.algo = cemd_learner::Algo::Sac;
                                    variant
                                }
                                None => named,
                            };
                            config.learner.reward_source = RewardSource::Emd;
                            config.learner.variant = <Variant as clap::ValueEnum>::from_str(variant, true)
                                .map_err(anyhow::Error::msg)?;
                            // IQ-Learn exists on SAC only (a soft Q is what it learns).
                            if config.learner.variant == Variant::IqLearn {
                                config.learner.algo = cemd_learner::Algo::Sac;
                            }
                            if config.demos.is_none() {
                                bail!("method `{method}` needs demonstrations: the plan names none for `{task}`");
                            }
                        }
                    }
                    let rel_dir = PathBuf::from(task).join(method).join(format!("seed{seed}"));
                    runs.push(RunSpec { task: task.clone(), method: method.clone(), seed, rel_dir, config });
                }
            }
        }
        Ok(runs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(text: &str) -> anyhow::Result<Plan> {
        let plan: Plan = toml::from_str(text)?;
        plan.check()?;
        Ok(plan)
    }

    #[test]
    fn a_plan_expands_to_tasks_times_methods_times_seeds_with_overrides_in_order() {
        let p = plan(
            r#"
name = "t"
tasks = ["inverted-pendulum", "hopper"]
methods = ["cemd1", "cemd4", "td3"]
seeds = [3, 4]
env_steps = { hopper = 200000, default = 3000 }
demos = "experts"
[base]
actors = 3
exploration_noise = 0.2
[task.hopper.rate]
min_inserts = 25000
[method.cemd4]
actors = 1
"#,
        )
        .unwrap();
        let runs = p.runs().unwrap();
        assert_eq!(runs.len(), 12);
        let find = |t: &str, m: &str, s: u64| {
            runs.iter().find(|r| r.task == t && r.method == m && r.seed == s).unwrap()
        };
        let r = find("hopper", "cemd4", 4);
        assert_eq!(r.config.total_env_steps, 200_000);
        assert_eq!(r.config.actors, 1, "the method's override comes after base");
        assert_eq!(r.config.exploration_noise, 0.2);
        assert_eq!(r.config.rate.min_inserts, Some(25_000));
        assert_eq!(r.config.learner.variant, Variant::Cemd4);
        assert_eq!(r.config.demos.as_deref(), Some(Path::new("experts/hopper/demos.npz")));
        assert_eq!(r.rel_dir, PathBuf::from("hopper/cemd4/seed4"));
        assert_eq!(r.config.run, "t-hopper-cemd4-s4");
        let ip = find("inverted-pendulum", "td3", 3);
        assert_eq!((ip.config.total_env_steps, ip.config.actors), (3000, 3));
        assert_eq!(ip.config.learner.reward_source, RewardSource::Env);
        assert_eq!(ip.config.rate.min_inserts, None, "task overrides stay with their task");
        assert_eq!(ip.config.rate.for_task(&ip.task).min_inserts, Some(1000), "the task's preset");
    }

    #[test]
    fn bad_plans_are_refused_naming_what_is_wrong() {
        let base = "name = \"t\"\ntasks = [\"hopper\"]\nseeds = [0]\nenv_steps = 10\n";
        let err = |extra: &str| {
            format!("{:#}", plan(&format!("{base}{extra}")).and_then(|p| p.runs()).unwrap_err())
        };
        assert!(err("methods = [\"ppo\"]\n").contains("unknown method `ppo`"));
        assert!(err("methods = [\"cemd1\"]\n").contains("needs demonstrations"));
        assert!(err("methods = [\"td3\"]\n[method.cemd1]\nactors = 2\n").contains("[method.cemd1]"));
        assert!(err("methods = [\"td3\"]\n[base]\nactorz = 2\n").contains("actorz"));
        assert!(err("methods = [\"td3\"]\nenv_steps_typo = 1\n").contains("env_steps_typo"));
        let e = format!("{:#}", plan("name = \"t\"\ntasks = [\"hopper\", \"ant\"]\nmethods = [\"td3\"]\nseeds = [0]\nenv_steps = { hopper = 5 }\n").unwrap().runs().unwrap_err());
        assert!(e.contains("`ant`"), "{e}");
        assert!(err("methods = [\"td3\"]\ntasks2 = 1\n").contains("tasks2"));
        let no_seeds = "name = \"t\"\ntasks = [\"hopper\"]\nmethods = [\"td3\", \"cemd1\"]\nenv_steps = 10\nseeds = { td3 = [0] }\n";
        let e = format!("{:#}", plan(no_seeds).unwrap_err());
        assert!(e.contains("method `cemd1`"), "{e}");
    }

    #[test]
    fn a_baseline_named_with_sac_runs_its_variant_on_sac() {
        let p = plan("name = \"t\"\ntasks = [\"hopper\"]\nmethods = [\"sqil\", \"sqil-sac\", \"adril-sac\", \"adril-balanced-sac\", \"iq-learn\"]\nseeds = [0]\nenv_steps = 10\ndemos = \"experts\"\n")
            .unwrap();
        let runs = p.runs().unwrap();
        for (method, variant, algo) in [
            ("sqil", Variant::Sqil, cemd_learner::Algo::Td3),
            ("sqil-sac", Variant::Sqil, cemd_learner::Algo::Sac),
            ("adril-sac", Variant::Adril, cemd_learner::Algo::Sac),
            ("adril-balanced-sac", Variant::AdrilBalanced, cemd_learner::Algo::Sac),
            ("iq-learn", Variant::IqLearn, cemd_learner::Algo::Sac),
        ] {
            let r = runs.iter().find(|r| r.method == method).unwrap();
            assert_eq!((r.config.learner.variant, r.config.learner.algo), (variant, algo), "{method}");
            assert_eq!(r.rel_dir, PathBuf::from("hopper").join(method).join("seed0"));
            assert!(!r.config.uses_reward_server(), "{method}");
        }
    }

    #[test]
    fn td3_and_sac_are_experts_on_the_env_reward_each_on_its_own_base() {
        let p = plan("name = \"t\"\ntasks = [\"humanoid\"]\nmethods = [\"td3\", \"sac\"]\nseeds = [0]\nenv_steps = 10\n")
            .unwrap();
        for (method, algo) in [("td3", cemd_learner::Algo::Td3), ("sac", cemd_learner::Algo::Sac)] {
            let r = p.runs().unwrap().into_iter().find(|r| r.method == method).unwrap();
            assert_eq!(r.config.learner.reward_source, RewardSource::Env, "{method}");
            assert_eq!(r.config.learner.algo, algo, "{method}");
            assert_eq!(r.config.learner.method_name(), method);
            assert!(!r.config.uses_reward_server());
        }
    }

    #[test]
    fn every_baseline_is_a_method_of_its_own_variant_without_a_reward_server() {
        let p = plan(
            r#"
name = "t"
tasks = ["hopper"]
methods = ["sqil", "bc", "bc-full", "adril", "adril-balanced", "dac", "constant", "cemd4"]
seeds = [0]
env_steps = 10
demos = "experts"
"#,
        )
        .unwrap();
        let runs = p.runs().unwrap();
        for (method, variant, server) in [
            ("sqil", Variant::Sqil, false),
            ("bc", Variant::Bc, false),
            ("bc-full", Variant::BcFull, false),
            ("adril", Variant::Adril, false),
            ("adril-balanced", Variant::AdrilBalanced, false),
            ("dac", Variant::Dac, false),
            ("constant", Variant::Constant, false),
            ("cemd4", Variant::Cemd4, true),
        ] {
            let r = runs.iter().find(|r| r.method == method).unwrap();
            assert_eq!(r.config.learner.variant, variant, "{method}");
            assert_eq!(r.config.learner.reward_source, RewardSource::Emd, "{method}");
            assert_eq!(r.config.uses_reward_server(), server, "{method}");
            assert_eq!(r.config.learner.method_name(), method);
            assert_eq!(r.config.actor_processes(), if method.starts_with("bc") { 0 } else { 2 }, "{method}");
        }
        let without_demos =
            "name = \"t\"\ntasks = [\"hopper\"]\nmethods = [\"sqil\"]\nseeds = [0]\nenv_steps = 10\n";
        let err = format!("{:#}", plan(without_demos).unwrap().runs().unwrap_err());
        assert!(err.contains("needs demonstrations"), "{err}");
    }

    #[test]
    fn seeds_can_differ_by_method() {
        let p = plan(
            r#"
name = "t"
tasks = ["hopper"]
methods = ["cemd1", "cemd2"]
seeds = { cemd2 = [0, 1, 2], default = [0, 1, 2, 3, 4] }
env_steps = 10
demos = "experts"
"#,
        )
        .unwrap();
        let seeds = |m: &str| -> Vec<u64> {
            p.runs().unwrap().iter().filter(|r| r.method == m).map(|r| r.seed).collect()
        };
        assert_eq!(seeds("cemd1"), vec![0, 1, 2, 3, 4]);
        assert_eq!(seeds("cemd2"), vec![0, 1, 2]);
    }
}
