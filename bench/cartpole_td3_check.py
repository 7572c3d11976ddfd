"""How fast and how steadily does reference TD3 learn the cart-pole tasks? A Python port.

The port integrates the same cart-pole (cart 10.47 kg, pole 5.0 kg capsule of 0.6 m, force 100*a,
rail +-1 m, 4 substeps of 0.0165/4 s) with the textbook equations of motion instead of rapier, so
it checks the tasks' design (reward, horizon, actuation) and what TD3 itself does on them, not
the rapier build. Tasks: `swingup` (horizon 250, the reward of `SwingUpReward::default()`) and
`balance` (`inverted-pendulum`: start within +-0.1 rad of upright, reward 1 per step, ends at
|th| > 0.2, horizon 1000). TD3 is `td3_reference.py` (sfujim/TD3) with 1k random start steps.
Prints the deterministic evaluation return (5 episodes) every `--eval-every` steps.

    pip install torch
    python3 bench/cartpole_td3_check.py --task swingup --steps 20000
    python3 bench/cartpole_td3_check.py --task balance --steps 15000 --eval-every 1000
"""

import argparse
import math

import numpy as np

from td3_reference import add_arguments, train_with

M_CART, M_POLE, L_COM = 10.47, 5.0, 0.3
I_POLE = M_POLE * (0.6**2 + 3 * 0.049**2) / 12.0  # about its centre, close enough for a capsule
G, FORCE, RAIL, DT, SUBSTEPS = 9.8, 100.0, 1.0, 0.0165 / 4, 4


class CartPole:
    def __init__(self, task, seed):
        self.task = task
        self.horizon = 250 if task == "swingup" else 1000
        self.rng = np.random.default_rng(seed)

    def reset(self):
        if self.task == "swingup":
            n = 0.05
            self.x, self.v, self.th, self.w = self.rng.uniform(-n, n, 4)
            self.th += math.pi
        else:
            self.x, self.v, self.w = 0.0, 0.0, 0.0
            self.th = self.rng.uniform(-0.1, 0.1)
        self.t = 0
        return self.obs()

    def obs(self):
        return np.array([self.x, self.v, math.cos(self.th), math.sin(self.th), self.w], dtype=np.float32)

    def step(self, a):
        a = float(np.clip(a[0], -1.0, 1.0))
        for _ in range(SUBSTEPS):
            s, c = math.sin(self.th), math.cos(self.th)
            # (M+m) xdd + m l c thdd = F + m l s w^2 ;  m l c xdd + (I + m l^2) thdd = m g l s
            a11, a12, b1 = M_CART + M_POLE, M_POLE * L_COM * c, FORCE * a + M_POLE * L_COM * s * self.w**2
            a21, a22, b2 = M_POLE * L_COM * c, I_POLE + M_POLE * L_COM**2, M_POLE * G * L_COM * s
            det = a11 * a22 - a12 * a21
            xdd, thdd = (b1 * a22 - a12 * b2) / det, (a11 * b2 - a21 * b1) / det
            self.v += xdd * DT
            self.w += thdd * DT
            self.x += self.v * DT
            self.th += self.w * DT
            if abs(self.x) > RAIL:  # an inelastic stop at the rail's end
                self.x, self.v = math.copysign(RAIL, self.x), 0.0
        self.t += 1
        if self.task == "balance":
            terminated = abs(self.th) > 0.2
            return self.obs(), 1.0, terminated, not terminated and self.t >= self.horizon
        upright = 0.5 * (1 + math.cos(self.th))
        centered = 1 - 0.25 * min(self.x**2, 1.0)
        small_control = 1 - 0.1 * a * a
        small_velocity = 0.5 * (1 + math.exp(-0.02 * self.w**2))
        return self.obs(), upright * centered * small_control * small_velocity, False, self.t >= self.horizon


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--task", choices=["swingup", "balance"], default="swingup")
    add_arguments(p, steps=20000, eval_every=2500)
    args = p.parse_args()
    env, eval_env = CartPole(args.task, args.seed), CartPole(args.task, args.seed + 100)
    horizon = eval_env.horizon
    train_with(args, env, eval_env, 5, 1,
               on_eval=lambda t, ret, sec: print(f"steps {t} eval return {ret:.1f} / {horizon} ({sec:.0f} s)", flush=True))


if __name__ == "__main__":
    main()
