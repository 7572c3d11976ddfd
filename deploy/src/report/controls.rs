//! "Against controls" (`cemd report DIR --controls CDIR`): each finished run of DIR beside its
//! control, the finished run of the same task, method and seed in a controls directory (the first
//! that has one, in the order given). An experiment that changes one setting compares this way:
//! per seed, in fractions of the expert's return, with Welch's and the exact rank-sum test of the
//! two groups beside the mean difference.

use std::fmt::Write as _;

use super::stats::{exact_rank_sum_p, mean, welch_t_test};
use super::tables::format_p;
use super::{Results, Summary};

/// One run and its control, each as its final return over the expert's.
#[derive(Debug, Clone, PartialEq)]
pub struct Pair {
    pub task: String,
    pub method: String,
    pub seed: i64,
    pub run: f64,
    pub control: f64,
    /// The directory the control came from.
    pub control_dir: String,
}

fn normalised(s: &Summary) -> Option<f64> {
    let (r, e) = (s.final_return?, s.expert_return?);
    (e.is_finite() && e != 0.0 && r.is_finite()).then_some(r / e)
}

/// Every finished run of `results` that has a finished control; runs without one are left out
/// (the section says how many).
pub fn pairs(results: &Results, controls: &[Results]) -> Vec<Pair> {
    let mut out = Vec::new();
    for (_, s) in results.finished() {
        let Some(run) = normalised(s) else { continue };
        let found = controls.iter().find_map(|c| {
            c.finished()
                .find(|(_, cs)| cs.task == s.task && cs.method == s.method && cs.seed == s.seed)
                .and_then(|(_, cs)| Some((normalised(cs)?, c.dir.display().to_string())))
        });
        if let Some((control, control_dir)) = found {
            out.push(Pair {
                task: s.task.clone(),
                method: s.method.clone(),
                seed: s.seed,
                run,
                control,
                control_dir,
            });
        }
    }
    out
}

/// The section: a row per (task, method) with each seed's pair, the mean difference and the tests.
pub fn markdown(results: &Results, pairs: &[Pair]) -> String {
    let mut md = String::from("\n## Against controls\n\n");
    let without = results.finished().count() - pairs.len();
    let _ = writeln!(
        md,
        "Final return over the expert's, each run beside its control (the same task, method and seed \
         in the controls directory named). Difference: run - control, per seed, then the mean. Welch's \
         t-test and the exact rank-sum test compare the two groups (two-sided; 3 against 3 cannot go \
         below p = 0.1 in the rank test). {} finished run(s) without a control are left out.\n",
        without
    );
    md.push_str("| task | method | seeds | run | control | difference per seed | mean difference | Welch p | rank-sum p | control from |\n");
    md.push_str("|---|---|---|---|---|---|---|---|---|---|\n");
    let keys: std::collections::BTreeSet<(&str, &str)> =
        pairs.iter().map(|p| (p.task.as_str(), p.method.as_str())).collect();
    for (task, method) in keys {
        let group: Vec<&Pair> = pairs.iter().filter(|p| p.task == task && p.method == method).collect();
        let runs: Vec<f64> = group.iter().map(|p| p.run).collect();
        let controls: Vec<f64> = group.iter().map(|p| p.control).collect();
        let diffs: Vec<f64> = group.iter().map(|p| p.run - p.control).collect();
        let list = |v: &[f64]| v.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(", ");
        let seeds = group.iter().map(|p| p.seed.to_string()).collect::<Vec<_>>().join(", ");
        let welch = welch_t_test(&runs, &controls).map_or("n/a".to_string(), |w| format_p(w.p));
        let rank = exact_rank_sum_p(&runs, &controls).map_or("n/a".to_string(), format_p);
        let dirs: std::collections::BTreeSet<&str> = group.iter().map(|p| p.control_dir.as_str()).collect();
        let _ = writeln!(
            md,
            "| {task} | {method} | {seeds} | {} | {} | {} | {:+.2} | {welch} | {rank} | {} |",
            list(&runs),
            list(&controls),
            diffs.iter().map(|x| format!("{x:+.2}")).collect::<Vec<_>>().join(", "),
            mean(&diffs).unwrap_or(f64::NAN),
            dirs.into_iter().collect::<Vec<_>>().join(", ")
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::Run;
    use std::path::PathBuf;

    fn run(task: &str, method: &str, seed: i64, ret: f64) -> Run {
        Run {
            task: task.into(),
            method: method.into(),
            seed: Some(seed),
            dir: PathBuf::new(),
            summary: Some(Summary {
                task: task.into(),
                method: method.into(),
                seed,
                env_steps: Some(200_000),
                final_return: Some(ret),
                final_return_std: Some(1.0),
                final_episodes: Some(40),
                final_emd: Some(5.0),
                expert_return: Some(1000.0),
                train_wall_s: None,
                updates_per_s: None,
            }),
            metrics: Default::default(),
            eval_return_by_updates: Vec::new(),
        }
    }

    #[test]
    fn each_run_meets_the_control_of_its_own_task_method_and_seed_from_the_first_directory_that_has_one() {
        let results = Results {
            dir: "fix".into(),
            runs: vec![
                run("hc", "cemd4", 1, 800.0),
                run("hc", "cemd4", 2, 900.0),
                run("hc", "cemd4", 3, 1000.0),
                run("ant", "cemd1", 0, 500.0),
            ],
        };
        let first = Results { dir: "first".into(), runs: vec![run("hc", "cemd4", 2, 100.0)] };
        let second = Results {
            dir: "second".into(),
            runs: vec![
                run("hc", "cemd4", 1, 200.0),
                run("hc", "cemd4", 2, 999.0),
                run("hc", "cemd1", 3, 1.0),
            ],
        };
        let p = pairs(&results, &[first, second]);
        let got: Vec<(i64, f64, f64, &str)> =
            p.iter().map(|p| (p.seed, p.run, p.control, p.control_dir.as_str())).collect();
        // Seed 3 has a control of another method only, ant none: both left out.
        assert_eq!(got, vec![(1, 0.8, 0.2, "second"), (2, 0.9, 0.1, "first")]);
        let md = markdown(&results, &p);
        // Differences +0.6 and +0.8, mean +0.70; 2 against 2 separated: rank-sum p = 2/6.
        assert!(
            md.contains("| hc | cemd4 | 1, 2 | 0.80, 0.90 | 0.20, 0.10 | +0.60, +0.80 | +0.70 |"),
            "{md}"
        );
        assert!(md.contains("| 0.333 | second, first |") || md.contains("| 0.333 | first, second |"), "{md}");
        assert!(md.contains("2 finished run(s) without a control"), "{md}");
    }
}
