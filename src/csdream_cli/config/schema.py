"""The run-level config sections that are not plugins: the top level and ``train``.

Step counts (``steps``, ``prefill``, ``eval_every``, ``checkpoint_every``, ``log_every``) are in
**environment steps** (with action repeat 2, one agent step is two env steps), the unit the paper's
plots use ("500K timesteps"). ``replay_capacity`` counts stored agent steps (transitions).
"""

from __future__ import annotations

import re
from typing import Any, Literal

from pydantic import Field, field_validator

from .base import PluginConfig


class TrainConfig(PluginConfig):
    """The training loop: replay, update schedule, evaluation, checkpoints, logging."""

    steps: int = Field(500_000, ge=1, description="environment steps to train for (with action repeat)")
    train_ratio: float = Field(
        512.0, gt=0, description="replayed steps per agent step (DreamerV3 dmc_vision: 512)"
    )
    batch_size: int = Field(16, ge=1, description="sequences per batch")
    batch_length: int = Field(64, ge=2, description="steps per sequence")
    prefill: int = Field(2500, ge=0, description="environment steps of random-policy data before updates")
    replay_capacity: int = Field(1_000_000, ge=1, description="agent steps kept in replay (oldest episodes evicted)")
    replay_memmap: bool = Field(False, description="keep replay frames in an on-disk memory map instead of RAM")
    eval_every: int = Field(10_000, ge=0, description="environment steps between evaluations (0: never)")
    eval_episodes: int = Field(10, ge=0, description="episodes per periodic evaluation")
    eval_policy: Literal["sample", "mode"] = Field(
        "sample",
        description="actions in evaluation: sample from the policy (DreamerV3 v1) | mode (deterministic)",
    )
    random_baseline_episodes: int = Field(
        10, ge=0,
        description="episodes of a uniform random policy measured once per run on the eval simulator and "
        "reported next to every evaluation (0: off)",
    )
    checkpoint_every: int = Field(10_000, ge=1, description="environment steps between checkpoints")
    keep_checkpoints: int = Field(3, ge=1, description="newest checkpoints kept on disk")
    log_every: int = Field(1_000, ge=1, description="environment steps between metric log lines")
    threads: int | None = Field(
        None, ge=1, description="torch CPU threads (null: torch's default, one per core); 1 is fastest for tiny networks"
    )
    keep_freed_memory: bool = Field(
        True,
        description="let glibc keep freed memory for reuse instead of returning and re-faulting it each update "
        "(faster train steps on Linux; the process keeps its peak memory)",
    )
    max_bad_updates: int = Field(
        10, ge=1, description="consecutive non-finite updates after which training stops"
    )
    loggers: list[Literal["jsonl", "tensorboard", "wandb", "mlflow"]] = Field(
        ["jsonl", "tensorboard"],
        description="where metrics go: jsonl (metrics.jsonl, always: resume and the reports read it), tensorboard "
        "(tb/), wandb (Weights & Biases, extra [wandb]), mlflow (extra [mlflow])",
    )
    tracker_project: str = Field(
        "csdream", min_length=1, description="wandb project and mlflow experiment of the run"
    )
    wandb_mode: Literal["offline", "online"] = Field(
        "offline", description="wandb: offline (files under the run's wandb/, `wandb sync` later) | online"
    )

    @field_validator("loggers")
    @classmethod
    def _loggers_keep_jsonl(cls, value: list[str]) -> list[str]:
        if "jsonl" not in value:
            raise ValueError("must include jsonl: resuming and csdream ablate --report read metrics.jsonl")
        if len(set(value)) != len(value):
            raise ValueError(f"names a logger twice: {value}")
        return value


_DEVICE = re.compile(r"^(auto|cpu|cuda(:\d+)?|mps)$")


class RunConfig(PluginConfig):
    """The top level of a run's config. Plugin sections are validated by their plugin's schema."""

    description: str = Field("", description="what this preset is for")
    seed: int = Field(0, ge=0, description="master seed (physics, background, exploration and torch streams derive from it)")
    device: str = Field("auto", description="auto | cpu | cuda | cuda:N | mps")
    simulator: dict[str, Any] = Field(default_factory=lambda: {"name": "dmc"}, description="simulator plugin section")
    world_model: dict[str, Any] = Field(default_factory=lambda: {"name": "csrssm"}, description="world-model plugin section")
    agent: dict[str, Any] = Field(default_factory=dict, description="behaviour learning (actor, critic, imagination)")
    train: dict[str, Any] = Field(default_factory=dict, description="training loop")

    @field_validator("device")
    @classmethod
    def _device(cls, value: str) -> str:
        if not _DEVICE.match(value):
            raise ValueError(f"'{value}' is not a device; use auto, cpu, cuda, cuda:N or mps")
        return value
