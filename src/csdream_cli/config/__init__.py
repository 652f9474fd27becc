"""Configuration: typed schemas, presets, ``extends`` and ``--set`` overrides."""

from .base import PluginConfig
from .loader import ResolvedConfig, Section, flatten_dotted, load_config, resolve_dict, validate
from .presets import find_preset, preset_names, presets_dir
from .schema import RunConfig, TrainConfig

__all__ = [
    "PluginConfig",
    "ResolvedConfig",
    "RunConfig",
    "Section",
    "TrainConfig",
    "find_preset",
    "flatten_dotted",
    "load_config",
    "preset_names",
    "presets_dir",
    "resolve_dict",
    "validate",
]
