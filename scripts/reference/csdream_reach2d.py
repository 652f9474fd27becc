"""csdream's ``reach2d`` (with the quickstart's distractor) as an environment of NM512/dreamerv3-torch.

Copied into a checkout of that repository as ``envs/csdream_reach2d.py`` by
``scripts/reference_comparison.sh`` (TASK=reach2d); its ``dreamer.py`` reaches it as the task
``csdream_quickstart``. Written for NM512's env interface (gym 0.26-era dict observations with
``is_first``/``is_terminal``); nothing of NM512 is in this file. Needs csdream importable from
NM512's venv (``pip install --no-deps -e CSDREAM`` plus pydantic, gymnasium, pyyaml, rich, typer).
"""

import gym
import numpy as np

from csdream_cli.config import load_config
from csdream_cli.simulators import make


class CsdreamReach2D:
    metadata = {}

    def __init__(self, preset="quickstart", seed=0):
        self._env = make(load_config(preset), seed=seed, split="train")
        self.reward_range = [-np.inf, np.inf]

    @property
    def observation_space(self):
        return gym.spaces.Dict({"image": gym.spaces.Box(0, 255, self._env.observation_space.shape, dtype=np.uint8)})

    @property
    def action_space(self):
        return gym.spaces.Box(-1.0, 1.0, self._env.action_space.shape, dtype=np.float32)

    def step(self, action):
        image, reward, terminated, truncated, _ = self._env.step(np.asarray(action, np.float32))
        obs = {"image": image, "is_first": False, "is_terminal": bool(terminated)}
        return obs, float(reward), bool(terminated or truncated), {"discount": np.float32(0.0 if terminated else 1.0)}

    def reset(self):
        image, _ = self._env.reset()
        return {"image": image, "is_first": True, "is_terminal": False}
