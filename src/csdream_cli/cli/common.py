"""What every command shares: error handling, consoles, and the ``--preset``/``--set`` options."""

from __future__ import annotations

import functools
import os
import sys
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from ..errors import CsdreamError

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

PRESET_HELP = "preset name (see 'csdream presets list') or path to a YAML file"
SET_HELP = "override a config value, e.g. --set world_model.lambda_mi=0.2 (repeatable; values are YAML)"


def debug_enabled() -> bool:
    return os.environ.get("CSDREAM_DEBUG", "") not in ("", "0")


def fail(message: str, code: int = 2) -> None:
    """Print one line on stderr and exit ``code`` (no traceback)."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _one_line_warning(message: Warning | str, category: type[Warning], *_args: Any, **_kwargs: Any) -> None:
    """Show a warning as ``warning: <message>`` on stderr (no source line), as errors are shown."""
    text = " ".join(str(message).split())
    err_console.print(f"[yellow]warning:[/] {text}", highlight=False, soft_wrap=True)


def handle_errors(func: F) -> F:
    """Turn :class:`CsdreamError` (and Ctrl-C) into one line and a non-zero exit, unless --debug.

    Warnings (e.g. a corrupt video that is skipped) are shown as one ``warning:`` line each.
    """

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
        except CsdreamError as exc:
            if debug_enabled():
                raise
            fail(str(exc), getattr(exc, "exit_code", 2))
        except KeyboardInterrupt:
            err_console.print("interrupted")
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def preset_option(default: str | None = None) -> Any:
    if default is None:
        return typer.Option(..., "--preset", "-p", help=PRESET_HELP)
    return typer.Option(default, "--preset", "-p", help=PRESET_HELP)


def set_option() -> Any:
    return typer.Option([], "--set", "-s", help=SET_HELP, metavar="KEY=VALUE")


def stdout_is_terminal() -> bool:
    return sys.stdout.isatty()
