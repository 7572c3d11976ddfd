"""Random-action speed of gymnasium's MuJoCo tasks, to compare with `cemd-actor bench`.

Same loop as `cemd-actor bench`: one thread, a uniform random action every step, observation and
reward used, resets included. Prints one line per task ending in `env steps/s: <number>`.

    pip install "gymnasium[mujoco]"
    env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python3 bench/gym_mujoco.py --steps 100000
"""

import argparse
import time

import gymnasium as gym
import numpy as np


def bench(task: str, steps: int, seed: int) -> None:
    env = gym.make(task)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    episodes, total_reward, checksum = 1, 0.0, 0.0
    start = time.perf_counter()
    for _ in range(steps):
        observation, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        total_reward += float(reward)
        checksum += float(observation[0])
        if terminated or truncated:
            env.reset()
            episodes += 1
    seconds = time.perf_counter() - start
    env.close()
    print(
        f"gym env={task} steps={steps} episodes={episodes} seconds={seconds:.3f} "
        f"total_reward={total_reward:.1f} env steps/s: {steps / seconds:.0f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tasks", nargs="+", default=["Hopper-v5", "HalfCheetah-v5"])
    args = parser.parse_args()
    np.random.seed(args.seed)
    for task in args.tasks:
        bench(task, args.steps, args.seed)


if __name__ == "__main__":
    main()
