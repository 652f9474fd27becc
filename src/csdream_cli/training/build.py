"""Build the agent of a config, and reopen the agent of a run from one of its checkpoints."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

from .. import registry
from ..config import ResolvedConfig, validate
from ..rundir import RunDir
from .checkpoint import check_compatible, load_agent_state, load_checkpoint


def build_agent(cfg: ResolvedConfig, obs_shape: tuple[int, ...], action_space: gym.Space, device: torch.device) -> Any:
    """The world model named by ``cfg`` wrapped in a DreamerV3 behaviour-learning agent.

    ``agent.precision`` is resolved here, once, for ``device`` (``auto``: bf16 where the hardware
    computes it natively, see :func:`csdream_cli.hardware.resolve_precision`; an explicit ``bf16``
    that would be emulated warns once): the agent gets ``fp32`` or ``bf16`` (``agent.cfg.precision``)
    and the reason (``agent.precision_reason``).
    """
    from ..agent import Agent
    from ..hardware import choose_precision

    precision, reason = choose_precision(cfg.agent.precision, device)
    plugin = registry.get("world_model", cfg.world_model.name)
    world_model = plugin.factory(cfg.world_model.params, obs_shape=tuple(obs_shape), action_space=action_space)
    agent_cfg = cfg.agent.model_copy(update={"precision": precision})
    return Agent(world_model, agent_cfg, action_space, device, precision_reason=reason)


@dataclass
class LoadedRun:
    """A run reopened for analysis: its config, agent (in eval mode) and checkpoint."""

    run: RunDir
    cfg: ResolvedConfig
    agent: Any
    checkpoint: Path
    step: int
    data: dict[str, Any]


def load_run(path: Path, checkpoint: str | int = "latest", device: torch.device | str = "cpu") -> LoadedRun:
    """Reopen ``path`` and load ``checkpoint`` (``latest`` or an env step) into a fresh agent.

    Reads only: a folder that is not a run, a run without checkpoints, an unsafe or damaged
    checkpoint, or one made for another world model is a one-line :class:`RunDirError`.
    """
    from ..simulators import make as make_simulator

    run = RunDir.open(Path(path))
    run.check_layout()
    cfg = validate(run.config_dict(), source=str(run.config_path))
    ckpt_path = run.find_checkpoint(checkpoint)
    data = load_checkpoint(ckpt_path, map_location=device)
    check_compatible(data, ckpt_path, cfg.world_model.name, cfg.simulator.name)
    env = make_simulator(cfg, seed=cfg.seed, split="eval")
    # analysis runs a few passes of new shapes: compiling them would take longer than running them
    cfg = dataclasses.replace(cfg, agent=cfg.agent.model_copy(update={"compile": "off"}))
    try:
        agent = build_agent(cfg, tuple(env.observation_space.shape or ()), env.action_space, torch.device(device))
    finally:
        env.close()
    load_agent_state(agent, data, ckpt_path)
    step = int(data.get("counters", {}).get("env_steps", 0))
    return LoadedRun(run=run, cfg=cfg, agent=agent, checkpoint=ckpt_path, step=step, data=data)
