"""Checkpoints: everything needed to continue a run, loadable with ``weights_only=True``.

A checkpoint holds only tensors and plain containers (dicts, lists, numbers, strings), so
``torch.load(path, weights_only=True)`` can read it and a downloaded checkpoint cannot run code.
"""

from __future__ import annotations

import pickle
import random
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import CsdreamError, RunDirError
from ..rundir import RunDir, atomic_torch_save, clean_temporaries

FORMAT = 1


class CheckpointWriteError(CsdreamError):
    """Writing a checkpoint failed (e.g. the disk is full); the previous one is untouched."""

    exit_code = 4


def rng_state(explore: np.random.Generator, sampler: np.random.Generator) -> dict[str, Any]:
    """Python, NumPy, torch (and CUDA) RNG states as plain containers."""
    state: dict[str, Any] = {
        "python": list(random.getstate()[1]),
        "python_version": random.getstate()[0],
        "python_gauss": random.getstate()[2],
        "torch": torch.get_rng_state(),
        "explore": explore.bit_generator.state,
        "sampler": sampler.bit_generator.state,
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any], explore: np.random.Generator, sampler: np.random.Generator) -> None:
    random.setstate((state["python_version"], tuple(state["python"]), state["python_gauss"]))
    torch.set_rng_state(state["torch"])
    explore.bit_generator.state = state["explore"]
    sampler.bit_generator.state = state["sampler"]
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(run: RunDir, step: int, payload: dict[str, Any], keep: int) -> Path:
    """Write ``checkpoints/ckpt_<step>.pt`` atomically and prune old ones."""
    path = run.checkpoint_path(step)
    previous = run.latest_checkpoint()
    try:
        atomic_torch_save({"format": FORMAT, **payload}, path)
    except OSError as exc:
        kept = f"the previous checkpoint {previous.name} is intact" if previous else "no earlier checkpoint exists"
        raise CheckpointWriteError(f"could not write checkpoint {path}: {exc.strerror or exc}; {kept}") from None
    run.prune_checkpoints(keep)
    return path


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; a damaged file is a clear error."""
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, OSError) as exc:
        raise RunDirError(f"checkpoint {path} cannot be read ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise RunDirError(f"{path} is not a csdream checkpoint (format {FORMAT})")
    return data


def check_compatible(data: dict[str, Any], path: Path, world_model: str, simulator: str) -> None:
    """Refuse a checkpoint made for another world model or simulator."""
    for what, mine in (("world_model", world_model), ("simulator", simulator)):
        theirs = data.get(what)
        if theirs is not None and theirs != mine:
            raise RunDirError(
                f"checkpoint {path.name} was made with {what.replace('_', ' ')} '{theirs}', "
                f"but this run uses '{mine}'"
            )


def latest_loadable(run: RunDir, map_location: str | torch.device = "cpu") -> tuple[Path, dict[str, Any]] | None:
    """The newest checkpoint that loads (a torn newest file falls back to the previous one)."""
    clean_temporaries(run.checkpoints)
    for step in reversed(run.checkpoint_steps()):
        path = run.checkpoint_path(step)
        try:
            return path, load_checkpoint(path, map_location)
        except RunDirError:
            continue
    return None
