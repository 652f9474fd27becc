"""Choosing MuJoCo's OpenGL backend before dm_control is imported, and saying what is missing.

dm_control (and the ``mujoco`` package) read ``MUJOCO_GL`` once, when first imported. So the
backend a config asks for (``simulator.mujoco_gl``) is applied here, before either is imported,
and a backend that cannot start is reported in one line naming the Debian packages it needs.
This module imports neither.
"""

from __future__ import annotations

import logging
import os
import sys
import warnings
from typing import Any, Literal

from ..errors import CsdreamError

GLBackend = Literal["egl", "osmesa", "glfw"]
GL_BACKENDS: tuple[str, ...] = ("egl", "osmesa", "glfw")
logger = logging.getLogger(__name__)

#: What each backend needs on Debian/Ubuntu.
RENDER_PACKAGES: dict[str, str] = {
    "egl": "apt-get install libegl1 libopengl0 libgl1-mesa-dri",
    "osmesa": "apt-get install libosmesa6 libgl1-mesa-dri",
    "glfw": "apt-get install libglfw3 libgl1-mesa-dri, and a display (DISPLAY)",
}


def configure_mujoco_gl(backend: str) -> str:
    """Select ``backend`` for MuJoCo rendering, if it is still possible; returns the one in effect.

    ``MUJOCO_GL`` is set only when it is unset and dm_control is not imported yet. A ``MUJOCO_GL``
    already in the environment is the user's explicit choice and wins (logged, not warned). If
    dm_control was imported without one and picked another backend, that cannot change any more:
    the run goes on with it, with a warning. The backend in effect is recorded in ``run_info``.
    """
    from_env = os.environ.get("MUJOCO_GL") or None
    render_module = sys.modules.get("dm_control._render")
    if render_module is not None:
        active = str(getattr(render_module, "BACKEND", None) or from_env or "auto")
        if active != backend and active != from_env:
            warnings.warn(
                f"dm_control was already imported with the {active} backend; simulator.mujoco_gl={backend} "
                "cannot take effect in this process (set MUJOCO_GL before starting Python)", RuntimeWarning,
                stacklevel=2,
            )
        return active
    if from_env is None:
        os.environ["MUJOCO_GL"] = backend
        return backend
    if from_env != backend:
        logger.info("MUJOCO_GL=%s from the environment overrides simulator.mujoco_gl=%s", from_env, backend)
    return from_env


def rendering_error(backend: str, exc: BaseException) -> CsdreamError:
    """A one-line error for a GL backend that cannot start, naming the packages it needs."""
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    need = RENDER_PACKAGES.get(backend, "a working OpenGL (EGL or OSMesa)")
    other = "osmesa" if backend != "osmesa" else "egl"
    return CsdreamError(
        f"cannot initialise MuJoCo rendering with MUJOCO_GL={backend} ({type(exc).__name__}: {reason}); "
        f"it needs: {need}; or try --set simulator.mujoco_gl={other}"
    )


def import_suite(backend: str | None) -> tuple[Any, str]:
    """``dm_control.suite`` imported under ``backend`` (``None``: as configured), and the backend in effect."""
    active = configure_mujoco_gl(backend) if backend is not None else os.environ.get("MUJOCO_GL", "auto")
    try:
        from dm_control import suite  # after MUJOCO_GL is set
    except (ImportError, RuntimeError, OSError, AttributeError) as exc:
        raise rendering_error(active, exc) from exc
    return suite, active
