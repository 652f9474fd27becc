"""csdream-atari: the Atari 100K benchmark (26 games on ale-py) as the csdream simulator ``atari``.

The ``csdream.simulators`` entry point ``atari`` names :data:`PLUGIN`. Importing this package is
cheap: it loads the config schema only; ``ale_py`` and OpenCV are imported by :func:`build`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from csdream_cli.registry import Plugin

from .config import AtariConfig
from .games import ATARI100K_GAMES

if TYPE_CHECKING:
    from csdream_cli.simulators.base import DistractorSpec, SimulatorSeeds

    from .env import AtariSimulator

__version__ = "0.1.0"
__all__ = ["ATARI100K_GAMES", "AtariConfig", "PLUGIN", "build"]


def build(params: AtariConfig, *, distractor: DistractorSpec, seeds: SimulatorSeeds) -> AtariSimulator:
    """The ``atari`` simulator factory: imports ale-py and builds an :class:`~.env.AtariSimulator`."""
    from .env import build as build_simulator  # ale-py only when a simulator is built

    return build_simulator(params, distractor=distractor, seeds=seeds)


PLUGIN = Plugin(
    name="atari",
    config=AtariConfig,
    factory=build,
    description="Atari 100K on ale-py (26 games, DreamerV3 atari100k settings: frameskip 4, max-pool, 64x64 RGB)",
    extra={
        "true_state": "console RAM, 128 bytes as float32 (names: ram_000 .. ram_127)",
        "action_space": "Discrete(n): the game's minimal action set (all 18 with full_action_space)",
        "games": list(ATARI100K_GAMES),
        "distractors": ["none"],
    },
)
