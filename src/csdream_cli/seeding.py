"""Every seed csdream derives from a run's ``seed``, by name, in one place.

* :func:`stream`: an independent generator for one purpose of the training loop (``explore``,
  ``sampler``, ``eval`` ...), ``SeedSequence([seed, *name])``.
* :func:`episode_seed`: the reset seed of the ``index``-th episode of a split (``train``,
  ``eval``, ``random``), so a resumed run continues the same sequence of episodes.
* :func:`command_simulator_seed`: the simulator seed of a command run on a finished run
  (``eval``, ``probe``, ``visualize``), apart from the training simulator's (``seed`` itself).
  The offsets are the ones these commands have always used, so earlier results reproduce.
* A simulator splits its own seed into physics and background streams:
  :class:`csdream_cli.simulators.base.SimulatorSeeds`.
"""

from __future__ import annotations

import numpy as np

#: offset of each command's simulator seed from the run's seed (training uses the seed itself)
COMMAND_SIMULATOR_OFFSETS: dict[str, int] = {"eval": 1, "probe": 7, "visualize": 11}


def stream(seed: int, name: str) -> np.random.Generator:
    """An independent generator for one purpose (``explore``, ``sampler``, ``eval``...)."""
    key = [ord(ch) for ch in name]
    return np.random.default_rng(np.random.SeedSequence([seed, *key]))


def episode_seed(seed: int, split: str, index: int) -> int:
    """The reset seed of episode ``index``: resuming continues the same sequence of episodes."""
    ss = np.random.SeedSequence([seed, index, *[ord(c) for c in split]])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def command_simulator_seed(seed: int, command: str) -> int:
    """The seed of the simulator that ``csdream <command>`` builds for a run of seed ``seed``."""
    return seed + COMMAND_SIMULATOR_OFFSETS[command]
