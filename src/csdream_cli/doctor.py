"""``csdream doctor``: what this machine can run, one line per check, with a fix for each failure.

Checks, in order: Python, the torch build and its threads, the CPU's vector units (bf16), CUDA,
the C++ compiler that ``agent.compile`` needs on a CPU, the default preset (``quickstart``: its
simulator is built and stepped, its agent built), MuJoCo rendering with each headless back-end
(EGL, OSMesa: one DMC frame rendered in a fresh process, timed), the registered plugins, and the
optional extras. Each :class:`Check` says which use needs it (``needed_for``); the command exits
non-zero when a check the default preset needs fails, so a script can run ``csdream doctor``
before anything else.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from typing import Literal

Status = Literal["ok", "warn", "fail", "info"]

#: the preset ``csdream train`` runs in the README's first command
DEFAULT_PRESET = "quickstart"

#: optional extras: (import name, distribution, what it is for, how to install it)
EXTRAS: tuple[tuple[str, str, str, str], ...] = (
    ("dm_control", "dm-control", "DMC presets", "pip install dm-control"),
    ("cv2", "opencv-python-headless", "video distractors (Kinetics, DAVIS) and MP4s", "pip install opencv-python-headless"),
    ("tensorboard", "tensorboard", "TensorBoard event files", "pip install tensorboard"),
    ("sklearn", "scikit-learn", "csdream probe", "pip install scikit-learn"),
    ("rliable", "rliable", "IQM and probability of improvement in ablate --report", "pip install 'csdream[stats]'"),
    ("ray", "ray", "ablate --launcher ray", "pip install 'csdream[ray]'"),
    ("submitit", "submitit", "ablate --launcher slurm", "pip install 'csdream[slurm]'"),
    ("wandb", "wandb", "train.loggers: wandb", "pip install 'csdream[wandb]'"),
    ("mlflow", "mlflow-skinny", "train.loggers: mlflow", "pip install 'csdream[mlflow]'"),
    ("yt_dlp", "yt-dlp", "csdream data kinetics", "pip install 'csdream[data]'"),
    ("pybullet", "pybullet", "PyBullet presets (csdream-pybullet)", "pip install 'csdream[pybullet]'"),
    ("ale_py", "ale-py", "Atari presets (csdream-atari)", "pip install 'csdream[atari]'"),
)

#: the headless MuJoCo back-ends tried, and the seconds one render may take (llvmpipe is slow to start)
RENDER_BACKENDS: tuple[str, ...] = ("egl", "osmesa")
RENDER_TIMEOUT_S = 180.0


@dataclass(frozen=True)
class Check:
    """One line of the report."""

    name: str
    status: Status
    detail: str
    #: what to do about a ``warn`` or ``fail`` (empty when nothing is to be done)
    fix: str = ""
    #: ``default preset`` (a failure makes the command exit non-zero), ``dmc``, ``optional``, ...
    needed_for: str = "optional"


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def check_python() -> Check:
    ok = sys.version_info >= (3, 11)
    return Check("python", "ok" if ok else "fail", f"{platform.python_version()} ({sys.executable})",
                 "" if ok else "csdream needs Python 3.11 or newer", "default preset")


def check_torch() -> Check:
    import torch

    cuda = torch.version.cuda
    build = f"CUDA {cuda}" if cuda else "CPU build"
    return Check("torch", "ok", f"{torch.__version__} ({build}), {torch.get_num_threads()} threads "
                 f"of {os.cpu_count()} CPUs", needed_for="default preset")


def check_cpu() -> Check:
    from .hardware import probe

    caps = probe()
    status: Status = "ok" if caps.native_bf16 else "info"
    detail = caps.summary().removeprefix("cpu: ")
    note = "" if caps.native_bf16 else "bf16 would be emulated here: agent.precision auto picks fp32"
    return Check("cpu", status, detail + (f" ({note})" if note else ""))


def check_cuda() -> Check:
    import torch

    if not torch.cuda.is_available():
        return Check("cuda", "info", "no CUDA device: training runs on the CPU (device auto)")
    names = [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
    return Check("cuda", "ok", f"{len(names)} device(s): {', '.join(names)}", needed_for="device cuda")


def check_compiler() -> Check:
    from .agent.compile import compiler_candidates, find_compiler

    found = find_compiler()
    if found is None:
        return Check("c++ compiler", "fail", f"none of {', '.join(compiler_candidates())} found",
                     "install g++ (apt-get install g++; scripts/install.sh does), or train with --set agent.compile=off",
                     "default preset")
    return Check("c++ compiler", "ok", f"{found} (agent.compile: steps builds its kernels with it)",
                 needed_for="default preset")


def check_default_preset() -> Check:
    """Build the default preset's simulator, step it, and build its agent (no training)."""
    import numpy as np
    import torch

    from .config import load_config
    from .errors import CsdreamError
    from .simulators import make
    from .training.build import build_agent

    start = time.perf_counter()
    try:
        cfg = load_config(DEFAULT_PRESET, ["agent.compile=off"])  # the compiler is checked on its own
        env = make(cfg, seed=0, split="train")
        obs, _ = env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape, np.float32))
        build_agent(cfg, obs.shape, env.action_space, torch.device("cpu"))
        env.close()
    except (CsdreamError, ImportError, OSError, RuntimeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return Check(f"preset {DEFAULT_PRESET}", "fail", f"{type(exc).__name__}: {first}",
                     "reinstall with bash scripts/install.sh", "default preset")
    return Check(f"preset {DEFAULT_PRESET}", "ok",
                 f"simulator stepped and agent built in {time.perf_counter() - start:.1f} s", needed_for="default preset")


#: run in a fresh interpreter per back-end: MUJOCO_GL is read once, when dm_control is imported
_RENDER_PROBE = """
import json, time
t0 = time.perf_counter()
from dm_control import suite
env = suite.load("cartpole", "swingup", task_kwargs={"random": 0})
env.reset()
t1 = time.perf_counter()
frame = env.physics.render(64, 64, camera_id=0)  # the first frame creates the GL context
t2 = time.perf_counter()
frame = env.physics.render(64, 64, camera_id=0)
t3 = time.perf_counter()
print(json.dumps({"import_and_load_s": t1 - t0, "first_render_s": t2 - t1, "render_s": t3 - t2,
                  "shape": list(frame.shape), "mean": float(frame.mean())}))
"""


def render_probe(backend: str, timeout: float = RENDER_TIMEOUT_S) -> tuple[dict | None, str]:
    """Render one 64x64 DMC frame with ``MUJOCO_GL=backend`` in a child process: ``(result, error)``."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        done = subprocess.run([sys.executable, "-c", _RENDER_PROBE], env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"no frame after {timeout:.0f} s"
    if done.returncode != 0:
        lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
        return None, lines[-1] if lines else f"exit code {done.returncode}"
    try:
        return json.loads(done.stdout.strip().splitlines()[-1]), ""
    except (ValueError, IndexError):
        return None, f"unreadable output: {done.stdout.strip()[:200]!r}"


def check_rendering(backend: str, probe: Callable[[str], tuple[dict | None, str]] = render_probe) -> Check:
    from .simulators.gl import RENDER_PACKAGES

    name = f"render {backend}"
    if importlib.util.find_spec("dm_control") is None:
        return Check(name, "warn", "dm_control is not installed", "pip install dm-control", "dmc")
    result, error = probe(backend)
    if result is None:
        return Check(name, "fail", error, f"{RENDER_PACKAGES[backend]}; or use the other back-end "
                     f"(--set simulator.mujoco_gl=...)", "dmc")
    blank = result["mean"] == 0.0
    detail = (f"a 64x64 DMC frame in {1000 * result['render_s']:.1f} ms (the first, with the GL context, "
              f"{1000 * result['first_render_s']:.0f} ms; dm_control import and task load "
              f"{result['import_and_load_s']:.1f} s)")
    if blank:
        return Check(name, "warn", detail + ", but the frame is all black", RENDER_PACKAGES[backend], "dmc")
    return Check(name, "ok", detail, needed_for="dmc")


def check_plugins() -> Iterator[Check]:
    from . import registry

    infos = registry.list_plugins()
    broken = [i for i in infos if i.broken]
    outside = sorted({f"{i.distribution} {i.version}" for i in infos if i.distribution != "csdream"})
    detail = f"{len(infos) - len(broken)} loaded" + (f" (from {', '.join(outside)})" if outside else "")
    yield Check("plugins", "ok" if not broken else "warn", detail)
    for info in broken:
        yield Check(f"plugin {info.name}", "warn", f"{info.kind} from {info.distribution} {info.version} is broken: "
                    f"{info.error}", f"reinstall or uninstall {info.distribution}")


def check_extras() -> Iterator[Check]:
    for module, distribution, purpose, install in EXTRAS:
        version = _version(distribution)
        if version is None and importlib.util.find_spec(module) is not None:
            version = "installed"
        if version is None:
            yield Check(f"extra {distribution}", "info", f"not installed (needed for {purpose})", install)
        else:
            yield Check(f"extra {distribution}", "ok", f"{version} ({purpose})")


def run_checks(render: bool = True) -> list[Check]:
    """Every check, in report order; ``render=False`` skips the (slow) rendering probes."""
    checks = [check_python(), check_torch(), check_cpu(), check_cuda(), check_compiler(), check_default_preset()]
    if render:
        checks += [check_rendering(backend) for backend in RENDER_BACKENDS]
    checks += [*check_plugins(), *check_extras()]
    return checks


def default_preset_runs(checks: list[Check]) -> bool:
    """No check the default preset needs failed."""
    return not any(c.status == "fail" and c.needed_for == "default preset" for c in checks)


def as_json(checks: list[Check]) -> str:
    return json.dumps({"default_preset": DEFAULT_PRESET, "default_preset_runs": default_preset_runs(checks),
                       "checks": [asdict(c) for c in checks]}, indent=2)
