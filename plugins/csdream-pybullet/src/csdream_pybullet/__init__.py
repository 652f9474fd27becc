"""csdream-pybullet: PyBullet locomotion from pixels as the csdream simulator ``bullet``.

The ``csdream.simulators`` entry point ``bullet`` names :data:`PLUGIN`. Importing this package is
cheap: it loads the config schema only; ``pybullet`` is imported by :func:`build`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from csdream_cli.registry import Plugin

from .config import BulletConfig
from .tasks import TASK_NAMES

if TYPE_CHECKING:
    from csdream_cli.simulators.base import DistractorSpec, SimulatorSeeds

    from .env import BulletSimulator

__version__ = "0.1.0"
__all__ = ["BulletConfig", "PLUGIN", "TASK_NAMES", "build"]


def build(params: BulletConfig, *, distractor: DistractorSpec, seeds: SimulatorSeeds) -> BulletSimulator:
    """The ``bullet`` simulator factory: imports pybullet and builds a :class:`~.env.BulletSimulator`."""
    from .env import build as build_simulator  # pybullet only when a simulator is built

    return build_simulator(params, distractor=distractor, seeds=seeds)


PLUGIN = Plugin(
    name="bullet",
    config=BulletConfig,
    factory=build,
    description="PyBullet locomotion from pixels (hopper, walker, cheetah; CPU tiny renderer), "
                "with distractor compositing",
    extra={
        "true_state": "joint positions and velocities, torso position, quaternion, linear and angular velocity "
                      "(names: qpos/<joint>, qvel/<joint>, torso/<part>)",
        "action_space": "Box(-1, 1): one torque per actuated joint",
        "tasks": list(TASK_NAMES),
        "compositors": ["segmentation", "color_threshold", "color_threshold_ge"],
    },
)
