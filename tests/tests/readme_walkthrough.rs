//! The commands of the README and of the `docs/` pages run as written, one after another, the way a
//! new user would: README.md first, then the pages in the order of `cemd_tests::readme::PAGES`
//! (a page in docs/ that is not listed there fails the test), in a scratch directory holding a
//! copy of the shipped experts (`cemd expert` and the sweep write there), each checked for what
//! its page says it makes. Runs are shortened (`--steps`, see [`handle`]), every router gets a port
//! of the test's own (`--port`, or the configs of `make_certs`), and a command this test does not
//! run names the test that does; a command neither runs nor names fails the test, so a new line in
//! a page needs one. Failures name the page and line (`docs/running.md line 12`).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use cemd_proto::demos::Demonstrations;
use cemd_tests::readme::{readme_block, readme_commands, Location};
use cemd_tests::{binary, free_port, Process};

/// What the walkthrough does with one command of the pages.
enum Handling {
    /// Run it with these flags set (a shorter run, a port of the test's own), after `before` made
    /// what the pages made in a line no test runs; then check what it made.
    Run { flags: Vec<(&'static str, String)>, before: Option<fn(&Walk)>, check: fn(&Walk, &Output) },
    /// Part of the "across machines" section, run together by [`across_machines`].
    AcrossMachines,
    /// Another test runs it (named).
    Elsewhere(&'static str),
}

/// The scratch directory and its ports.
struct Walk {
    dir: PathBuf,
    port: u16,
}

impl Walk {
    fn path(&self, rel: &str) -> PathBuf {
        self.dir.join(rel)
    }

    fn toml(&self, rel: &str) -> toml::Table {
        let text = std::fs::read_to_string(self.path(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
        toml::from_str(&text).unwrap_or_else(|e| panic!("{rel}: {e}"))
    }

    fn summary(&self, rel: &str) -> serde_json::Value {
        let text = std::fs::read_to_string(self.path(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{rel}: {e}"))
    }
}

fn command_of(words: &[String], dir: &Path) -> Command {
    let mut c = Command::new(binary(&words[0]));
    c.args(&words[1..]).current_dir(dir).env("CEMD_NO_PROGRESS", "1").env("CEMD_WORK", dir.join("work"));
    c
}

/// `words` with `flag`'s value replaced by `value`, or both appended where it is not given.
fn with_flag(mut words: Vec<String>, flag: &str, value: &str) -> Vec<String> {
    match words.iter().position(|w| w == flag) {
        Some(i) => words[i + 1] = value.to_string(),
        None => words.extend([flag.to_string(), value.to_string()]),
    }
    words
}

/// How the walkthrough treats the command `line` of a page.
fn handle(line: &str, walk: &Walk) -> Handling {
    let run = |flags: Vec<(&'static str, String)>, check: fn(&Walk, &Output)| Handling::Run {
        flags,
        before: None,
        check,
    };
    let port = ("--port", walk.port.to_string());
    let steps = |n: u64| vec![("--steps", n.to_string()), port.clone()];
    if line.starts_with("cemd quickstart") {
        Handling::Elsewhere("quickstart.rs")
    } else if line == "cemd up --env hopper --demos experts/hopper/demos.npz" {
        run(steps(1000), |w, _| {
            assert!(w.summary("runs/cemd/summary.json")["env_steps"].as_u64().unwrap() >= 1000);
            assert_eq!(w.toml("runs/cemd/cemd.toml")["env"].as_str(), Some("hopper"));
        })
    } else if line == "cemd up --print-config" {
        // `> run.toml`
        run(vec![], |w, out| {
            std::fs::write(w.path("run.toml"), &out.stdout).unwrap();
            let printed = w.toml("run.toml");
            assert!(printed.contains_key("total_env_steps") && printed.contains_key("reward"), "{printed}");
        })
    } else if line.starts_with("cemd up --config run.toml") {
        run(steps(1000), |w, _| {
            let c = w.toml("runs/cemd/cemd.toml");
            assert_eq!(c["env"].as_str(), Some("hopper"));
            assert_eq!(c["reward"]["alpha"].as_float(), Some(4.0), "--set reward.alpha=4");
            assert_eq!(c["expert"]["state_only"].as_bool(), Some(true));
            assert_eq!(c["total_env_steps"].as_integer(), Some(1000));
        })
    } else if line == "cemd expert --env inverted-pendulum --steps 5000" {
        // As written: its first evaluation, at 5000 steps, makes the best policy the next line records.
        run(vec![port], |w, _| {
            assert!(w.path("runs/expert/best_policy.safetensors").is_file(), "no best policy");
            let demos = Demonstrations::<f32>::read_npz(w.path("runs/expert/demos.npz")).unwrap();
            assert_eq!(demos.num_episodes(), 5);
        })
    } else if line.starts_with("cemd demos record --policy runs/expert/best_policy.safetensors") {
        run(vec![], |w, _| {
            let demos = Demonstrations::<f32>::read_npz(w.path("demos.npz")).unwrap();
            assert_eq!(demos.num_episodes(), 5);
            assert_eq!(demos.observation(0).len(), 5, "the cart-pole's observation");
        })
    } else if line.starts_with("cemd up --env inverted-pendulum --demos demos.npz --variant cemd4") {
        run(steps(2000), |w, _| {
            let c = w.toml("runs/cemd/cemd.toml");
            assert_eq!(c["learner"]["variant"].as_str(), Some("cemd4"));
            assert_eq!(c["reward"]["beta"].as_float(), Some(20.0));
            let s = w.summary("runs/cemd/summary.json");
            assert!(s["updates"].as_u64().unwrap() > 0, "{s}");
        })
    } else if line == "cemd sweep plan.toml" {
        run(vec![], |w, _| {
            for method in ["cemd1", "cemd4"] {
                for seed in [0, 1] {
                    let s = w.summary(&format!(
                        "results/smoke/inverted-pendulum/{method}/seed{seed}/summary.json"
                    ));
                    assert_eq!(s["final_episodes"].as_u64(), Some(40), "{s}");
                    assert!(s["final_emd"].as_f64().is_some_and(f64::is_finite), "{s}");
                }
            }
            // The plan's task override reached its runs.
            let c = w.toml("results/smoke/inverted-pendulum/cemd4/seed0/config.toml");
            assert_eq!(c["rate"]["min_inserts"].as_integer(), Some(500));
        })
    } else if line == "cemd sweep plan.toml --status" {
        run(vec![], |_, out| {
            let table = String::from_utf8_lossy(&out.stdout);
            assert_eq!(table.matches("| done |").count(), 4, "{table}");
            assert!(table.contains("4 of 4 runs done"), "{table}");
        })
    } else if line == "cemd report results/smoke" {
        run(vec![], |w, _| {
            let report = std::fs::read_to_string(w.path("results/smoke/REPORT.md")).unwrap();
            assert!(
                report.contains("## Table 1: final return") && report.contains("| inverted-pendulum |"),
                "{report}"
            );
        })
    } else if line == "cemd report results/smoke --json" {
        run(vec![], |_, out| {
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the report as JSON");
            assert!(v.to_string().contains("cemd4"), "{v}");
        })
    } else if line.starts_with("cemd evaluate --env inverted-pendulum") {
        run(vec![], |_, out| {
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
            assert_eq!(v["episodes"].as_u64(), Some(10));
            // The shipped expert balances for the whole horizon (its card: 1000 in every episode).
            assert!(v["mean_return"].as_f64().unwrap() > 999.0, "{v}");
            assert!(v["mean_emd"].as_f64().is_some_and(|e| e.is_finite() && e >= 0.0), "{v}");
        })
    } else if line.starts_with("cemd demos inspect experts/inverted-pendulum/demos.npz") {
        run(vec![], |_, out| {
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(text.contains("5 episodes") && text.contains("fits task inverted-pendulum"), "{text}");
        })
    } else if line == "cemd experts verify" {
        run(vec![], |_, _| {})
    } else if line.starts_with("cemd router --listen")
        || line.starts_with("cemd-reward-server run --run exp1")
        || line.starts_with("cemd-learner run --run exp1")
        || line.starts_with("cemd-actor run --run exp1")
    {
        Handling::AcrossMachines
    } else if line.starts_with("cemd up") && line.contains("--secure") {
        Handling::Elsewhere("security.rs (a secured cemd up run)")
    } else if line
        == "cemd up --env hopper --demos experts/hopper/demos.npz --zenoh-config deploy/compose/certs/local"
    {
        // The router's port is in the configs `make_certs` writes.
        Handling::Run {
            flags: vec![("--steps", "1000".into())],
            before: Some(make_certs),
            check: |w, _| {
                assert!(w.summary("runs/cemd/summary.json")["env_steps"].as_u64().unwrap() >= 1000);
                assert!(w.path("deploy/compose/certs/local/router.json5").is_file());
            },
        }
    } else if line == "cemd-reward-server score --demos demos.npz --rollout rollout.npz --json" {
        Handling::Run {
            flags: vec![],
            before: Some(record_rollout),
            check: |_, out| {
                let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
                for key in ["emd_greedy", "emd_exact"] {
                    assert!(v[key].as_f64().is_some_and(|x| x.is_finite() && x >= 0.0), "{key}: {}", v[key]);
                }
                // One reward per step of the episode, each in [0, alpha] (alpha 5 by default).
                let r_g = v["r_g"].as_array().expect("r_g per step");
                assert!(!r_g.is_empty() && r_g.len() == v["greedy_cost"].as_array().unwrap().len());
                assert!(r_g.iter().all(|r| r.as_f64().is_some_and(|r| (0.0..=5.0).contains(&r))));
            },
        }
    } else {
        panic!("command `{line}`: the walkthrough neither runs it nor names the test that does")
    }
}

/// Runs `words` in the scratch directory and asserts it succeeded; `at` says where it comes from.
fn run_checked(walk: &Walk, words: &[String], at: &dyn std::fmt::Display) -> Output {
    let out = command_of(words, &walk.dir).output().unwrap();
    assert!(
        out.status.success(),
        "{at}: `{}` failed:\n{}{}",
        words.join(" "),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The "across machines" section on one machine: a router, then the reward server, the learner and
/// two actors started by hand against it, in the section's words but for the endpoint (loopback,
/// a port of the test's own), a short run and hopper's shipped demonstrations as `demos.npz`.
fn across_machines(walk: &Walk, lines: &[(Location, Vec<String>)]) {
    let dir = walk.path("across");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(walk.path("experts/hopper/demos.npz"), dir.join("demos.npz")).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let localize = |words: &[String]| -> Vec<String> {
        words.iter().map(|w| if w.starts_with("tcp/") { endpoint.clone() } else { w.clone() }).collect()
    };
    let mut started = Vec::new();
    let mut learner = None;
    for (at, words) in lines {
        let words = localize(words);
        if words[0] == "cemd-learner" {
            learner = Some((*at, with_flag(words, "--steps", "1000")));
            continue;
        }
        started.push(Process::start_in(&dir, &binary(&words[0]), &words[1..]));
        if words[0] == "cemd" {
            std::thread::sleep(Duration::from_secs(1)); // the router first
        }
    }
    let (at, words) = learner.expect("the pages start a learner by hand");
    let mut learner = Process::start_in(&dir, &binary(&words[0]), &words[1..]);
    let status = learner.wait(Duration::from_secs(180));
    assert!(
        status.success(),
        "{at}: the learner started by hand failed:\n{}\nothers:\n{}",
        learner.output(),
        started.iter().map(|p| p.output()).collect::<Vec<_>>().join("\n---\n")
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("runs/default/summary.json")).unwrap())
            .unwrap();
    assert!(summary["env_steps"].as_u64().unwrap() >= 1000, "{summary}");
    for mut p in started {
        p.kill9();
    }
    let at: Vec<String> = lines.iter().map(|(at, _)| at.to_string()).collect();
    eprintln!("{} (across machines): ok", at.join(", "));
}

#[test]
fn the_readmes_commands_run_as_written_and_make_what_it_says() {
    let scratch = tempfile::tempdir().unwrap();
    let walk = Walk { dir: scratch.path().to_path_buf(), port: free_port() };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    // A copy, not a link: the pages' commands write experts/ and results/ where they run.
    let copied = Command::new("cp").arg("-r").arg(root.join("experts")).arg(&walk.dir).status().unwrap();
    assert!(copied.success());
    // The pages' plan, with a router port of this test's own (a top-level key, before the tables).
    let plan = readme_block("# plan.toml").expect("a `# plan.toml` block in README.md or docs/");
    let plan = plan.replacen("\n[base]", &format!("\nport = {}\n[base]", free_port()), 1);
    std::fs::write(walk.path("plan.toml"), plan).unwrap();

    let commands = readme_commands();
    let mut across = Vec::new();
    let mut ran = 0;
    for (at, words) in &commands {
        let line = words.join(" ");
        match handle(&line, &walk) {
            Handling::Elsewhere(test) => eprintln!("{at}: `{line}`: run by {test}"),
            Handling::AcrossMachines => across.push((*at, words.clone())),
            Handling::Run { flags, before, check } => {
                if let Some(before) = before {
                    before(&walk);
                }
                let words =
                    flags.into_iter().fold(words.clone(), |w, (flag, value)| with_flag(w, flag, &value));
                let out = run_checked(&walk, &words, at);
                check(&walk, &out);
                ran += 1;
                eprintln!("{at}: `{}`: ok", words.join(" "));
            }
        }
    }
    across_machines(&walk, &across);
    assert!(ran >= 15, "only {ran} commands of the pages ran");
}

/// `deploy/compose/certs.sh deploy/compose/certs`, the pages' line before their
/// `--zenoh-config` one, with the loopback configs moved to a port of this test's own.
fn make_certs(walk: &Walk) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let out = walk.path("deploy/compose/certs");
    let status = Command::new(root.join("deploy/compose/certs.sh")).arg(&out).output().unwrap();
    assert!(status.status.success(), "certs.sh: {}", String::from_utf8_lossy(&status.stderr));
    let port = free_port();
    for entry in std::fs::read_dir(out.join("local")).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, text.replace("127.0.0.1:7447", &format!("127.0.0.1:{port}"))).unwrap();
    }
}

/// `rollout.npz` for the pages' scoring line: one episode of the expert trained above.
fn record_rollout(walk: &Walk) {
    let words: Vec<String> =
        "cemd demos record --policy runs/expert/best_policy.safetensors --env inverted-pendulum --episodes 1 --out rollout.npz"
            .split(' ')
            .map(String::from)
            .collect();
    run_checked(walk, &words, &"record_rollout (the scoring line's rollout.npz)");
}
