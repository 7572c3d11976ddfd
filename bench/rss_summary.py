#!/usr/bin/env python3
"""Is a soak run's memory flat once its replay has filled?

    python3 bench/rss_summary.py RUN_DIR [--capacity N]

Reads RUN_DIR/rss.csv (`rss_every_s` of `cemd up`: wall_s, env_steps, then one `<process>_kib`
column per process) and RUN_DIR/metrics.csv (when `replay_size` first reached the capacity, by
default the largest replay_size logged). For each process it prints, as a Markdown table, the
resident memory when the replay filled, the min and max after, the last sample, and the
least-squares slope after filling in MiB per hour. Standard library only.
"""
import csv
import sys
from pathlib import Path


def main():
    args = sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    run = Path(args[0])
    capacity = int(args[args.index("--capacity") + 1]) if "--capacity" in args else None
    with open(run / "metrics.csv") as f:
        metrics = [r for r in csv.DictReader(f) if r.get("replay_size")]
    if capacity is None:
        capacity = max(int(float(r["replay_size"])) for r in metrics)
    filled = next((int(r["env_steps"]) for r in metrics if int(float(r["replay_size"])) >= capacity), None)
    if filled is None:
        sys.exit(f"the replay never reached {capacity} transitions")
    with open(run / "rss.csv") as f:
        rows = list(csv.DictReader(f))
    after = [r for r in rows if int(r["env_steps"]) >= filled]
    if len(after) < 2:
        sys.exit("fewer than 2 samples after the replay filled")
    t = [float(r["wall_s"]) for r in after]
    hours = (t[-1] - t[0]) / 3600
    print(f"replay full ({capacity} transitions) at {filled} env steps, {t[0]:.0f} s; "
          f"{len(after)} samples over the next {hours:.2f} h, to {after[-1]['env_steps']} env steps\n")
    print("| process | RSS at fill (MiB) | min after | max after | last | slope after fill (MiB/h) |")
    print("|---|---:|---:|---:|---:|---:|")
    for col in [c for c in rows[0] if c.endswith("_kib")]:
        v = [float(r[col]) / 1024 for r in after if r[col] not in ("", None)]
        if len(v) < 2:
            continue
        ts = t[: len(v)]
        mt, mv = sum(ts) / len(ts), sum(v) / len(v)
        var = sum((x - mt) ** 2 for x in ts)
        slope = sum((x - mt) * (y - mv) for x, y in zip(ts, v)) / var * 3600 if var > 0 else 0.0
        name = col[: -len("_kib")]
        print(f"| {name} | {v[0]:.1f} | {min(v):.1f} | {max(v):.1f} | {v[-1]:.1f} | {slope:+.2f} |")


if __name__ == "__main__":
    main()
