#!/usr/bin/env python3
"""PyTorch CPU reference for `cemd-learner bench`: the same update on the same shapes.

sfujim/TD3's design (actor 256-256 tanh, twin critics 256-256 as two modules, Adam 3e-4, batch 256,
target noise 0.2 clipped 0.5, policy delay 2, tau 0.005) on random replay data. `--variant td3` is plain
TD3 (the anchor in REFERENCE.md); `--variant cemd4` adds the CEMD terms the Rust learner computes:
an upper-bound TD target (0.15 MSE) and an n-step lower bound (0.15 relu(y_LB - Q)^2) whose bootstrap
needs a second target evaluation at s_{t+n} (stacked with s' into one forward pass, as in Rust).

Prints one line ending in `updates/s: <number>`.

    pip install torch
    python3 bench/torch_td3.py --obs 15 --act 3 --threads 1 --updates 2000 --variant cemd4
"""

import argparse
import copy
import os
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Actor(nn.Module):
    def __init__(self, obs, act, max_action=1.0):
        super().__init__()
        self.l1 = nn.Linear(obs, 256)
        self.l2 = nn.Linear(256, 256)
        self.l3 = nn.Linear(256, act)
        self.max_action = max_action

    def forward(self, s):
        a = F.relu(self.l1(s))
        a = F.relu(self.l2(a))
        return self.max_action * torch.tanh(self.l3(a))


class Critic(nn.Module):
    def __init__(self, obs, act):
        super().__init__()
        self.l1 = nn.Linear(obs + act, 256)
        self.l2 = nn.Linear(256, 256)
        self.l3 = nn.Linear(256, 1)
        self.l4 = nn.Linear(obs + act, 256)
        self.l5 = nn.Linear(256, 256)
        self.l6 = nn.Linear(256, 1)

    def forward(self, s, a):
        sa = torch.cat([s, a], 1)
        q1 = self.l3(F.relu(self.l2(F.relu(self.l1(sa)))))
        q2 = self.l6(F.relu(self.l5(F.relu(self.l4(sa)))))
        return q1, q2

    def q1(self, s, a):
        sa = torch.cat([s, a], 1)
        return self.l3(F.relu(self.l2(F.relu(self.l1(sa)))))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--obs", type=int, default=15)
    p.add_argument("--act", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--updates", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=50)
    p.add_argument("--variant", choices=["td3", "cemd4"], default="cemd4")
    p.add_argument("--replay", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    obs, act, batch = args.obs, args.act, 256
    gamma, tau, noise, noise_clip, delay = 0.99, 0.005, 0.2, 0.5, 2
    lam_ub, lam_lb, n_step = (0.15, 0.15, 6) if args.variant == "cemd4" else (0.0, 0.0, 1)

    # Random replay columns (the n-step pieces precomputed per slot, as the Rust buffer walks them).
    N = args.replay
    S = torch.rand(N, obs) * 2 - 1
    A = torch.rand(N, act) * 2 - 1
    S2 = torch.rand(N, obs) * 2 - 1
    R = torch.rand(N, 1) * 5
    RUB = R + torch.rand(N, 1) * 0.5
    ND = torch.ones(N, 1)
    LB_R = torch.rand(N, 1) * 20
    LB_D = torch.full((N, 1), gamma**n_step)
    LB_S = torch.rand(N, obs) * 2 - 1

    actor = Actor(obs, act)
    actor_t = copy.deepcopy(actor)
    critic = Critic(obs, act)
    critic_t = copy.deepcopy(critic)
    a_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    c_opt = torch.optim.Adam(critic.parameters(), lr=3e-4)
    it = 0

    def update():
        nonlocal it
        it += 1
        idx = torch.randint(0, N, (batch,))
        s, a, s2, r, rub, nd = S[idx], A[idx], S2[idx], R[idx], RUB[idx], ND[idx]
        with torch.no_grad():
            nxt = torch.cat([s2, LB_S[idx]], 0) if lam_lb > 0 else s2
            eps = (torch.randn(nxt.shape[0], act) * noise).clamp(-noise_clip, noise_clip)
            a2 = (actor_t(nxt) + eps).clamp(-1.0, 1.0)
            tq1, tq2 = critic_t(nxt, a2)
            tq = torch.min(tq1, tq2)
            y = r + nd * gamma * tq[:batch]
            y_ub = rub + nd * gamma * tq[:batch]
            y_lb = LB_R[idx] + LB_D[idx] * tq[batch:] if lam_lb > 0 else None
        q1, q2 = critic(s, a)
        loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        if lam_ub > 0:
            loss = loss + lam_ub * (F.mse_loss(q1, y_ub) + F.mse_loss(q2, y_ub))
        if lam_lb > 0:
            loss = loss + lam_lb * ((F.relu(y_lb - q1) ** 2).mean() + (F.relu(y_lb - q2) ** 2).mean())
        c_opt.zero_grad()
        loss.backward()
        c_opt.step()
        if it % delay == 0:
            actor_loss = -critic.q1(s, actor(s)).mean()
            a_opt.zero_grad()
            actor_loss.backward()
            a_opt.step()
            with torch.no_grad():
                for p_, tp in zip(critic.parameters(), critic_t.parameters()):
                    tp.mul_(1 - tau).add_(p_, alpha=tau)
                for p_, tp in zip(actor.parameters(), actor_t.parameters()):
                    tp.mul_(1 - tau).add_(p_, alpha=tau)

    for _ in range(args.warmup):
        update()
    load = os.getloadavg()[0]
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(args.updates):
        update()
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    print(
        f"torch {torch.__version__} td3 reference obs {obs} act {act} threads {args.threads} "
        f"variant {args.variant} batch {batch} (load avg {load:.2f} before; {cpu:.2f} cpu-s): "
        f"{args.updates} updates in {dt:.2f} s, updates/s: {args.updates / dt:.1f}"
    )


if __name__ == "__main__":
    main()
