//! `cemd up` supervises its children: an actor killed with SIGKILL is restarted at once, the
//! learner killed with SIGKILL comes back from its checkpoint, and the run completes with every
//! planned evaluation logged once and the restarts counted in `summary.json`; the memory of
//! every process is sampled into `rss.csv`.

use std::path::PathBuf;
use std::time::Duration;

use cemd_tests::{
    binary, component_pid, free_port, kill9, logged_steps, metrics_column, read_summary, restarted_component,
    wait_for_steps, Process,
};

/// Starts `cemd up` on the inverted pendulum, two actors, the env reward, in a fresh temporary
/// directory, with `keys` (top-level config lines) and `tables` (after `[learner]`) added. Returns
/// the directory (removed when dropped), the run directory and the launcher.
fn start_up(run: &str, keys: &str, tables: &str) -> (tempfile::TempDir, PathBuf, Process) {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let config = dir.path().join("up.toml");
    let text = format!(
        "run = \"{run}\"\nenv = \"inverted-pendulum\"\nactors = 2\nrun_dir = \"{}\"\n\
         router = \"tcp/127.0.0.1:{}\"\neval_episodes = 2\n{keys}\n[learner]\nreward_source = \"env\"\n{tables}",
        run_dir.display(),
        free_port(),
    );
    std::fs::write(&config, text).unwrap();
    let up = Process::start(&binary("cemd"), &["up".into(), "--config".into(), config.display().to_string()]);
    (dir, run_dir, up)
}

#[test]
fn killed_actor_and_learner_are_restarted_and_the_run_completes() {
    let keys = "total_env_steps = 7000\neval_every = 1000\ncheckpoint_every = 500\nrss_every_s = 1.0";
    let (_dir, run_dir, mut up) = start_up("supervision", keys, "");
    let components = run_dir.join("components");

    wait_for_steps(&run_dir, 2000, &mut up);
    let actor = component_pid(&components.join("actor-0.toml").display().to_string()).expect("actor-0 runs");
    kill9(actor);
    wait_for_steps(&run_dir, 4000, &mut up);
    let learner =
        component_pid(&components.join("learner.toml").display().to_string()).expect("the learner runs");
    kill9(learner);

    let status = up.wait(Duration::from_secs(300));
    assert!(status.success(), "the run did not complete:\n{}", up.output());
    let summary = read_summary(&run_dir);
    assert!(summary["restarts"]["actor-0"].as_u64().unwrap() >= 1, "{summary}");
    assert_eq!(summary["restarts"]["learner"], 1, "{summary}");
    assert!(summary["env_steps"].as_u64().unwrap() >= 7000, "{summary}");
    let steps = logged_steps(&run_dir);
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "env_steps not strictly increasing: {steps:?}");
    for planned in (1000..=7000).step_by(1000) {
        assert!(steps.contains(&planned), "no row at {planned}: {steps:?}");
    }
    let log = std::fs::read_to_string(run_dir.join("logs/learner.log")).unwrap();
    assert!(log.contains("resuming"), "the learner did not resume: {log}");
    // The memory of every process was sampled along the run, the restarted ones' included.
    let rss = std::fs::read_to_string(run_dir.join("rss.csv")).unwrap();
    let mut lines = rss.lines();
    let header = lines.next().unwrap();
    assert_eq!(header, "wall_s,env_steps,launcher_kib,learner_kib,actor-0_kib,actor-1_kib", "{rss}");
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.len() >= 5, "{rss}");
    let full = |row: &Vec<&str>| row[2..].iter().all(|kib| kib.parse::<u64>().is_ok_and(|k| k > 1000));
    assert!(rows.iter().filter(|r| full(r)).count() >= 3, "{rss}");
}

/// One actor of two killed with SIGKILL five times, ten thousand env steps apart: it is restarted
/// each time, the run completes, and the learner, fed by the other actor meanwhile, never waits
/// more than 2 s for data (`longest_data_wait_s` of every row and of the summary).
#[test]
fn an_actor_killed_five_times_never_stalls_the_learner_and_the_run_completes() {
    // One update per 200 env steps: the learner outpaces its actors and waits for their data (in
    // short stretches) all run long, so a stalled data stream would show in its waits.
    let (_dir, run_dir, mut up) = start_up(
        "actor-kills",
        "total_env_steps = 100000\neval_every = 10000",
        "[rate]\nupdates_per_insert = 0.005\n",
    );
    let actor_config = run_dir.join("components").join("actor-0.toml");
    wait_for_steps(&run_dir, 10_000, &mut up);
    let mut previous = None;
    for kill in 1..=5u64 {
        let pid = restarted_component(&actor_config, previous, &mut up, 60);
        kill9(pid);
        previous = Some(pid);
        wait_for_steps(&run_dir, 10_000 * (kill + 1), &mut up);
    }

    let status = up.wait(Duration::from_secs(300));
    assert!(status.success(), "the run did not complete:\n{}", up.output());
    let summary = read_summary(&run_dir);
    assert!(summary["restarts"]["actor-0"].as_u64().unwrap() >= 5, "{summary}");
    assert!(summary["env_steps"].as_u64().unwrap() >= 100_000, "{summary}");
    let longest = summary["longest_data_wait_s"].as_f64().unwrap();
    assert!(longest <= 2.0, "the learner waited {longest} s for data: {summary}");
    let waits = metrics_column(&run_dir, "longest_data_wait_s");
    eprintln!("restarts {}, longest data wait {longest:.3} s, per window {waits:?}", summary["restarts"]);
    assert!(waits.len() >= 10, "a wait logged with every evaluation: {waits:?}");
    assert!(waits.iter().all(|w| *w <= 2.0), "a window's wait exceeded 2 s: {waits:?}");
    assert!((longest - waits.iter().fold(0.0f64, |a, w| a.max(*w))).abs() < 1e-6, "{longest} {waits:?}");
    // The learner did wait for data (the metric measures something), after the warm-up.
    assert!(waits[1..].iter().any(|w| *w > 0.0), "the learner never waited: {waits:?}");
    let steps = logged_steps(&run_dir);
    for planned in (10_000..=100_000).step_by(10_000) {
        assert!(steps.contains(&planned), "no row at {planned}: {steps:?}");
    }
}
