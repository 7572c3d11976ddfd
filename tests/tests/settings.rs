//! One configuration story across the binaries: every component command takes `--config FILE`,
//! shorthand flags and `--set section.key=value` (any field, booleans both ways, later wins), and
//! `--print-config` shows what resolved. Checked by parsing the printed TOML, not by the code's own
//! printer: each value is looked up by its path in what the binary printed.

use std::process::Command;

use cemd_tests::binary;

/// `binary args...`'s stdout as TOML; panics with stderr if it fails.
fn printed(bin: &str, args: &[&str]) -> toml::Table {
    let out = Command::new(binary(bin)).args(args).output().unwrap();
    assert!(out.status.success(), "{bin} {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    toml::from_str(&text).unwrap_or_else(|e| panic!("{bin} {args:?} printed no TOML ({e}):\n{text}"))
}

/// The stderr of a run that must fail.
fn refused(bin: &str, args: &[&str]) -> String {
    let out = Command::new(binary(bin)).args(args).output().unwrap();
    assert!(!out.status.success(), "{bin} {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn at<'a>(table: &'a toml::Table, path: &str) -> &'a toml::Value {
    let mut parts = path.split('.');
    let mut value = table.get(parts.next().unwrap()).unwrap_or_else(|| panic!("no `{path}` in {table}"));
    for part in parts {
        value = value.get(part).unwrap_or_else(|| panic!("no `{path}` in {table}"));
    }
    value
}

/// A component command and one key of each kind its config has.
struct Case {
    bin: &'static str,
    command: &'static [&'static str],
    text: &'static str,
    float: &'static str,
    flag: &'static str,
    /// An integer in a section.
    nested: &'static str,
}

const fn case(
    bin: &'static str,
    command: &'static [&'static str],
    [text, float, flag, nested]: [&'static str; 4],
) -> Case {
    Case { bin, command, text, float, flag, nested }
}

const COMMANDS: [Case; 5] = [
    case("cemd", &["up"], ["env", "reward.alpha", "expert.state_only", "learner.batch_size"]),
    case("cemd", &["node", "learner"], ["env", "reward.beta", "expert.standardize", "rate.slack_inserts"]),
    case("cemd-learner", &["run"], ["service.env", "learner.gamma", "service.resume", "learner.batch_size"]),
    case(
        "cemd-reward-server",
        &["run"],
        ["env", "reward.mass_epsilon", "expert.state_only", "expert.subsample"],
    ),
    case(
        "cemd-actor",
        &["run"],
        ["rollout.env", "rollout.exploration_noise", "wait_for_learner", "rollout.num_envs"],
    ),
];

#[test]
fn every_component_command_sets_any_key_and_prints_what_resolved() {
    for Case { bin, command, text, float, flag, nested } in COMMANDS {
        let sets = [
            format!("{text}=hopper"),
            format!("{float}=3"),
            format!("{flag}=true"),
            format!("{flag}=false"),
            format!("{nested}=7"),
        ];
        let mut args: Vec<&str> = command.to_vec();
        for s in &sets {
            args.extend(["--set", s]);
        }
        args.push("--print-config");
        let t = printed(bin, &args);
        let what = format!("{bin} {command:?}");
        assert_eq!(at(&t, text).as_str(), Some("hopper"), "{what}");
        assert_eq!(at(&t, float).as_float(), Some(3.0), "{what}: an integer given for a float key");
        assert_eq!(at(&t, flag).as_bool(), Some(false), "{what}: the later of true and false wins");
        assert_eq!(at(&t, nested).as_integer(), Some(7), "{what}");
        // And the other way round.
        let mut args: Vec<&str> = command.to_vec();
        args.extend(["--set", &sets[3], "--set", &sets[2], "--print-config"]);
        assert_eq!(at(&printed(bin, &args), flag).as_bool(), Some(true), "{what}");

        // A key the config does not have, and a value of the wrong type, are refused by name.
        let mut args: Vec<&str> = command.to_vec();
        args.extend(["--set", "no_such.key=1", "--print-config"]);
        let err = refused(bin, &args);
        assert!(err.contains("no_such"), "{what}: {err}");
        let bad = format!("{nested}=many");
        let mut args: Vec<&str> = command.to_vec();
        args.extend(["--set", &bad, "--print-config"]);
        let err = refused(bin, &args);
        let leaf = nested.rsplit('.').next().unwrap();
        assert!(err.contains(leaf) && err.contains("many"), "{what}: {err}");
    }
}

#[test]
fn the_file_then_the_shorthands_then_set_later_wins() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("up.toml");
    std::fs::write(&file, "env = \"hopper\"\nseed = 4\nactors = 3\n[reward]\nalpha = 2.0\n").unwrap();
    let f = file.to_str().unwrap();
    let t = printed("cemd", &["up", "--config", f, "--seed", "9", "--set", "actors=5", "--print-config"]);
    assert_eq!(at(&t, "env").as_str(), Some("hopper"), "from the file");
    assert_eq!(at(&t, "reward.alpha").as_float(), Some(2.0), "from the file");
    assert_eq!(at(&t, "seed").as_integer(), Some(9), "the shorthand over the file");
    assert_eq!(at(&t, "actors").as_integer(), Some(5), "--set over the file");
    let t = printed("cemd", &["up", "--config", f, "--seed", "9", "--set", "seed=11", "--print-config"]);
    assert_eq!(at(&t, "seed").as_integer(), Some(11), "--set over the shorthand");

    // The reward server's settings the issue found unsettable: alpha, beta, standardisation,
    // mass epsilon, and state-only both ways.
    let t = printed(
        "cemd-reward-server",
        &[
            "run",
            "--set",
            "reward.alpha=5.5",
            "--set",
            "reward.beta=2",
            "--set",
            "expert.standardize=false",
            "--set",
            "reward.mass_epsilon=0",
            "--set",
            "expert.state_only=true",
            "--set",
            "expert.state_only=false",
            "--print-config",
        ],
    );
    assert_eq!(at(&t, "reward.alpha").as_float(), Some(5.5));
    assert_eq!(at(&t, "reward.beta").as_float(), Some(2.0));
    assert_eq!(at(&t, "expert.standardize").as_bool(), Some(false));
    assert_eq!(at(&t, "reward.mass_epsilon").as_float(), Some(0.0));
    assert_eq!(at(&t, "expert.state_only").as_bool(), Some(false));

    // A shorthand is the same assignment: `--shard 1/3` and `--set shard={...}` agree.
    let a = printed("cemd-reward-server", &["run", "--shard", "1/3", "--print-config"]);
    let b =
        printed("cemd-reward-server", &["run", "--set", "shard={ index = 1, count = 3 }", "--print-config"]);
    assert_eq!(at(&a, "shard"), at(&b, "shard"));
    assert_eq!(at(&a, "shard.count").as_integer(), Some(3));
}

/// Expert-set settings no expert set can be built with are refused by `cemd up` before any
/// process starts (nothing is written to the run directory), naming the setting.
#[test]
fn up_refuses_impossible_expert_settings_before_starting_anything() {
    let demos = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experts/hopper/demos.npz");
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let port = cemd_tests::free_port().to_string();
    for (set, named) in [("expert.min_std=-1", "min_std -1"), ("expert.subsample=0", "subsample")] {
        let args = ["up", "--env", "hopper", "--steps", "2000", "--set", set, "--port", &port];
        let mut args = args.to_vec();
        args.extend(["--demos", demos.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()]);
        let err = refused("cemd", &args);
        assert!(err.contains(named), "{set}: {err}");
        assert!(!run_dir.exists(), "{set}: the run directory was created before the refusal");
    }
}
