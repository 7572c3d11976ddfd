#!/usr/bin/env python3
"""Anchors for the reward server's benchmarks, measured in one run on the same data:

1. exact EMD, M = 1000 agent atoms vs N = 250 expert atoms, D = 18: POT's `ot.emd2` (network
   simplex; timed with and without building the cost matrix) against `cemd-reward-server exact-emd`
   (cost matrix included), and the two values compared;
2. the PWIL-style numpy greedy coupling step (bench/check_pwil_pot.py's port of PWIL's rewarder),
   N = 250, D = 18 and 61, to compare with `cargo bench -p cemd-reward-server` (greedy step).

    cargo build --release -p cemd-reward-server
    env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python3 bench/pot_emd.py --bin target/release/cemd-reward-server
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import ot

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from check_pwil_pot import PwilRewarder  # noqa: E402


def atoms(rng, m, n, d):
    """Gaussian expert atoms and a shifted, wider agent (same recipe as the criterion bench)."""
    return rng.normal(0.3, 1.2, size=(m, d)), rng.normal(0.0, 1.0, size=(n, d))


def median_time(f, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        value = f()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), value


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bin", default="target/release/cemd-reward-server")
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    m, n, d = 1000, 250, 18
    agent, expert = atoms(rng, m, n, d)
    agent, expert = agent.astype(np.float32).astype(np.float64), expert.astype(np.float32).astype(np.float64)
    a, b = np.ones(m) / m, np.ones(n) / n
    cost = ot.dist(agent, expert, metric="euclidean")
    t_emd2, value_pot = median_time(lambda: ot.emd2(a, b, cost, numItermax=10_000_000), args.repeat)
    t_full, _ = median_time(
        lambda: ot.emd2(a, b, ot.dist(agent, expert, metric="euclidean"), numItermax=10_000_000), args.repeat
    )
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for name, x in (("agent", agent), ("expert", expert)):
            path = os.path.join(tmp, f"{name}.npz")
            np.savez(path, observations=x.astype(np.float32), actions=np.zeros((len(x), 0), np.float32),
                     episode_ends=np.array([len(x)], np.int64))
            paths.append(path)
        out = subprocess.run([args.bin, "exact-emd", "--agent", paths[0], "--expert", paths[1],
                              "--repeat", str(args.repeat)], check=True, capture_output=True, text=True).stdout
    ours = json.loads(out)
    print(f"exact EMD {m}x{n}, D={d}, median of {args.repeat}:")
    print(f"  POT ot.emd2 (cost matrix given)     {t_emd2 * 1e3:8.2f} ms")
    print(f"  POT ot.dist + ot.emd2               {t_full * 1e3:8.2f} ms")
    print(f"  cemd exact_emd (cost matrix incl.)  {ours['seconds_median'] * 1e3:8.2f} ms"
          f"  (min {ours['seconds_min'] * 1e3:.2f} ms)")
    print(f"  speed-up vs ot.emd2: {t_emd2 / ours['seconds_median']:.2f}x;"
          f" values {ours['emd']:.9f} vs {value_pot:.9f} (rel diff {abs(ours['emd'] - value_pot) / value_pot:.1e})")

    for obs_dim, act_dim in ((15, 3), (44, 17)):
        agent, expert = atoms(rng, 1000, 250, obs_dim + act_dim)
        rewarder = PwilRewarder(expert, obs_dim, act_dim, 1000, 5.0, 5.0, True)
        start = time.perf_counter()
        for x in agent:
            rewarder.step(x)
        per_step = (time.perf_counter() - start) / len(agent)
        print(f"numpy PWIL greedy + lower bound, N=250, D={obs_dim + act_dim}: "
              f"{per_step * 1e6:.1f} us/step = {1 / per_step / 1e3:.1f}k steps/s")


if __name__ == "__main__":
    main()
