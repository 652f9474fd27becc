"""Launchers: run a list of training commands, each as its own process, and report on them.

A launcher takes :class:`Job` s (a name, a command line, a log file) and runs them to completion,
calling ``on_update`` with every job's :class:`JobStatus` as things change (and at every poll),
so the caller can draw progress. It returns the final statuses; a failed job never stops the
others. Only :class:`LocalLauncher` (a process pool on this machine) ships here; other launchers
(Ray, Slurm) plug in through the ``csdream.launchers`` entry-point group, each naming a factory
called as ``factory(max_parallel=J)`` that returns an object with this module's
:class:`Launcher` interface::

    [project.entry-points."csdream.launchers"]
    slurm = "csdream_slurm:SlurmLauncher"
"""

from __future__ import annotations

import contextlib
import enum
import importlib.metadata as md
import os
import shlex
import signal
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import IO, Any, Protocol

from ..errors import PluginError, RunDirError, unknown_name

LAUNCHER_GROUP = "csdream.launchers"
#: Thread-count variables set for each job when several share the CPU (unless already set).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class Job:
    """One command to run. Its stdout and stderr are appended to ``log_path``."""

    name: str
    command: Sequence[str]
    log_path: Path
    env: dict[str, str] = field(default_factory=dict)


class JobState(str, enum.Enum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    STOPPED = "stopped"


@dataclass
class JobStatus:
    """The state of one job: ``returncode`` is set once it ended; ``error`` if it could not start."""

    job: Job
    state: JobState = JobState.QUEUED
    returncode: int | None = None
    started: float | None = None
    ended: float | None = None
    error: str | None = None

    @property
    def seconds(self) -> float | None:
        if self.started is None:
            return None
        return (self.ended or time.time()) - self.started


UpdateCallback = Callable[[Sequence[JobStatus]], None]


class Launcher(Protocol):
    """Runs jobs to completion; see the module docstring."""

    name: str

    def run(self, jobs: Sequence[Job], on_update: UpdateCallback | None = None) -> list[JobStatus]: ...


class LocalLauncher:
    """A pool of at most ``max_parallel`` subprocesses on this machine.

    Each job gets its own session, so a Ctrl-C reaches only this launcher, which sends one SIGTERM
    to every running job (``csdream train`` then checkpoints and exits "stopped"; SIGTERM, unlike
    SIGINT, is never inherited as ignored); jobs still alive after ``stop_grace_s`` are killed.
    With several jobs in parallel and no thread variables set, each job gets
    ``cpu_count // max_parallel`` BLAS/OpenMP threads.
    """

    name = "local"

    def __init__(self, max_parallel: int = 1, *, poll_interval: float = 0.5, stop_grace_s: float = 60.0) -> None:
        if max_parallel < 1:
            raise ValueError("max_parallel must be >= 1")
        self.max_parallel = int(max_parallel)
        self.poll_interval = float(poll_interval)
        self.stop_grace_s = float(stop_grace_s)

    def job_environment(self, job: Job) -> dict[str, str]:
        """The environment a job runs with: ours, unbuffered Python, a fair thread share, ``job.env``."""
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        if self.max_parallel > 1:
            share = str(max(1, (os.cpu_count() or 1) // self.max_parallel))
            for name in THREAD_VARIABLES:
                env.setdefault(name, share)
        env.update(job.env)
        return env

    def _start(self, status: JobStatus) -> tuple[subprocess.Popen[bytes], IO[bytes]] | None:
        job = status.job
        job.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = job.log_path.open("ab")
        stamp = datetime.now().isoformat(timespec="seconds")
        log.write(f"=== {stamp} csdream ablate: {shlex.join(list(job.command))}\n".encode())
        log.flush()
        status.started = time.time()
        try:
            proc = subprocess.Popen(list(job.command), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=self.job_environment(job), start_new_session=True)
        except OSError as exc:
            status.state, status.ended, status.error = JobState.FAILED, time.time(), f"cannot start: {exc}"
            log.write(f"=== {status.error}\n".encode())
            log.close()
            return None
        status.state = JobState.RUNNING
        return proc, log

    def _stop(self, running: dict[int, tuple[JobStatus, subprocess.Popen[bytes], IO[bytes]]]) -> None:
        interrupted = set()
        for key, (_, proc, _) in running.items():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                interrupted.add(key)
        deadline = time.time() + self.stop_grace_s
        for key, (status, proc, log) in running.items():
            try:
                proc.wait(timeout=max(0.0, deadline - time.time()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            status.returncode, status.ended = proc.returncode, time.time()
            if key in interrupted:
                status.state = JobState.STOPPED
            else:
                status.state = JobState.DONE if proc.returncode == 0 else JobState.FAILED
            log.close()

    def run(self, jobs: Sequence[Job], on_update: UpdateCallback | None = None) -> list[JobStatus]:
        """Run every job, ``max_parallel`` at a time; Ctrl-C (or SIGTERM) stops them and re-raises."""
        statuses = [JobStatus(job) for job in jobs]
        queue = deque(statuses)
        running: dict[int, tuple[JobStatus, subprocess.Popen[bytes], IO[bytes]]] = {}
        restore = _interrupt_on_sigterm()
        try:
            while queue or running:
                while queue and len(running) < self.max_parallel:
                    status = queue.popleft()
                    started = self._start(status)
                    if started is not None:
                        running[id(status)] = (status, *started)
                for key, (status, proc, log) in list(running.items()):
                    code = proc.poll()
                    if code is None:
                        continue
                    status.returncode, status.ended = code, time.time()
                    status.state = JobState.DONE if code == 0 else JobState.FAILED
                    log.close()
                    del running[key]
                if on_update is not None:
                    on_update(statuses)
                if running:
                    time.sleep(self.poll_interval)
        except KeyboardInterrupt:
            self._stop(running)
            if on_update is not None:
                on_update(statuses)
            raise
        finally:
            restore()
        return statuses


def _interrupt_on_sigterm() -> Callable[[], None]:
    """Turn SIGTERM into KeyboardInterrupt while jobs run (so they are stopped, not orphaned)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    return lambda: signal.signal(signal.SIGTERM, previous)


# --------------------------------------------------------------------------- choosing a launcher


def launcher_entry_points() -> dict[str, md.EntryPoint]:
    """Launchers that installed packages register in the ``csdream.launchers`` group."""
    found: dict[str, md.EntryPoint] = {}
    for ep in md.entry_points(group=LAUNCHER_GROUP):
        found.setdefault(ep.name, ep)
    return found


def launcher_names() -> list[str]:
    """``local`` plus every registered launcher, sorted."""
    return sorted({"local", *launcher_entry_points()})


def get_launcher(name: str, max_parallel: int) -> Launcher:
    """The launcher ``name`` running ``max_parallel`` jobs at a time; unknown names get a did-you-mean."""
    if name == "local":
        return LocalLauncher(max_parallel)
    eps = launcher_entry_points()
    if name not in eps:
        raise PluginError(unknown_name("launcher", name, launcher_names()))
    try:
        factory = eps[name].load()
        launcher = factory(max_parallel=max_parallel)
    except Exception as exc:  # a broken plugin is one line, not a traceback
        raise PluginError(f"launcher '{name}' ({eps[name].value}) failed to load: {type(exc).__name__}: {exc}") from exc
    if not callable(getattr(launcher, "run", None)):
        raise PluginError(f"launcher '{name}' ({eps[name].value}) has no run(jobs, on_update) method")
    return launcher


# --------------------------------------------------------------------------- one launcher per folder


@contextlib.contextmanager
def exclusive_lock(path: Path, what: str) -> Iterator[None]:
    """Hold an advisory lock on ``path`` (holding our pid) so two launchers never run ``what`` at
    once; a second one fails with one line naming the holder. Without ``fcntl`` (Windows) it is a no-op."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.seek(0)
            holder = handle.read().strip() or "?"
            raise RunDirError(f"another launcher (pid {holder}) is already running {what}") from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
