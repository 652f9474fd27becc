"""``LazyWorldModelFactory``: a world-model plugin's factory that imports the model (and torch) only
when a model is built.

A world-model plugin declares its config and its ``PLUGIN`` in a module that imports no torch
(as the built-ins do in :mod:`csdream_cli.world_models.plugins`), with::

    factory = LazyWorldModelFactory("my_wm.model:factory")

so that ``csdream`` validates a config, lists the plugins and reports a bad ``--set`` value without
importing torch; the model module is imported on the first call.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from ..errors import PluginError


@dataclass(frozen=True)
class LazyWorldModelFactory:
    """``factory(params, *, obs_shape, action_space)`` of a world-model plugin that imports
    ``target`` (``"module:attribute"``, the real factory, e.g. ``WorldModel.factory`` of the model
    class) when called and calls it; a module that fails to import is a one-line
    :class:`~csdream_cli.errors.PluginError`."""

    target: str

    def load(self) -> Any:
        """The real factory (importing its module)."""
        module, _, name = self.target.partition(":")
        try:
            return getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as exc:
            raise PluginError(
                f"world model factory {self.target} failed to import: {type(exc).__name__}: {exc}"
            ) from exc

    def __call__(self, params: Any, *, obs_shape: tuple[int, int, int], action_space: Any) -> Any:
        return self.load()(params, obs_shape=obs_shape, action_space=action_space)
