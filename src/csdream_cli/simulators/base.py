"""The simulator contract: what every csdream simulator plugin provides and receives.

A simulator is a :class:`gymnasium.Env` (subclass :class:`Simulator`) whose

* ``observation_space`` is ``Box(0, 255, (H, W, 3), uint8)``: frames are HWC ``uint8`` RGB;
* ``action_space`` is a ``Box`` (continuous control, ``[-1, 1]`` for DMC) or ``Discrete``;
* ``reset(seed=None, options=None)`` returns ``(obs, info)`` and ``step(action)`` returns
  ``(obs, reward, terminated, truncated, info)``; ``truncated`` is ``True`` on the step that
  reaches the episode length;
* ``info["true_state"]`` is a finite ``float32`` vector of the true agent state, named element by
  element by the ``true_state_names`` attribute (probes of the latent states regress on it);
* ``action_repeat`` is how many simulator steps one agent step takes;
* ``run_info`` is a JSON-serialisable dict of what a run must record (task, rendering, compositor,
  distractor, whether the background is synthetic, the resolved video lists, the split).

A simulator plugin's factory has the signature::

    factory(params: <its PluginConfig>, *, distractor: DistractorSpec, seeds: SimulatorSeeds)
        -> Simulator

It builds its background with ``distractor.build((height, width))`` at the size it needs (``None``
for the clean benchmark) and draws physics randomness from ``seeds.physics`` and background
randomness from ``seeds.background_rng()``: two independent streams, different for the ``train``
and ``eval`` splits. ``reset(seed=s)`` re-derives both streams with :meth:`SimulatorSeeds.derive`.
The agent's exploration noise is the agent's own stream, not the simulator's.

Optionally, ``Plugin.extra["spaces"]`` is a function ``spaces(params) -> (observation_space,
action_space)`` (or ``None`` where they cannot be known without building the simulator): tools that
need only the spaces (``csdream bench --env-steps 0``) then never start the physics engine or its
renderer. It must agree with what the factory builds; the plugin's tests check that.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from ..config.base import PluginConfig
from ..distractors.base import SPLITS, BackgroundSource
from ..errors import ConfigError

#: The spawn-key stream of each split: eval never reuses train's randomness.
SPLIT_STREAMS: dict[str, int] = {"train": 0, "eval": 1}
_PHYSICS, _BACKGROUND, _GYM = 0, 1, 2


@dataclass(frozen=True)
class SimulatorSeeds:
    """The independent seed streams of one simulator, derived from a run seed and a split."""

    seed: int
    split: str
    physics: np.random.SeedSequence
    background: np.random.SeedSequence

    @classmethod
    def derive(cls, seed: int, split: str = "train") -> SimulatorSeeds:
        """Streams for ``seed`` and ``split``: ``SeedSequence(seed, spawn_key=(split, stream))``."""
        if split not in SPLIT_STREAMS:
            raise ConfigError(f"unknown split '{split}'; choose from: {', '.join(SPLITS)}")
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
        key = SPLIT_STREAMS[split]
        return cls(
            seed=int(seed),
            split=split,
            physics=np.random.SeedSequence(int(seed), spawn_key=(key, _PHYSICS)),
            background=np.random.SeedSequence(int(seed), spawn_key=(key, _BACKGROUND)),
        )

    def physics_seed(self) -> int:
        """A 32-bit integer seed for simulators that take one (dm_control's ``RandomState``)."""
        return int(self.physics.generate_state(1, dtype=np.uint32)[0])

    def physics_rng(self) -> np.random.Generator:
        """A fresh generator of the physics stream (for simulators written in NumPy)."""
        return np.random.Generator(np.random.PCG64(self.physics))

    def background_rng(self) -> np.random.Generator:
        """A fresh generator of the background stream."""
        return np.random.Generator(np.random.PCG64(self.background))

    def gym_rng(self) -> np.random.Generator:
        """A third stream for Gymnasium's ``env.np_random`` (wrappers); simulators leave it alone."""
        sequence = np.random.SeedSequence(self.seed, spawn_key=(SPLIT_STREAMS[self.split], _GYM))
        return np.random.Generator(np.random.PCG64(sequence))


@dataclass(frozen=True)
class DistractorSpec:
    """The distractor a simulator should composite: the plugin, its validated config, the split."""

    name: str
    params: PluginConfig
    split: str
    factory: Callable[..., BackgroundSource | None]
    synthetic: bool = False

    def build(self, size: tuple[int, int]) -> BackgroundSource | None:
        """The background source at frame ``size`` = (height, width); ``None`` for ``none``."""
        return self.factory(self.params, size=(int(size[0]), int(size[1])), split=self.split)

    @property
    def compositor(self) -> str | None:
        """How the background is composited (``None`` when nothing replaces it)."""
        return getattr(self.params, "compositor", None) if self.name != "none" else None

    @classmethod
    def clean(cls, split: str = "train") -> DistractorSpec:
        """No distractor: the clean benchmark."""
        from ..distractors.none import NoneConfig, build

        return cls("none", NoneConfig(), split, build, False)


class Simulator(gym.Env[np.ndarray, Any]):
    """Base class of csdream simulators (see the module docstring for the contract)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"]}
    #: simulator steps per agent step
    action_repeat: int = 1
    #: one name per element of ``info["true_state"]``
    true_state_names: list[str]

    @property
    @abstractmethod
    def run_info(self) -> dict[str, Any]:
        """JSON-serialisable facts a run records about this simulator and its background."""
