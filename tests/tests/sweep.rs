//! `cemd sweep` as a user runs it: a small plan killed with SIGKILL mid-sweep (the whole process
//! group, as the end of a session does) and rerun finishes every run, each metrics file continues
//! across the seam, and `cemd report` makes both tables and the figures from the results. Two
//! sweeps started together on one grid share its runs: each run is trained once.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use cemd_proto::demos::Demonstrations;
use cemd_tests::{binary, free_port, Process};

/// Three episodes of an inverted-pendulum-shaped demonstrator (obs 5, act 1) with rewards.
fn write_demos(path: &Path) {
    let (mut obs, mut act, mut rew, mut ends) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for e in 0..3 {
        for t in 0..200 {
            let x = (t as f32 * 0.05 + e as f32).sin() * 0.1;
            obs.extend_from_slice(&[x, 0.01 * x, 1.0 - x * x, x, 0.5 * x]);
            act.push((2.0 * x).clamp(-1.0, 1.0));
            rew.push(1.0);
        }
        ends.push(200 * (e + 1));
    }
    Demonstrations::new(5, 1, obs, act, ends, Some(rew)).unwrap().write_npz(path).unwrap();
}

fn summaries(results: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for method in ["cemd1", "cemd4"] {
        for seed in [0, 1] {
            let p = results
                .join("inverted-pendulum")
                .join(method)
                .join(format!("seed{seed}"))
                .join("summary.json");
            if p.is_file() {
                found.push(p);
            }
        }
    }
    found
}

/// Runs whose work directory holds a checkpoint.
fn checkpointed(work: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for method in ["cemd1", "cemd4"] {
        for seed in [0, 1] {
            let d = work.join("inverted-pendulum").join(method).join(format!("seed{seed}"));
            if d.join("checkpoint/progress.json").is_file() {
                found.push(d);
            }
        }
    }
    found
}

fn sweep_args(plan: &Path, results: &Path, work: &Path) -> Vec<String> {
    vec![
        "sweep".into(),
        plan.display().to_string(),
        "--results".into(),
        results.display().to_string(),
        "--work".into(),
        work.display().to_string(),
    ]
}

/// A grid of inverted-pendulum runs (`methods` x seeds 0 and 1) in a fresh directory: the
/// directory, its plan (with a free router port), results and work paths.
fn grid(
    name: &str,
    methods: &str,
    env_steps: u64,
    jobs: usize,
    final_episodes: usize,
) -> (tempfile::TempDir, PathBuf, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("demos.npz");
    write_demos(&demos);
    let (results, work) = (dir.path().join("results"), dir.path().join("work"));
    let plan = dir.path().join("plan.toml");
    std::fs::write(
        &plan,
        format!(
            r#"
name = "{name}"
tasks = ["inverted-pendulum"]
methods = {methods}
seeds = [0, 1]
env_steps = {env_steps}
demos = "{demos}"
jobs = {jobs}
eval_every = 1000
eval_episodes = 2
final_episodes = {final_episodes}
checkpoint_every = 500
port = {port}
[base]
actors = 1
"#,
            demos = demos.display(),
            port = free_port(),
        ),
    )
    .unwrap();
    (dir, plan, results, work)
}

#[test]
fn a_sweep_killed_mid_run_resumes_and_finishes_every_run_then_reports() {
    let (dir, plan, results, work) = grid("resume-test", r#"["cemd1", "cemd4"]"#, 3000, 2, 3);

    // Start the sweep in its own process group and kill the whole group once two runs have
    // checkpointed and not all are done.
    let mut first = Command::new(binary("cemd"));
    first.args(sweep_args(&plan, &results, &work)).env("CEMD_NO_PROGRESS", "1");
    std::os::unix::process::CommandExt::process_group(&mut first, 0);
    let log = dir.path().join("first.log");
    let out = std::fs::File::create(&log).unwrap();
    let mut child = first.stdout(out.try_clone().unwrap()).stderr(out).spawn().unwrap();
    let deadline = Instant::now() + Duration::from_secs(240);
    let killed_mid_run = loop {
        let ready = checkpointed(&work);
        if ready.len() >= 2 && summaries(&results).len() < 4 {
            break ready;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the sweep ended early:\n{}",
            std::fs::read_to_string(&log).unwrap()
        );
        assert!(
            Instant::now() < deadline,
            "no checkpoint within 240 s:\n{}",
            std::fs::read_to_string(&log).unwrap()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let status =
        Command::new("kill").args(["-s", "KILL", "--", &format!("-{}", child.id())]).status().unwrap();
    assert!(status.success());
    child.wait().unwrap();
    let interrupted: Vec<PathBuf> =
        killed_mid_run.into_iter().filter(|d| !d.join("summary.json").is_file()).collect();
    assert!(!interrupted.is_empty(), "every checkpointed run had already finished");

    // The status table sees the interruption without running anything.
    let status = Command::new(binary("cemd"))
        .args(sweep_args(&plan, &results, &work))
        .arg("--status")
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&status.stdout);
    assert!(status.status.success() && table.contains("interrupted"), "{table}");

    // Rerun: it finishes all four.
    let mut second = Process::start(&binary("cemd"), &sweep_args(&plan, &results, &work));
    let status = second.wait(Duration::from_secs(400));
    assert!(status.success(), "the rerun failed:\n{}", second.output());
    assert_eq!(summaries(&results).len(), 4, "{}", second.output());
    for d in &interrupted {
        let log = std::fs::read_to_string(d.join("logs/learner.log")).unwrap();
        assert!(log.contains("resuming"), "{} was not resumed: {log}", d.display());
    }
    for summary in summaries(&results) {
        let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
        assert!(s["env_steps"].as_u64().unwrap() >= 3000, "{s}");
        assert_eq!(s["final_episodes"], 3);
        assert!(s["final_return"].as_f64().unwrap() >= 1.0, "{s}");
        assert!(s["final_emd"].as_f64().unwrap() > 0.0, "{s}");
        assert_eq!(s["expert_return"].as_f64().unwrap(), 200.0, "the demonstrations' mean return: {s}");
        let csv = std::fs::read_to_string(summary.with_file_name("metrics.csv")).unwrap();
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = header.iter().position(|h| *h == "env_steps").unwrap();
        let steps: Vec<u64> =
            lines.map(|l| l.split(',').nth(col).unwrap().parse::<f64>().unwrap() as u64).collect();
        assert!(steps.windows(2).all(|w| w[0] < w[1]), "env_steps not strictly increasing: {steps:?}");
        assert_eq!(steps.first(), Some(&1000), "{steps:?}");
        assert!(*steps.last().unwrap() >= 3000, "{steps:?}");
        // One row per planned evaluation, none twice, none missing.
        assert_eq!(&steps[..3], &[1000, 2000, 3000], "{steps:?}");
        for c in ["eval_return", "eval_emd", "eval_rg_minus_rub", "bc_error"] {
            assert!(header.contains(&c), "metrics.csv lacks {c}");
        }
    }
    // A finished sweep rerun changes nothing.
    let before = std::fs::read(summaries(&results)[0].clone()).unwrap();
    let mut third = Process::start(&binary("cemd"), &sweep_args(&plan, &results, &work));
    assert!(third.wait(Duration::from_secs(60)).success(), "{}", third.output());
    assert!(third.output().contains("4 of 4 runs done"), "{}", third.output());
    assert_eq!(std::fs::read(summaries(&results)[0].clone()).unwrap(), before);

    // The report: both tables and the figures.
    let out = dir.path().join("report");
    let mut report = Process::start(
        &binary("cemd"),
        &["report".into(), results.display().to_string(), "--out".into(), out.display().to_string()],
    );
    assert!(report.wait(Duration::from_secs(120)).success(), "{}", report.output());
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(md.contains("Table 1") && md.contains("Table 2"), "{md}");
    let pngs = std::fs::read_dir(&out)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"))
        .count();
    assert!(pngs >= 3, "expected the figures beside REPORT.md, found {pngs} PNGs");
}

#[test]
fn two_sweeps_on_one_grid_train_each_run_once() {
    let (_dir, plan, results, work) = grid("shared-grid-test", r#"["cemd4"]"#, 2000, 1, 2);
    // Both sweeps queue the same two runs in the same order, so they meet on the first one.
    let first_port = free_port();
    let second_port = loop {
        let p = free_port();
        if p != first_port {
            break p;
        }
    };
    let start = |port: u16| {
        let mut args = sweep_args(&plan, &results, &work);
        args.extend(["--port".into(), port.to_string()]);
        Process::start(&binary("cemd"), &args)
    };
    let (mut a, mut b) = (start(first_port), start(second_port));
    let (status_a, status_b) = (a.wait(Duration::from_secs(400)), b.wait(Duration::from_secs(400)));
    let logs = format!("first:\n{}\nsecond:\n{}", a.output(), b.output());
    assert!(status_a.success() && status_b.success(), "{logs}");
    assert_eq!(summaries(&results).len(), 2, "{logs}");
    // Every run was trained by exactly one of them, from scratch, and none failed.
    let trained: Vec<&str> = logs.lines().filter(|l| l.starts_with("done: ")).collect();
    assert_eq!(trained.len(), 2, "{logs}");
    let mut labels: Vec<&str> = trained.iter().map(|l| l.split(" (return").next().unwrap()).collect();
    labels.sort();
    labels.dedup();
    assert_eq!(labels.len(), 2, "a run was trained twice: {logs}");
    assert!(logs.contains("skipped: "), "the sweeps never met on a run: {logs}");
    assert!(!logs.lines().any(|l| l.starts_with("failed: ")), "{logs}");
    let trained_dirs = checkpointed(&work);
    assert_eq!(trained_dirs.len(), 2, "{trained_dirs:?}");
    for d in trained_dirs {
        assert!(!d.join("failed.txt").exists(), "{}", d.display());
        let log = std::fs::read_to_string(d.join("logs/learner.log")).unwrap();
        assert!(!log.contains("resuming"), "{} was trained twice: {log}", d.display());
    }
}
