"""One folder per run, written so that a crash at any moment leaves it readable.

Layout::

    RUN_DIR/
      config.yaml        the fully resolved config (rebuilds the run exactly)
      run.json           versions, seed, device, command line, simulator metadata
      metrics.jsonl      one JSON object per logged step
      tb/                TensorBoard event files
      checkpoints/       ckpt_<env step>.pt (model, optimisers, normaliser, counters, RNG states)
      replay/            one compressed .npz per finished episode
      eval/              evaluation results

Checkpoints and JSON files are written atomically: to a temporary file in the same folder, flushed
and fsync'ed, then renamed over the target, so a reader sees either the old or the new file.
"""

from __future__ import annotations

import io
import json
import os
import platform
import re
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import RunDirError

CONFIG = "config.yaml"
RUN_INFO = "run.json"
METRICS = "metrics.jsonl"
_CKPT = re.compile(r"^ckpt_(\d+)\.pt$")


# --------------------------------------------------------------------------- atomic writes


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _slow_write_seconds(path: Path) -> float:
    """``CSDREAM_FAULT_SLOW_WRITE=<suffix>:<seconds>`` slows writes of matching files (tests only)."""
    spec = os.environ.get("CSDREAM_FAULT_SLOW_WRITE", "")
    suffix, _, seconds = spec.partition(":")
    if suffix and path.name.endswith(suffix):
        try:
            return float(seconds)
        except ValueError:
            return 0.0
    return 0.0


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that ``path`` is never seen half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            slow = _slow_write_seconds(path)
            if slow:  # fault-injection hook for the crash tests: a write that takes a while
                f.write(data[: len(data) // 2])
                f.flush()
                time.sleep(slow)
                f.write(data[len(data) // 2 :])
            else:
                f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=str) + "\n")


def atomic_torch_save(obj: Any, path: Path) -> None:
    """``torch.save`` through :func:`atomic_write_bytes`."""
    import torch

    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def clean_temporaries(folder: Path) -> None:
    """Remove leftovers of interrupted atomic writes (``.name.*.tmp``) in ``folder``."""
    for tmp in Path(folder).glob(".*.tmp"):
        try:
            tmp.unlink()
        except OSError:
            pass


# --------------------------------------------------------------------------- the run folder


def versions() -> dict[str, str]:
    """Versions of Python, csdream and the libraries that change results."""
    from importlib import metadata

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("csdream", "torch", "numpy", "mujoco", "dm-control", "gymnasium", "opencv-python-headless"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out


@dataclass(frozen=True)
class RunDir:
    """A run directory. Create one with :meth:`create`, reopen one with :meth:`open`."""

    path: Path

    @property
    def config_path(self) -> Path:
        return self.path / CONFIG

    @property
    def info_path(self) -> Path:
        return self.path / RUN_INFO

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def replay(self) -> Path:
        return self.path / "replay"

    @property
    def tensorboard(self) -> Path:
        return self.path / "tb"

    @property
    def eval(self) -> Path:
        return self.path / "eval"

    def inside(self, relative: str | Path) -> Path:
        """``relative`` resolved inside the run directory; refuses paths that escape it."""
        root = self.path.resolve()
        target = (root / relative).resolve()
        if target != root and root not in target.parents:
            raise RunDirError(f"path '{relative}' would write outside the run directory {root}")
        return target

    # -------------------------------------------------------------- create / open

    @classmethod
    def create(cls, path: Path, config_yaml: str, info: dict[str, Any]) -> RunDir:
        """Make a new run folder with its config and ``run.json``."""
        path = Path(path)
        if (path / CONFIG).exists():
            raise RunDirError(f"{path} already holds a run; re-run the same command to resume it")
        if path.exists() and not path.is_dir():
            raise RunDirError(f"run directory {path} exists and is not a folder")
        run = cls(path)
        for folder in (path, run.checkpoints, run.replay, run.tensorboard):
            folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run.config_path, config_yaml)
        full = {"versions": versions(), "command": sys.argv, **info}
        atomic_write_json(run.info_path, full)
        return run

    @classmethod
    def open(cls, path: Path) -> RunDir:
        """Reopen an existing run; a folder that is not a run is a clear error."""
        path = Path(path)
        if not path.exists():
            raise RunDirError(f"run directory '{path}' does not exist")
        if not path.is_dir():
            raise RunDirError(f"'{path}' is not a folder, so not a run directory")
        if not (path / CONFIG).is_file():
            raise RunDirError(f"'{path}' is not a csdream run: it has no {CONFIG} (train one with 'csdream train')")
        return cls(path)

    @staticmethod
    def is_run(path: Path) -> bool:
        return (Path(path) / CONFIG).is_file()

    def config_dict(self) -> dict[str, Any]:
        try:
            data = yaml.safe_load(self.config_path.read_text())
        except yaml.YAMLError as exc:
            raise RunDirError(f"{self.config_path} is not valid YAML: {exc}") from None
        if not isinstance(data, dict):
            raise RunDirError(f"{self.config_path} does not hold a config mapping")
        return data

    def info(self) -> dict[str, Any]:
        try:
            return json.loads(self.info_path.read_text())
        except (OSError, json.JSONDecodeError):
            return {}

    def update_info(self, **fields: Any) -> None:
        info = self.info()
        info.update(fields)
        atomic_write_json(self.info_path, info)

    # -------------------------------------------------------------- checkpoints

    def checkpoint_steps(self) -> list[int]:
        """Env steps of the complete checkpoints on disk, ascending."""
        if not self.checkpoints.is_dir():
            return []
        steps = []
        for p in self.checkpoints.iterdir():
            m = _CKPT.match(p.name)
            if m:
                steps.append(int(m.group(1)))
        return sorted(steps)

    def checkpoint_path(self, step: int) -> Path:
        return self.checkpoints / f"ckpt_{step:010d}.pt"

    def latest_checkpoint(self) -> Path | None:
        steps = self.checkpoint_steps()
        return self.checkpoint_path(steps[-1]) if steps else None

    def find_checkpoint(self, which: str | int = "latest") -> Path:
        """``latest`` or an env step; a run without checkpoints is a clear error."""
        steps = self.checkpoint_steps()
        if not steps:
            raise RunDirError(f"run '{self.path}' has no checkpoint yet (checkpoints/ is empty)")
        if str(which) == "latest":
            return self.checkpoint_path(steps[-1])
        try:
            step = int(which)
        except ValueError:
            raise RunDirError(f"checkpoint '{which}' is not 'latest' or a step number") from None
        if step not in steps:
            shown = ", ".join(map(str, steps[-8:]))
            raise RunDirError(f"run '{self.path}' has no checkpoint at step {step}; it has: {shown}")
        return self.checkpoint_path(step)

    def prune_checkpoints(self, keep: int) -> None:
        """Delete all but the ``keep`` newest checkpoints."""
        for step in self.checkpoint_steps()[:-keep]:
            try:
                self.checkpoint_path(step).unlink()
            except OSError:
                pass
