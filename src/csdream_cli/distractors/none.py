"""``none``: the clean benchmark: the rendered background is kept as the suite draws it."""

from __future__ import annotations

from ..config.base import PluginConfig
from ..registry import Plugin


class NoneConfig(PluginConfig):
    """No settings: nothing replaces the background."""


def build(params: NoneConfig, *, size: tuple[int, int], split: str) -> None:
    """No background source: simulators render their own background."""
    return None


PLUGIN = Plugin(
    name="none",
    config=NoneConfig,
    factory=build,
    description="no distractor: the clean benchmark",
    extra={"synthetic": False},
)
