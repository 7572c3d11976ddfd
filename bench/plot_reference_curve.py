"""One robot's TD3 learning curve on the rapier rebuild (a `cemd expert` run's `metrics.csv`)
against the reference TD3 on PyBullet's original (the log of `pybullet_td3.py`), on one figure.

    python3 bench/plot_reference_curve.py --task humanoid \
        --ours experts/humanoid/attempt-400k/metrics.csv \
        --pybullet experts/humanoid/attempt-400k/pybullet_td3.csv \
        --out experts/humanoid/attempt-400k/vs_pybullet.png --random-ours -55 --random-pybullet -31

Setup: pip install matplotlib. `--pybullet` takes the script's log (`python3 bench/pybullet_td3.py
... > LOG`) or the `env_steps,eval_return` CSV that `--csv CSV` writes from such a log (the
committed curves are those CSVs; the random levels are BENCHMARKS.md's "reward terms").
"""
import argparse
import csv
import re
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402

LOG_LINE = re.compile(r"^steps (\d+) eval return (-?[\d.]+)")


def csv_curve(path):
    """(env steps, evaluation return) of the rows with an evaluation in a CSV with `env_steps` and
    `eval_return` columns: a cemd metrics.csv, or the CSV that `--csv` writes."""
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval_return")]
    return [int(r["env_steps"]) for r in rows], [float(r["eval_return"]) for r in rows]


def pybullet(path):
    """The PyBullet curve: `csv_curve` of a CSV, else every `steps N eval return R` line of the
    script's log."""
    if path.endswith(".csv"):
        return csv_curve(path)
    steps, returns = [], []
    with open(path) as f:
        for line in f:
            m = LOG_LINE.match(line)
            if m:
                steps.append(int(m[1]))
                returns.append(float(m[2]))
    return steps, returns


def nonempty(curve, path):
    if not curve[0]:
        sys.exit(f"{path}: no evaluations found (want env_steps and eval_return columns, or the log's 'steps N eval return R' lines)")
    return curve


def steps_label(x, _pos):
    return f"{x / 1e6:g}M" if x >= 1e6 else f"{x / 1e3:g}k" if x else "0"


p = argparse.ArgumentParser()
p.add_argument("--task", required=True)
p.add_argument("--ours", required=True)
p.add_argument("--pybullet", required=True)
p.add_argument("--csv")
p.add_argument("--out", required=True)
p.add_argument("--seed", type=int, default=0, help="the seed both runs used (for the title)")
p.add_argument("--start", type=int, default=25000, help="the uniform-random start steps both runs used")
p.add_argument("--our-episodes", type=int, default=10)
p.add_argument("--pybullet-episodes", type=int, default=5)
p.add_argument("--random-ours", type=float, help="uniform random actions' mean return on the rebuild")
p.add_argument("--random-pybullet", type=float, help="the same on PyBullet")
args = p.parse_args()

xs, ys = nonempty(csv_curve(args.ours), args.ours)
px, py = nonempty(pybullet(args.pybullet), args.pybullet)
if args.csv:
    with open(args.csv, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "eval_return"])
        w.writerows(zip(px, py))

fig, ax = plt.subplots(figsize=(8, 5.2), dpi=110)
ax.plot(xs, ys, color="tab:blue", label=f"cemd TD3, rapier rebuild ({args.our_episodes} episodes per point)")
ax.plot(px, py, color="tab:orange", label=f"reference TD3, PyBullet ({args.pybullet_episodes} episodes per point)")
for level, color, engine in ((args.random_ours, "tab:blue", "rebuild"), (args.random_pybullet, "tab:orange", "PyBullet")):
    if level is not None:
        ax.axhline(level, color=color, linestyle=":", linewidth=1, label=f"uniform random actions, {engine} ({level:g})")
ax.xaxis.set_major_formatter(FuncFormatter(steps_label))
ax.set_xlim(0, max(xs[-1], px[-1]))
ax.set_xlabel(f"env steps (the first {steps_label(args.start, None)} uniform random)")
ax.set_ylabel("evaluation return (deterministic policy)")
ax.set_title(f"{args.task}: TD3 on the environment's reward, seed {args.seed}")
ax.grid(alpha=0.3)
ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize="small", frameon=False)
fig.tight_layout()
fig.savefig(args.out)
print(f"{args.out}: {len(xs)} cemd evaluations, {len(px)} PyBullet evaluations")
