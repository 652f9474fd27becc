"""The ``csdream`` Typer application: one sub-command per module of this package."""

from __future__ import annotations

import os
import sys

import typer

from .. import __version__
from .ablate import ablate
from .bench import bench
from .common import debug_enabled, err_console, failure_exit_code
from .data import data_app
from .doctor import doctor
from .evaluate import evaluate
from .plugins import plugins_app
from .presets import presets_app
from .probe import probe
from .simulate import simulate
from .train import train
from .visualize import visualize

app = typer.Typer(
    name="csdream",
    help="CsDreamer: model-based RL from pixels full of distractors (Collider-structure RSSM on DreamerV3).",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_show_locals=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"csdream {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="print the version and exit"),
    debug: bool = typer.Option(False, "--debug", help="show full tracebacks instead of one-line errors"),
) -> None:
    """csdream: train, evaluate and analyse CsDreamer and its ablations."""
    if debug:
        os.environ["CSDREAM_DEBUG"] = "1"


app.add_typer(plugins_app, name="plugins")
app.add_typer(presets_app, name="presets")
app.add_typer(data_app, name="data")
app.command("simulate")(simulate)
app.command("train")(train)
app.command("eval")(evaluate)
app.command("probe")(probe)
app.command("visualize")(visualize)
app.command("ablate")(ablate)
app.command("bench")(bench)
app.command("doctor")(doctor)


def main() -> None:
    """Console-script entry point, and the outer side of the error boundary: what fails before a
    command runs (a bad option or argument) is one ``error:`` line too (:func:`failure_exit_code`)."""
    try:
        result = app(standalone_mode=False)
    except typer.Abort:
        err_console.print("aborted")
        sys.exit(1)
    except (Exception, KeyboardInterrupt) as exc:
        code = None if debug_enabled() and not isinstance(exc, typer.TyperException) else failure_exit_code(exc)
        if code is None:
            raise
        sys.exit(code)
    sys.exit(result if isinstance(result, int) else 0)


if __name__ == "__main__":
    main()
