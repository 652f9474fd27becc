"""``csdream presets list`` and ``csdream presets show NAME``."""

from __future__ import annotations

import typer
import yaml
from rich.syntax import Syntax
from rich.table import Table

from ..config import load_config, preset_names, presets_dir, resolve_dict
from ..config.loader import read_yaml
from ..errors import ConfigError
from .common import console, err_console, handle_errors, set_option

presets_app = typer.Typer(help="Shipped presets (paper settings).", no_args_is_help=True)


@presets_app.command("list")
@handle_errors
def list_presets() -> None:
    """List the shipped presets with their descriptions."""
    table = Table(title=f"presets ({presets_dir()})")
    table.add_column("name")
    table.add_column("extends")
    table.add_column("description", overflow="fold")
    for name in preset_names():
        data = read_yaml(presets_dir() / f"{name}.yaml")
        merged = resolve_dict(name)
        table.add_row(name, str(data.get("extends", "")), str(merged.get("description", "")))
    console.print(table)


@presets_app.command("show")
@handle_errors
def show_preset(
    name: str = typer.Argument(..., help="preset name or path to a YAML file"),
    overrides: list[str] = set_option(),
    plain: bool = typer.Option(False, "--plain", help="print plain YAML without colours"),
) -> None:
    """Print the fully resolved config of a preset (extends merged, defaults filled, validated)."""
    try:
        text = load_config(name, overrides).to_yaml()
    except ConfigError as exc:
        # A preset for a plugin that is not installed (carla, atari) still shows its settings.
        if "name: unknown" not in str(exc):
            raise
        err_console.print(f"[yellow]note:[/] not validated: {exc}", highlight=False)
        text = yaml.safe_dump(resolve_dict(name, overrides), sort_keys=False)
    if plain or not console.is_terminal:
        typer.echo(text, nl=False)
    else:
        console.print(Syntax(text, "yaml", theme="ansi_dark", background_color="default"))
