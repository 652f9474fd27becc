"""Launchers, as ``csdream ablate`` and older code import them: see :mod:`csdream_cli.launchers`.

This module re-exports the launcher interface (:class:`Job`, :class:`JobStatus`, :class:`Launcher`,
:func:`get_launcher` ...) so ``from csdream_cli.analysis.launch import ...`` keeps working.
"""

from __future__ import annotations

from ..launchers import (
    BUILTIN,
    LAUNCHER_GROUP,
    THREAD_VARIABLES,
    Job,
    JobState,
    JobStatus,
    Launcher,
    LauncherError,
    LauncherOptions,
    LocalLauncher,
    MissingExtraError,
    UpdateCallback,
    close_launcher,
    exclusive_lock,
    get_launcher,
    launcher_entry_points,
    launcher_names,
    lock_path,
    parse_resources,
    require_extra,
    run_with_retries,
)

__all__ = [
    "BUILTIN", "LAUNCHER_GROUP", "THREAD_VARIABLES", "Job", "JobState", "JobStatus", "Launcher", "LauncherError",
    "LauncherOptions", "LocalLauncher", "MissingExtraError", "UpdateCallback", "close_launcher", "exclusive_lock",
    "get_launcher", "launcher_entry_points", "launcher_names", "lock_path", "parse_resources", "require_extra",
    "run_with_retries",
]
