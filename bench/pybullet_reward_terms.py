"""PyBullet's locomotion reward term by term, summed per episode: the reference for
`cargo run --release -p cemd-actor --example reward_terms -- TASK EPISODES SEED` (same columns).

Setup: see `pybullet_tasks.py`.
Usage: python3 bench/pybullet_reward_terms.py [ant|hopper|walker2d|halfcheetah|humanoid] [EPISODES] [SEED]
Actions are uniform in [-1, 1]. PyBullet's `feet_collision_cost` is always 0 (its check is
commented out in pybullet_envs), so it is not a column.
"""
import sys

import numpy as np

from pybullet_tasks import Task

name = sys.argv[1] if len(sys.argv) > 1 else "ant"
episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 10
seed = int(sys.argv[3]) if len(sys.argv) > 3 else 0
task = Task(name, seed)
rng = np.random.default_rng(seed)
columns = ["steps", "alive", "progress", "electricity", "joints_at_limit", "total", "distance_m"]
print("episode," + ",".join(columns))
means = np.zeros(len(columns))
for episode in range(episodes):
    task.reset()
    start_x = task.x()
    sums = np.zeros(len(columns))
    while True:
        _, reward, terminated, truncated = task.step(rng.uniform(-1, 1, task.act_dim))
        alive, progress, electricity, at_limit, _feet = task.env.rewards
        sums[:6] += [1, alive, progress, electricity, at_limit, reward]
        if terminated or truncated:
            break
    sums[6] = task.x() - start_x
    print(f"{episode}," + ",".join(f"{v:.2f}" for v in sums))
    means += sums / episodes
print("mean," + ",".join(f"{v:.2f}" for v in means))
