//! The course of each finished run, read from every row of its metrics.csv: where its best
//! evaluation came, whether and from when its EMD reward carried signal, the largest
//! `r_g - r_gUB` of its evaluations (Figure 2's theorem: never positive) and what it cost.
//! A description of a run (RESULTS.md's) is checked against this table, not against a few rows.

use std::fmt::Write as _;

use cemd_learner::plots::format_steps;

use super::{Results, Run, Summary};

/// The per-step EMD reward's median (`reward_p50`) from which a run's reward counts as carrying
/// signal. With PWIL's alpha = 5 this is 2e-4 of the largest reward; on ant (28 + 8 standardised
/// dimensions) a step about 10 standard deviations from its nearest atom earns it.
pub const SIGNAL_MEDIAN: f64 = 1e-3;

/// One finished run's course.
#[derive(Debug, Clone, PartialEq)]
pub struct Course {
    pub task: String,
    pub method: String,
    pub seed: i64,
    pub final_return: Option<f64>,
    pub final_return_std: Option<f64>,
    /// `final_return / expert_return` where the expert's return is positive.
    pub normalised: Option<f64>,
    /// The first evaluation's true EMD (the untrained policy, for the methods that begin with
    /// random start steps) and the final policy's.
    pub first_emd: Option<f64>,
    pub final_emd: Option<f64>,
    /// `(x, eval_return)` of the best evaluation during training.
    pub best: Option<(f64, f64)>,
    /// The x of `best` counts updates, not env steps: every evaluation sat at env step 0 (BC).
    pub x_is_updates: bool,
    /// The largest `reward_p50` of the run's rows; `None` where the method logs no EMD reward.
    pub reward_median_max: Option<f64>,
    /// The first env step whose `reward_p50` reached [`SIGNAL_MEDIAN`] (`None`: never).
    pub signal_from: Option<f64>,
    /// `(env step, value)` of the largest `eval_rg_minus_rub`, and how many evaluations had it > 0.
    pub rg_minus_rub_max: Option<(f64, f64)>,
    pub rg_minus_rub_positive: usize,
    pub train_wall_s: Option<f64>,
    pub updates_per_s: Option<f64>,
}

fn max_by_value(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    // The first of equal maxima: where the run first got there.
    points.iter().copied().fold(None, |best, p| match best {
        Some(b) if b.1 >= p.1 => Some(b),
        _ => Some(p),
    })
}

impl Course {
    pub fn of(run: &Run, s: &Summary) -> Course {
        let by_steps = run.series("eval_return");
        let all_at_one_step = by_steps.len() > 1 && by_steps.iter().all(|p| p.0 == by_steps[0].0);
        let by_updates = run.eval_return_by_updates.as_slice();
        let x_is_updates = all_at_one_step && by_updates.len() == by_steps.len();
        let evals = if x_is_updates { by_updates } else { by_steps };
        // Once it learns (`super::before_learning`): during the start steps the actions are uniform-random, so a
        // reward there says where random actions land, not that the learner has anything to climb.
        let medians: Vec<(f64, f64)> =
            run.series("reward_p50").iter().copied().filter(|&(x, _)| !run.before_learning(x)).collect();
        let rg = run.series("eval_rg_minus_rub");
        Course {
            task: s.task.clone(),
            method: s.method.clone(),
            seed: s.seed,
            final_return: s.final_return,
            final_return_std: s.final_return_std,
            normalised: match (s.final_return, s.expert_return) {
                (Some(r), Some(e)) if e > 0.0 => Some(r / e),
                _ => None,
            },
            first_emd: run.series("eval_emd").first().map(|p| p.1),
            final_emd: s.final_emd,
            best: max_by_value(evals),
            x_is_updates,
            reward_median_max: max_by_value(&medians).map(|p| p.1),
            signal_from: medians.iter().find(|p| p.1 >= SIGNAL_MEDIAN).map(|p| p.0),
            rg_minus_rub_max: max_by_value(rg),
            rg_minus_rub_positive: rg.iter().filter(|p| p.1 > 0.0).count(),
            train_wall_s: s.train_wall_s,
            updates_per_s: s.updates_per_s,
        }
    }
}

/// Every finished run's course, by task, then method (CEMD variants first), then seed.
pub fn courses(results: &Results) -> Vec<Course> {
    let methods = results.methods();
    let rank = |m: &str| methods.iter().position(|x| x == m).unwrap_or(usize::MAX);
    let mut out: Vec<Course> = results.finished().map(|(r, s)| Course::of(r, s)).collect();
    out.sort_by(|a, b| (&a.task, rank(&a.method), a.seed).cmp(&(&b.task, rank(&b.method), b.seed)));
    out
}

fn or_dash(x: Option<f64>, f: impl Fn(f64) -> String) -> String {
    x.map_or("—".into(), f)
}

fn row(c: &Course) -> String {
    let final_return = match (c.final_return, c.final_return_std) {
        (Some(r), Some(sd)) => format!("{r:.0} ± {sd:.0}"),
        (Some(r), None) => format!("{r:.0}"),
        _ => "—".into(),
    };
    let emd = format!(
        "{} → {}",
        or_dash(c.first_emd, |e| format!("{e:.2}")),
        or_dash(c.final_emd, |e| format!("{e:.2}"))
    );
    let unit = if c.x_is_updates { " updates" } else { "" };
    let best = c.best.map_or("—".into(), |(x, r)| format!("{r:.0} at {}{unit}", format_steps(x)));
    let signal = match (c.reward_median_max, c.signal_from) {
        (None, _) => "—".into(),
        (Some(m), Some(x)) => format!("from {} (largest {m:.1e})", format_steps(x)),
        (Some(m), None) => format!("never (largest {m:.1e})"),
    };
    let rg = match c.rg_minus_rub_max {
        None => "—".into(),
        Some((x, v)) if c.rg_minus_rub_positive > 0 => {
            format!("**{v:.1e} at {}, {} positive**", format_steps(x), c.rg_minus_rub_positive)
        }
        Some((x, v)) => format!("{v:.1e} at {}", format_steps(x)),
    };
    let cost = match (c.train_wall_s, c.updates_per_s) {
        (Some(w), Some(u)) => format!("{:.1} min, {u:.0}/s", w / 60.0),
        (Some(w), None) => format!("{:.1} min", w / 60.0),
        (None, Some(u)) => format!("{u:.0}/s"),
        (None, None) => "—".into(),
    };
    format!(
        "| {} | {} | {final_return} | {} | {emd} | {best} | {signal} | {rg} | {cost} |",
        c.method,
        c.seed,
        or_dash(c.normalised, |n| format!("{n:.2}"))
    )
}

/// The "Each run" section of REPORT.md.
pub fn markdown(courses: &[Course]) -> String {
    let mut s = String::from("\n## Each run\n\n");
    let _ = writeln!(
        s,
        "One row per finished run, read from every row of its `metrics.csv`. **True EMD**: the first \
         evaluation's (the untrained policy's, for methods that begin with random start steps) and the \
         final policy's. **Best evaluation**: the highest `eval_return` during training and the env step \
         of its evaluation (in updates for BC, which takes no env step). **Reward signal**: the env step \
         from which the per-step EMD reward's median (`reward_p50`) first reached {SIGNAL_MEDIAN:.0e}, \
         and its largest median, both once the run learns (not in the start steps, whose uniform-random \
         actions are not the learner's signal; `—`: the method logs no EMD reward). **Largest r_g − r_gUB**: over the \
         run's evaluations; Figure 2's bound makes it never positive, so a positive one is in bold with \
         its count. **Cost**: training's wall time and mean updates/s, as the machine was then (most runs shared it with another run or a build)."
    );
    let rg: Vec<(&Course, (f64, f64))> =
        courses.iter().filter_map(|c| Some((c, c.rg_minus_rub_max?))).collect();
    if let Some((c, (x, v))) = rg.iter().copied().max_by(|a, b| a.1 .1.total_cmp(&b.1 .1)) {
        let positive: usize = courses.iter().map(|c| c.rg_minus_rub_positive).sum();
        let _ = writeln!(
            s,
            "\nLargest r_g − r_gUB over the evaluations of all {} runs that log it: {v:.2e} \
             (`{}/{}/seed{}` at {} env steps); {positive} evaluation(s) positive.",
            rg.len(),
            c.task,
            c.method,
            c.seed,
            format_steps(x)
        );
    }
    let mut tasks: Vec<&str> = courses.iter().map(|c| c.task.as_str()).collect();
    tasks.dedup();
    for task in tasks {
        let _ = writeln!(s, "\n### {task}\n");
        s.push_str(
            "| method | seed | final return | normalised | true EMD: first → final | best evaluation \
             | reward signal | largest r_g − r_gUB | cost |\n|---|---:|---:|---:|---|---|---|---|---|\n",
        );
        for c in courses.iter().filter(|c| c.task == task) {
            s.push_str(&row(c));
            s.push('\n');
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use serde_json::json;

    use super::super::collect;
    use super::*;

    fn write(root: &Path, task: &str, method: &str, seed: i64, summary: serde_json::Value, csv: &str) {
        let dir = root.join(task).join(method).join(format!("seed{seed}"));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("summary.json"), summary.to_string()).unwrap();
        std::fs::write(dir.join("metrics.csv"), csv).unwrap();
    }

    fn summary(task: &str, method: &str, seed: i64, ret: f64, emd: f64) -> serde_json::Value {
        json!({"task": task, "method": method, "seed": seed, "env_steps": 20000,
            "final_return": ret, "final_return_std": 12.4, "final_episodes": 40,
            "final_emd": emd, "expert_return": 2000.0, "train_wall_s": 1230.0, "updates_per_s": 88.6})
    }

    /// ant: cemd4 seed 0 (its reward median reaches 1e-3 at 10k; best 900 at 15k; r_g - r_gUB
    /// at most exactly 0), cemd1 seed 0 (median never above 5e-4; one positive r_g - r_gUB,
    /// 2e-7 at 10k), bc seed 0 (every evaluation at env step 0: best 800 after 10k updates; no
    /// reward columns).
    fn synthetic(root: &Path) {
        let head = "env_steps,updates,eval_return,eval_emd,eval_rg_minus_rub,reward_p50\n";
        let cemd4 = "5000,0,700,15,-1e-6,2e-6\n7500,2500,,,,5e-4\n10000,5000,300,14,-2e-6,1.5e-3\n\
                     15000,10000,900,9,0,0.02\n20000,15000,850,8,-3e-5,0.01\n";
        write(root, "ant", "cemd4", 0, summary("ant", "cemd4", 0, 840.0, 7.5), &format!("{head}{cemd4}"));
        // Its start steps' random actions land a median of 2e-3 before any update: not signal.
        let cemd1 = "5000,0,690,16,-1e-6,2e-3\n10000,5000,400,15,2e-7,4e-4\n15000,10000,,,,5e-4\n\
                     20000,15000,450,17,-1e-5,3e-4\n";
        write(root, "ant", "cemd1", 0, summary("ant", "cemd1", 0, 460.0, 17.9), &format!("{head}{cemd1}"));
        let bc = "env_steps,updates,eval_return,eval_emd,eval_rg_minus_rub\n\
                  0,5000,500,12,-0.4\n0,10000,800,11,-0.1\n0,15000,600,13,-0.2\n";
        let mut bc_summary = summary("ant", "bc", 0, 610.0, 13.5);
        bc_summary.as_object_mut().unwrap().remove("train_wall_s");
        write(root, "ant", "bc", 0, bc_summary, bc);
    }

    #[test]
    fn each_run_s_course_is_read_from_every_row() {
        let dir = tempfile::tempdir().unwrap();
        synthetic(dir.path());
        let got = courses(&collect(dir.path()).unwrap());
        let order: Vec<&str> = got.iter().map(|c| c.method.as_str()).collect();
        assert_eq!(order, ["cemd1", "cemd4", "bc"]);
        let (c1, c4, bc) = (&got[0], &got[1], &got[2]);

        assert_eq!(c4.best, Some((15000.0, 900.0)));
        assert!(!c4.x_is_updates);
        assert_eq!((c4.first_emd, c4.final_emd), (Some(15.0), Some(7.5)));
        assert_eq!((c4.reward_median_max, c4.signal_from), (Some(0.02), Some(10000.0)));
        assert_eq!((c4.rg_minus_rub_max, c4.rg_minus_rub_positive), (Some((15000.0, 0.0)), 0));
        assert_eq!(c4.normalised, Some(0.42));

        assert_eq!((c1.reward_median_max, c1.signal_from), (Some(5e-4), None));
        assert_eq!((c1.rg_minus_rub_max, c1.rg_minus_rub_positive), (Some((10000.0, 2e-7)), 1));
        assert_eq!(c1.best, Some((5000.0, 690.0)));

        assert!(bc.x_is_updates);
        assert_eq!(bc.best, Some((10000.0, 800.0)));
        assert_eq!((bc.reward_median_max, bc.signal_from), (None, None));
        assert_eq!((bc.train_wall_s, bc.updates_per_s), (None, Some(88.6)));

        let md = markdown(&got);
        assert!(
            md.contains(
                "| cemd4 | 0 | 840 ± 12 | 0.42 | 15.00 → 7.50 | 900 at 15k | from 10k (largest 2.0e-2) \
                 | 0.0e0 at 15k | 20.5 min, 89/s |"
            ),
            "{md}"
        );
        assert!(md.contains("| cemd1 | 0 | 460 ± 12 | 0.23 | 16.00 → 17.90 | 690 at 5k | never (largest 5.0e-4) | **2.0e-7 at 10k, 1 positive** |"), "{md}");
        assert!(
            md.contains(
                "| bc | 0 | 610 ± 12 | 0.30 | 12.00 → 13.50 | 800 at 10k updates | — | -1.0e-1 at 0 | 89/s |"
            ),
            "{md}"
        );
        assert!(md.contains("all 3 runs that log it: 2.00e-7 (`ant/cemd1/seed0` at 10k env steps); 1 evaluation(s) positive"), "{md}");
    }
}
