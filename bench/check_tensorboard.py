"""Checks that TensorBoard's own loader reads a cemd run directory's event files.

    pip install tensorboard
    python3 bench/check_tensorboard.py runs/quickstart/cemd4
"""
import glob
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

run_dir = sys.argv[1] if len(sys.argv) > 1 else "runs/quickstart/cemd4"
files = glob.glob(f"{run_dir}/events.out.tfevents.*")
if not files:
    sys.exit(f"no event files in {run_dir}")
for path in files:
    acc = EventAccumulator(path)
    acc.Reload()
    tags = acc.Tags()["scalars"]
    print(f"{path}: {len(tags)} scalar tags")
    for tag in ("eval_return", "eval_emd", "bc_error"):
        if tag in tags:
            print(f"  {tag}: " + ", ".join(f"{e.step}:{e.value:.3g}" for e in acc.Scalars(tag)))
