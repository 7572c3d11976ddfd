"""Reference TD3 (`td3_reference.py`) on PyBullet's original locomotion task, to compare with
cemd's TD3 on the rapier rebuild (`bench/td3_smoke.sh STEPS TASK`): the same algorithm, the same
1k random steps, evaluation of the deterministic policy (5 episodes) every `--eval-every` steps.

Setup: see `pybullet_tasks.py` (and pip install torch).
    python3 bench/pybullet_td3.py --task ant --steps 100000 --eval-every 12500
"""
import argparse

from pybullet_tasks import CLASSES, Task
from td3_reference import add_arguments, train_with

p = argparse.ArgumentParser()
p.add_argument("--task", choices=sorted(CLASSES), default="ant")
add_arguments(p, steps=100_000, eval_every=12_500)
args = p.parse_args()
env, eval_env = Task(args.task, args.seed), Task(args.task, args.seed + 100)
train_with(args, env, eval_env, env.obs_dim, env.act_dim)
