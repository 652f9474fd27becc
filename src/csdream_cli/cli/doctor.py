"""``csdream doctor``: check what this machine can run (see :mod:`csdream_cli.doctor`)."""

from __future__ import annotations

import typer
from rich.markup import escape

from .. import doctor as checks_module
from .common import console, handle_errors

_STYLE = {"ok": "green", "info": "cyan", "warn": "yellow", "fail": "red"}


@handle_errors
def doctor(
    render: bool = typer.Option(True, "--render/--no-render", help="try MuJoCo rendering with EGL and OSMesa "
                                "(a fresh process each, up to a few minutes on a slow machine)"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of lines"),
) -> None:
    """Check Python, torch, the CPU, CUDA, the C++ compiler, the default preset, MuJoCo rendering,
    plugins and extras: one line per check with a fix for each failure. Exits 1 when the default
    preset (quickstart) cannot run."""
    checks = checks_module.run_checks(render=render)
    runs = checks_module.default_preset_runs(checks)
    if as_json:
        typer.echo(checks_module.as_json(checks))
    else:
        for check in checks:
            style = _STYLE[check.status]
            line = f"[{style}]{check.status:<4}[/] {escape(check.name)}: {escape(check.detail)}"
            if check.fix and check.status != "ok":
                line += f"\n     [{style}]fix:[/] {escape(check.fix)}"
            console.print(line, highlight=False, soft_wrap=True)
        dmc = [c for c in checks if c.needed_for == "dmc"]
        rendering = [c.name.removeprefix("render ") for c in dmc if c.status == "ok"]
        if dmc:
            console.print(f"DMC presets: {'render with ' + ', '.join(rendering) if rendering else 'cannot render'}"
                          f" (set simulator.mujoco_gl or MUJOCO_GL to choose)", highlight=False)
        verdict = "can run" if runs else "cannot run: fix the failed checks it needs above"
        console.print(f"default preset ({checks_module.DEFAULT_PRESET}): {verdict}", highlight=False)
    if not runs:
        raise typer.Exit(1)
