"""PyBullet's locomotion tasks (pybullet_envs), the originals cemd rebuilds on rapier, behind the
interface of `td3_reference.py`: `reset() -> obs`, `step(a) -> (obs, reward, terminated, truncated)`
with the 1000-step horizon.

Setup (pybullet_envs needs the old gym):  pip install pybullet "gym==0.26.2" "setuptools<70"
"""
import warnings

warnings.filterwarnings("ignore")
import gym.envs.registration as registration  # noqa: E402


class _Registry(dict):
    """pybullet_envs registers itself through gym's pre-0.26 `registry.env_specs`."""

    @property
    def env_specs(self):
        return self


registration.registry = _Registry(registration.registry)
import gym  # noqa: E402

gym.envs.registry = registration.registry
from pybullet_envs import gym_locomotion_envs as _envs  # noqa: E402

CLASSES = {
    "ant": _envs.AntBulletEnv,
    "hopper": _envs.HopperBulletEnv,
    "walker2d": _envs.Walker2DBulletEnv,
    "halfcheetah": _envs.HalfCheetahBulletEnv,
    "humanoid": _envs.HumanoidBulletEnv,
}
HORIZON = 1000


class Task:
    """One PyBullet task with a step counter for the horizon; `env` is PyBullet's env
    (`env.rewards` holds the last step's terms: alive, progress, electricity, joints at limit,
    feet collision)."""

    def __init__(self, name, seed):
        self.env = CLASSES[name]()
        self.env.seed(seed)
        self.obs_dim = self.env.observation_space.shape[0]
        self.act_dim = self.env.action_space.shape[0]
        self.t = 0

    def reset(self):
        self.t = 0
        return self.env.reset()

    def step(self, a):
        obs, reward, done, _ = self.env.step(a)
        self.t += 1
        return obs, reward, bool(done), not done and self.t >= HORIZON

    def x(self):
        return self.env.robot.body_xyz[0]
