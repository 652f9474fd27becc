"""``PluginConfig``, the base of every config schema, where plugins import it from (it lives in
:mod:`csdream_cli.plugin_config`, which imports nothing of csdream's, so that the registry needs
no part of this package)."""

from ..plugin_config import PluginConfig

__all__ = ["PluginConfig"]
