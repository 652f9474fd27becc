"""Launchers: run a list of training commands, each as its own process, and report on them.

A launcher takes :class:`Job` s (a name, a command line, a log file) and runs them to completion,
calling ``on_update`` with every job's :class:`JobStatus` as things change (and at every poll),
so the caller can draw progress. It returns the final statuses; a failed job never stops the
others. Three ship with csdream: ``local`` (a process pool on this machine), ``ray`` (Ray tasks)
and ``slurm`` (a submitit job array); the last two need the ``ray`` / ``slurm`` extras. They are
registered, like any site's own launcher, in the ``csdream.launchers`` entry-point group, each
naming a factory called as ``factory(max_parallel=J)`` -- and with ``options=`` a
:class:`LauncherOptions` when the factory accepts an ``options`` argument -- that returns an
object with the :class:`Launcher` interface (and optionally ``close()``)::

    [project.entry-points."csdream.launchers"]
    pbs = "csdream_pbs:PBSLauncher"

Retries are not a launcher's business: :func:`run_with_retries` re-runs the failed jobs of any
launcher, up to ``max_retries`` more times.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata as md
import inspect
from collections.abc import Callable, Sequence
from typing import Any

from ..errors import CsdreamError, PluginError, unknown_name
from .base import (
    THREAD_VARIABLES,
    Job,
    JobState,
    JobStatus,
    Launcher,
    LauncherError,
    LauncherOptions,
    MissingExtraError,
    UpdateCallback,
    exclusive_lock,
    lock_path,
    parse_resources,
    require_extra,
)
from .local import LocalLauncher

__all__ = [
    "BUILTIN", "LAUNCHER_GROUP", "THREAD_VARIABLES", "Job", "JobState", "JobStatus", "Launcher", "LauncherError",
    "LauncherOptions", "LocalLauncher", "MissingExtraError", "UpdateCallback", "close_launcher", "exclusive_lock",
    "get_launcher", "launcher_entry_points", "launcher_names", "lock_path", "parse_resources", "require_extra",
    "run_with_retries",
]

LAUNCHER_GROUP = "csdream.launchers"
#: The launchers csdream ships (also registered as entry points; used if the metadata is stale).
BUILTIN: dict[str, str] = {
    "local": "csdream_cli.launchers.local:LocalLauncher",
    "ray": "csdream_cli.launchers.ray:RayLauncher",
    "slurm": "csdream_cli.launchers.slurm:SlurmLauncher",
}


def launcher_entry_points() -> dict[str, md.EntryPoint]:
    """Launchers that installed packages register in the ``csdream.launchers`` group, and the built-ins."""
    found: dict[str, md.EntryPoint] = {}
    for ep in md.entry_points(group=LAUNCHER_GROUP):
        found.setdefault(ep.name, ep)
    for name, value in BUILTIN.items():
        if name not in found or found[name].value != value:
            found[name] = md.EntryPoint(name=name, value=value, group=LAUNCHER_GROUP)
    return found


def launcher_names() -> list[str]:
    """Every launcher's name, sorted."""
    return sorted(launcher_entry_points())


def _accepts_options(factory: Callable[..., Any]) -> bool:
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return False
    return "options" in parameters or any(p.kind is p.VAR_KEYWORD for p in parameters.values())


def get_launcher(name: str, max_parallel: int, options: LauncherOptions | None = None) -> Launcher:
    """The launcher ``name`` running ``max_parallel`` jobs at a time; unknown names get a
    did-you-mean, a missing extra one line naming it (``pip install 'csdream[ray]'``)."""
    eps = launcher_entry_points()
    if name not in eps:
        raise PluginError(unknown_name("launcher", name, eps))
    given = options is not None and dataclasses.replace(options, state_dir=None) != LauncherOptions()
    try:
        factory = eps[name].load()
        if _accepts_options(factory):
            launcher = factory(max_parallel=max_parallel, options=options or LauncherOptions())
        elif given:
            raise PluginError(f"launcher '{name}' ({eps[name].value}) takes no options (--address, --resources...)")
        else:
            launcher = factory(max_parallel=max_parallel)
    except CsdreamError:  # missing extras and bad options: already one line
        raise
    except Exception as exc:  # a broken plugin is one line, not a traceback
        raise PluginError(f"launcher '{name}' ({eps[name].value}) failed to load: {type(exc).__name__}: {exc}") from exc
    if not callable(getattr(launcher, "run", None)):
        raise PluginError(f"launcher '{name}' ({eps[name].value}) has no run(jobs, on_update) method")
    return launcher


def close_launcher(launcher: Launcher) -> None:
    """Call the launcher's ``close()`` if it has one (Ray disconnects, a sweep-local Ray stops)."""
    close = getattr(launcher, "close", None)
    if callable(close):
        close()


Check = Callable[[JobStatus], "str | None"]
RetryCallback = Callable[[Sequence[JobStatus], int], None]


def run_with_retries(launcher: Launcher, jobs: Sequence[Job], *, max_retries: int = 0,
                     on_update: UpdateCallback | None = None, check: Check | None = None,
                     on_retry: RetryCallback | None = None) -> list[JobStatus]:
    """Run ``jobs`` with ``launcher``, then re-run the ones that failed, up to ``max_retries`` more
    times (each retry is one more ``launcher.run`` of the failed jobs: on Slurm, one more array).

    ``check`` may turn a job that exited 0 into a failure (it returns why, e.g. "did not finish").
    ``on_update`` sees the latest status of every job, in the order of ``jobs``; ``on_retry(failed,
    attempt)`` is told before each retry. A KeyboardInterrupt stops everything and propagates.
    Returns the final status of every job.
    """
    if max_retries < 0:
        raise ValueError("max_retries must be >= 0")
    latest: dict[str, JobStatus] = {job.name: JobStatus(job) for job in jobs}
    order = [job.name for job in jobs]
    pending = list(jobs)
    for attempt in range(1, max_retries + 2):

        def update(statuses: Sequence[JobStatus], attempt: int = attempt) -> None:
            for status in statuses:
                status.attempt = attempt
                latest[status.job.name] = status
            if on_update is not None:
                on_update([latest[name] for name in order])

        update(launcher.run(pending, on_update=update))
        if check is not None:
            for status in (latest[job.name] for job in pending):
                why = check(status) if status.state is JobState.DONE else None
                if why:
                    status.state, status.error = JobState.FAILED, why
        failed = [latest[job.name] for job in pending if latest[job.name].state is JobState.FAILED]
        if not failed or attempt > max_retries:
            break
        if on_retry is not None:
            on_retry(failed, attempt + 1)
        pending = [status.job for status in failed]
    return [latest[name] for name in order]
