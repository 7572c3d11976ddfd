#!/usr/bin/env python3
"""Cross-check `cemd-reward-server score --json` against an independent numpy port of PWIL's
rewarder (google-research/pwil, rewarder.py) and POT's exact `ot.emd2`, on many random cases.

Not part of the Rust test command. Needs numpy and POT (`pip install numpy pot`).

    cargo build --release -p cemd-reward-server
    python3 bench/check_pwil_pot.py --bin target/release/cemd-reward-server --cases 300

The expert episodes and subsampling offsets come from the binary's `--expert-out` file (its RNG is
ChaCha8, not numpy's); everything else (standardisation, greedy coupling, lower bound, rewards,
exact EMD) is recomputed here from the NPZ files alone.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import ot

REL_TOL = 1e-4


class PwilRewarder:
    """PWIL's rewarder, step by step as in rewarder.py, plus the lower bound (all mass to the nearest)."""

    def __init__(self, atoms, obs_dim, act_dim, horizon, alpha, beta, standardize, mass_epsilon=1e-6):
        self.horizon = horizon
        self.sigma = beta * horizon / np.sqrt(obs_dim + act_dim)
        self.alpha = alpha
        self.weight0 = 1.0 / horizon - mass_epsilon
        if standardize:
            self.mean = atoms.mean(axis=0)
            var = atoms.var(axis=0)
            n = atoms.shape[0]
            # scikit-learn's StandardScaler: a constant feature keeps scale 1.
            constant = var <= n * np.finfo(np.float64).eps * var + (n * self.mean * np.finfo(np.float64).eps) ** 2
            self.scale = np.where(constant, 1.0, np.sqrt(var))
        else:
            self.mean = np.zeros(atoms.shape[1])
            self.scale = np.ones(atoms.shape[1])
        self.atoms = self.transform(atoms)
        self.reset()

    def transform(self, x):
        return (x - self.mean) / self.scale

    def reset(self):
        self.expert_atoms = self.atoms.copy()
        self.expert_weights = np.ones(len(self.expert_atoms)) / len(self.expert_atoms)

    def step(self, atom):
        atom = self.transform(atom)
        weight = self.weight0
        norms = np.linalg.norm(self.expert_atoms - atom, axis=1)
        lb = weight * np.linalg.norm(self.atoms - atom, axis=1).min()
        cost = 0.0
        while weight > 0:
            argmin = norms.argmin()
            expert_weight = self.expert_weights[argmin]
            if weight >= expert_weight:
                weight -= expert_weight
                cost += expert_weight * norms[argmin]
                self.expert_weights = np.delete(self.expert_weights, argmin, 0)
                self.expert_atoms = np.delete(self.expert_atoms, argmin, 0)
                norms = np.delete(norms, argmin, 0)
            else:
                cost += weight * norms[argmin]
                self.expert_weights[argmin] -= weight
                weight = 0
        return cost, lb, self.alpha * np.exp(-self.sigma * cost), self.alpha * np.exp(-self.sigma * lb)


def write_npz(path, obs, act, ends, dtype):
    np.savez(path, observations=obs.astype(dtype), actions=act.astype(dtype), episode_ends=np.asarray(ends, np.int64))


def random_case(rng, case):
    obs_dim = int(rng.integers(1, 24))
    act_dim = int(rng.integers(0, 8))
    episodes = int(rng.integers(1, 6))
    lengths = rng.integers(5, 120, size=episodes)
    horizon = int(rng.choice([10, 50, 100, 200, 1000]))
    rollout_len = horizon if rng.random() < 0.3 else int(rng.integers(1, 300))
    rollout_len = min(rollout_len, horizon)  # PWIL's loop fails once capacity is exhausted
    kind = case % 4
    if kind == 3:
        # Ties and duplicates: small integer grid, duplicated episodes.
        make = lambda n, d: rng.integers(-2, 3, size=(n, d)).astype(np.float64)
    elif kind == 2:
        make = lambda n, d: rng.normal(size=(n, d)) * rng.uniform(0.01, 100, size=d) + rng.normal(size=d) * 10
    else:
        make = lambda n, d: rng.normal(size=(n, d))
    if kind == 3 and episodes > 1:
        lengths[-1] = lengths[0]  # the last episode duplicates the first
    total = int(lengths.sum())
    obs, act = make(total, obs_dim), make(total, act_dim)
    if kind == 3 and episodes > 1:
        first = int(lengths[0])
        obs[-first:], act[-first:] = obs[:first], act[:first]
    if case % 7 == 0 and obs_dim > 1:
        obs[:, 0] = 0.25  # a constant column
    robs, ract = make(rollout_len + 3, obs_dim), make(rollout_len + 3, act_dim)
    if case % 5 == 0:
        # Part of the rollout copies expert steps exactly.
        k = min(rollout_len, total)
        robs[:k], ract[:k] = obs[:k], act[:k]
    params = dict(
        subsample=int(rng.choice([1, 2, 5, 20])),
        demos_count=int(rng.integers(1, episodes + 1)) if rng.random() < 0.5 else None,
        seed=int(rng.integers(0, 1000)),
        horizon=horizon,
        state_only=bool(rng.random() < 0.3),
        standardize=bool(rng.random() < 0.8),
        alpha=float(rng.choice([5.0, 1.0, 2.5])),
        beta=float(rng.choice([5.0, 0.5, 1.0])),
        dtype=np.float32 if rng.random() < 0.7 else np.float64,
    )
    return obs, act, np.cumsum(lengths), robs, ract, [rollout_len, rollout_len + 3], params


def rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12))) if a.size else 0.0


def run_case(binary, rng, case, tmp):
    obs, act, ends, robs, ract, rends, p = random_case(rng, case)
    demos_path, rollout_path, expert_path = (os.path.join(tmp, f) for f in ("d.npz", "r.npz", "e.json"))
    write_npz(demos_path, obs, act, ends, p["dtype"])
    write_npz(rollout_path, robs, ract, rends, p["dtype"])
    cmd = [binary, "score", "--demos", demos_path, "--rollout", rollout_path, "--json", "--expert-out", expert_path,
           "--subsample", str(p["subsample"]), "--seed", str(p["seed"]), "--horizon", str(p["horizon"]),
           "--alpha", str(p["alpha"]), "--beta", str(p["beta"])]
    if p["demos_count"] is not None:
        cmd += ["--demos-count", str(p["demos_count"])]
    if p["state_only"]:
        cmd.append("--state-only")
    if not p["standardize"]:
        cmd.append("--no-standardize")
    out = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    expert = json.load(open(expert_path))
    assert sorted(out) == sorted(["greedy_cost", "lb_cost", "r_g", "r_ub", "emd_greedy", "emd_exact"]), sorted(out)

    # Rebuild the expert set from the file contents, the binary's episode choice and offsets.
    obs, act = obs.astype(p["dtype"]).astype(np.float64), act.astype(p["dtype"]).astype(np.float64)
    robs, ract = robs.astype(p["dtype"]).astype(np.float64), ract.astype(p["dtype"]).astype(np.float64)
    starts = np.concatenate([[0], ends[:-1]])
    atoms = []
    for e, off in zip(expert["episodes"], expert["offsets"]):
        steps = np.arange(starts[e], ends[e])[off::p["subsample"]]
        atoms.append(obs[steps] if p["state_only"] else np.concatenate([obs[steps], act[steps]], axis=1))
    atoms = np.concatenate(atoms)
    assert atoms.shape[0] == expert["atoms"], (atoms.shape, expert)
    pwil = PwilRewarder(atoms, obs.shape[1], act.shape[1], p["horizon"], p["alpha"], p["beta"], p["standardize"])
    agent = robs[: rends[0]] if p["state_only"] else np.concatenate([robs[: rends[0]], ract[: rends[0]]], axis=1)
    ref = np.array([pwil.step(a) for a in agent])
    agent_std = pwil.transform(agent)
    cost = ot.dist(agent_std, pwil.atoms, metric="euclidean")
    m, n = cost.shape
    emd_pot = ot.emd2(np.ones(m) / m, np.ones(n) / n, cost, numItermax=10_000_000)

    errors = {
        "greedy_cost": rel_err(out["greedy_cost"], ref[:, 0]),
        "lb_cost": rel_err(out["lb_cost"], ref[:, 1]),
        "r_g": rel_err(out["r_g"], ref[:, 2]),
        "r_ub": rel_err(out["r_ub"], ref[:, 3]),
        "emd_greedy": rel_err(out["emd_greedy"], ref[:, 0].sum()),
        "emd_exact": rel_err(out["emd_exact"], emd_pot),
    }
    bounds_ok = all(lb <= g * (1 + 1e-12) for g, lb in zip(out["greedy_cost"], out["lb_cost"]))
    if rends[0] == p["horizon"]:
        # A full-horizon greedy coupling moves all but T * 1e-6 of the mass; completing it costs at
        # most that deficit times the largest distance, and the result bounds the exact EMD.
        deficit = p["horizon"] * 1e-6
        if not out["emd_exact"] <= out["emd_greedy"] + deficit * cost.max() + 1e-12:
            print(f"  exact {out['emd_exact']} > greedy {out['emd_greedy']} + deficit")
            bounds_ok = False
    return errors, bounds_ok, p, (m, n)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bin", default="target/release/cemd-reward-server")
    parser.add_argument("--cases", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--verbose", action="store_true", help="print every case with an error above 1e-7")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    worst = {}
    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        for case in range(args.cases):
            errors, bounds_ok, params, shape = run_case(args.bin, rng, case, tmp)
            bad = {k: v for k, v in errors.items() if v > REL_TOL}
            if bad or not bounds_ok:
                failures += 1
                print(f"case {case} FAILED {shape} {params}: {bad} bounds_ok={bounds_ok}")
            if args.verbose and max(errors.values()) > 1e-7:
                print(f"case {case} {shape} {params}: {errors}")
            for k, v in errors.items():
                worst[k] = max(worst.get(k, 0.0), v)
    print(f"{args.cases} cases, {failures} failures; worst relative errors:")
    for k, v in worst.items():
        print(f"  {k:12s} {v:.3e}")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
