"""Reference TD3 in PyTorch, as sfujim/TD3 (256-256, Adam 3e-4, batch 256, target policy noise
0.2 clipped at 0.5, policy delay 2, tau 0.005, exploration noise 0.1), with uniform random actions
for the first `start` steps: the algorithm our learner runs as `variant = "cemd1"` on the env
reward. Used by `cartpole_td3_check.py` and `pybullet_td3.py`.

An env here has `reset() -> obs` and `step(a) -> (obs, reward, terminated, truncated)`, actions
in [-1, 1]."""

import copy
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


def mlp(i, o):
    return nn.Sequential(nn.Linear(i, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, o))


def evaluate(actor, env, episodes):
    """Mean return of the deterministic policy over `episodes` episodes."""
    total = 0.0
    for _ in range(episodes):
        s, done = env.reset(), False
        while not done:
            with torch.no_grad():
                a = torch.tanh(actor(torch.as_tensor(s, dtype=torch.float32)[None]))[0].numpy()
            s, r, terminated, truncated = env.step(a)
            total += r
            done = terminated or truncated
    return total / episodes


def train(env, eval_env, obs_dim, act_dim, steps, start=1000, eval_every=2500, eval_episodes=5,
          seed=0, gamma=0.99, threads=1, on_eval=None):
    """Trains TD3 for `steps` env steps; after every `eval_every` steps calls
    `on_eval(steps_done, mean_return, seconds)` (prints it by default)."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    on_eval = on_eval or (lambda t, ret, sec: print(f"steps {t} eval return {ret:.1f} ({sec:.0f} s)", flush=True))
    actor, q1, q2 = mlp(obs_dim, act_dim), mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)
    actor_t, q1_t, q2_t = copy.deepcopy(actor), copy.deepcopy(q1), copy.deepcopy(q2)
    opt_a = torch.optim.Adam(actor.parameters(), lr=3e-4)
    opt_q = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=3e-4)
    pi = lambda net, s: torch.tanh(net(s))
    S, A, R, S2, D = (np.zeros((steps, d), np.float32) for d in (obs_dim, act_dim, 1, obs_dim, 1))

    s, began = env.reset(), time.time()
    for t in range(steps):
        if t < start:
            a = rng.uniform(-1, 1, act_dim).astype(np.float32)
        else:
            with torch.no_grad():
                a = pi(actor, torch.as_tensor(s, dtype=torch.float32)[None])[0].numpy()
            a = np.clip(a + rng.normal(0, 0.1, act_dim), -1, 1).astype(np.float32)
        s2, r, terminated, truncated = env.step(a)
        # Only termination stops bootstrapping; the time limit's truncation does not.
        S[t], A[t], R[t], S2[t], D[t] = s, a, r, s2, float(terminated)
        s = env.reset() if terminated or truncated else s2
        if t >= start:
            idx = rng.integers(0, t + 1, 256)
            sb, ab, rb, s2b, db = (torch.as_tensor(x[idx]) for x in (S, A, R, S2, D))
            with torch.no_grad():
                noise = (torch.randn_like(ab) * 0.2).clamp(-0.5, 0.5)
                a2 = (pi(actor_t, s2b) + noise).clamp(-1, 1)
                sa2 = torch.cat([s2b, a2], 1)
                y = rb + gamma * (1 - db) * torch.min(q1_t(sa2), q2_t(sa2))
            sa = torch.cat([sb, ab], 1)
            loss_q = F.mse_loss(q1(sa), y) + F.mse_loss(q2(sa), y)
            opt_q.zero_grad()
            loss_q.backward()
            opt_q.step()
            if t % 2 == 0:
                loss_a = -q1(torch.cat([sb, pi(actor, sb)], 1)).mean()
                opt_a.zero_grad()
                loss_a.backward()
                opt_a.step()
                with torch.no_grad():
                    for net, tgt in ((actor, actor_t), (q1, q1_t), (q2, q2_t)):
                        for p_, pt in zip(net.parameters(), tgt.parameters()):
                            pt.mul_(0.995).add_(0.005 * p_)
        if (t + 1) % eval_every == 0:
            on_eval(t + 1, evaluate(actor, eval_env, eval_episodes), time.time() - began)
    return actor


def add_arguments(parser, steps, eval_every):
    """The training flags every reference check takes, with its own defaults for the budget."""
    parser.add_argument("--steps", type=int, default=steps)
    parser.add_argument("--start", type=int, default=1000)
    parser.add_argument("--eval-every", type=int, default=eval_every)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--threads", type=int, default=1)


def train_with(args, env, eval_env, obs_dim, act_dim, on_eval=None):
    """`train` with the flags of `add_arguments`."""
    return train(env, eval_env, obs_dim, act_dim, args.steps, start=args.start, eval_every=args.eval_every,
                 seed=args.seed, gamma=args.gamma, threads=args.threads, on_eval=on_eval)
