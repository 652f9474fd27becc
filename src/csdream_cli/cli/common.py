"""What every command shares: the error boundary, consoles, the ``--preset``/``--set`` options, and
the way ``eval``, ``probe`` and ``visualize`` open the run they analyse (:func:`open_analysed_run`)."""

from __future__ import annotations

import functools
import os
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from ..errors import CsdreamError, from_os_error

if TYPE_CHECKING:  # (imported where used: every command imports this module, most never need them)
    import gymnasium as gym
    import torch

    from ..config import ResolvedConfig
    from ..rundir import RunDir
    from ..training.build import LoadedRun

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

PRESET_HELP = "preset name (see 'csdream presets list') or path to a YAML file"
SET_HELP = "override a config value, e.g. --set world_model.lambda_mi=0.2 (repeatable; values are YAML)"


def debug_enabled() -> bool:
    return os.environ.get("CSDREAM_DEBUG", "") not in ("", "0")


def _one_line_warning(message: Warning | str, category: type[Warning], *_args: Any, **_kwargs: Any) -> None:
    """Show a warning as ``warning: <message>`` on stderr (no source line), as errors are shown."""
    text = " ".join(str(message).split())
    err_console.print(f"[yellow]warning:[/] {text}", highlight=False, soft_wrap=True)


def failure_exit_code(exc: BaseException) -> int | None:
    """The CLI's one error boundary: print the one ``error:`` line of an expected failure and
    return its exit code, or ``None`` for an unexpected one (a bug: its traceback is shown).

    Expected are: a :class:`CsdreamError` (its own exit code); an operating-system failure (a file
    where a folder is expected, a read-only place, no permission, a full disk) and bytes that are not
    UTF-8, worded with the path and a fix by :func:`~csdream_cli.errors.from_os_error` (exit 2 for
    bad input, 4 for a place that cannot be written); a bad option (a value out of range, an
    unknown option; exit 2); and Ctrl-C (exit 130).
    """
    if isinstance(exc, CsdreamError):
        error: CsdreamError = exc
    elif isinstance(exc, (OSError, UnicodeDecodeError)) and not isinstance(exc, BrokenPipeError):
        error = from_os_error(exc)
    elif isinstance(exc, typer.TyperException):  # Typer's usage errors (its ClickException)
        return usage_error(exc)
    elif isinstance(exc, KeyboardInterrupt):
        err_console.print("interrupted")
        return 130
    else:
        return None
    fail_line(str(error))
    return getattr(error, "exit_code", 2)


def usage_error(exc: typer.TyperException) -> int:
    """A bad option or argument (out of range, not a number, unknown, missing) as one ``error:``
    line naming the option and the value given, with a pointer to the command's ``--help``."""
    message = exc.format_message()
    code = int(getattr(exc, "exit_code", 2) or 2)
    if not message.strip():  # no_args_is_help: the help was already printed
        return code
    param = getattr(exc, "param", None)
    cause = exc.__cause__
    opts = getattr(param, "opts", None) or []
    import pydantic

    if opts and isinstance(cause, pydantic.ValidationError):
        from ..config.errors import format_validation_error

        message = format_validation_error(cause, None, opts[0], typed=True)
    message = message[:1].lower() + message[1:]
    ctx = getattr(exc, "ctx", None)
    command = getattr(ctx, "command_path", None)
    fail_line(f"{message.rstrip('.')}" + (f" (see '{command} --help')" if command else ""))
    return code


def fail_line(message: str) -> None:
    """Print ``error: <message>`` on stderr, as one line."""
    err_console.print(f"[bold red]error:[/] {escape(' '.join(message.split()))}", highlight=False, soft_wrap=True)


def handle_errors(func: F) -> F:
    """Run a command inside the error boundary (:func:`failure_exit_code`): an expected failure is
    one line and a non-zero exit, unless --debug. Warnings (e.g. a corrupt video that is skipped)
    are shown as one ``warning:`` line each."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if not debug_enabled():
            # FFmpeg (inside OpenCV) logs its own lines, e.g. "moov atom not found", on stderr for a
            # corrupt video; csdream already reports that file in one warning line of its own.
            os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
        try:
            with warnings.catch_warnings():
                if not debug_enabled():
                    warnings.showwarning = _one_line_warning
                return func(*args, **kwargs)
        except (typer.Exit, typer.Abort):
            raise
        except (Exception, KeyboardInterrupt) as exc:
            code = None if debug_enabled() else failure_exit_code(exc)
            if code is None:
                raise
            raise typer.Exit(code) from None

    wrapper.error_boundary = True  # type: ignore[attr-defined]  # tests check every command has it
    return wrapper  # type: ignore[return-value]


def preset_option(default: str | None = None) -> Any:
    if default is None:
        return typer.Option(..., "--preset", "-p", help=PRESET_HELP)
    return typer.Option(default, "--preset", "-p", help=PRESET_HELP)


def set_option() -> Any:
    return typer.Option([], "--set", "-s", help=SET_HELP, metavar="KEY=VALUE")


def stdout_is_terminal() -> bool:
    return sys.stdout.isatty()


@dataclass(frozen=True)
class AnalysedRun:
    """A trained run that a command analyses (``eval``, ``probe``, ``visualize``): its folder and
    the device the command computes on. :func:`open_analysed_run` makes one."""

    run: RunDir
    #: ``--device`` as given (a known name: :func:`check_device_name`)
    device_name: str

    @functools.cached_property
    def device(self) -> torch.device:
        """``--device`` resolved, when first asked (by :meth:`load_checkpoint` at the latest): this
        imports torch, so the command's own checks before it are one line without torch; a GPU
        that is not there is one line too."""
        from ..training.device import resolve_device

        return resolve_device(self.device_name)

    def load(self, output: str, checkpoint: str | int) -> tuple[Path, LoadedRun]:
        """Check that the run's folder ``output`` can be written (a file in its place, a read-only
        run: one line before any work), then load ``checkpoint`` (:meth:`load_checkpoint`); the
        folder and the loaded run."""
        out = self.run.output(output)
        return out, self.load_checkpoint(checkpoint)

    def load_checkpoint(self, checkpoint: str | int) -> LoadedRun:
        """The run's config and checkpoint ``checkpoint`` (``latest`` or an env step) in a fresh
        agent on the device (resolved first: :attr:`device`)."""
        from ..training.build import load_run

        return load_run(self.run.path, checkpoint, self.device)


def check_device_name(name: str) -> str:
    """``name`` if it names a device (``auto``, ``cpu``, ``cuda``, ``cuda:N``, ``mps``), checked
    without torch; whether that device is there is :func:`~csdream_cli.training.device.resolve_device`'s."""
    if name in ("auto", "cpu", "mps") or name.startswith("cuda"):
        return name
    raise CsdreamError(f"unknown device '{name}'; use auto, cpu, cuda, cuda:N or mps")


def open_analysed_run(run_dir: Path, device: str) -> AnalysedRun:
    """Check the ``--device`` name and open ``run_dir``: each a one-line error if it cannot be used.
    The command checks its own options next, then calls :meth:`AnalysedRun.load`, which resolves
    the device (torch is imported from there on)."""
    from ..rundir import RunDir

    name = check_device_name(device)
    return AnalysedRun(RunDir.open(run_dir), name)


def command_simulator(cfg: ResolvedConfig, command: str, seed: int, split: str = "eval") -> gym.Env:
    """The simulator ``csdream <command>`` rolls out in for seed ``seed`` (its offset from the
    run's seed: :func:`csdream_cli.seeding.command_simulator_seed`)."""
    from ..seeding import command_simulator_seed
    from ..simulators import make as make_simulator

    return make_simulator(cfg, seed=command_simulator_seed(seed, command), split=split)
