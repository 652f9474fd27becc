"""Where presets live: ``presets/`` in a checkout, ``csdream_cli/presets`` inside an installed wheel."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ..errors import ConfigError, unknown_name


def presets_dir() -> Path:
    """The folder of shipped presets (inside the package for a wheel, the repo's for editable)."""
    packaged = Path(str(resources.files("csdream_cli"))) / "presets"
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parents[3] / "presets"


def preset_names() -> list[str]:
    """Names of the shipped presets, sorted."""
    folder = presets_dir()
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


def find_preset(name_or_path: str, relative_to: Path | None = None) -> Path:
    """Resolve a preset name (``walker_run_gb``) or a YAML path to an existing file."""
    text = str(name_or_path)
    candidates: list[Path] = []
    looks_like_path = text.endswith((".yaml", ".yml")) or "/" in text or "\\" in text
    if looks_like_path:
        path = Path(text).expanduser()
        candidates.append(path)
        if relative_to is not None and not path.is_absolute():
            candidates.append(relative_to / path)
    else:
        if relative_to is not None:
            candidates.append(relative_to / f"{text}.yaml")
        candidates.append(presets_dir() / f"{text}.yaml")
    for path in candidates:
        if path.is_file():
            return path
    for path in candidates:
        if path.is_dir():
            raise ConfigError(f"config file '{path}' is a folder, not a YAML file; give the path of a preset file")
    if looks_like_path:
        raise ConfigError(f"config file '{text}' does not exist")
    raise ConfigError(unknown_name("preset", text, preset_names()) + " (or give a path to a YAML file)")
