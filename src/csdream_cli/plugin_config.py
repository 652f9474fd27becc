"""The base class of every typed config section, built-in or from a plugin (a leaf module: the
registry and the config loader both import it, and it imports neither)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class PluginConfig(BaseModel):
    """Base of every config schema: unknown keys are rejected and types are checked strictly.

    Plugin authors subclass this and give every field a default and a ``description``::

        class MySimConfig(PluginConfig):
            task: str = Field("reach", description="task name")
            image_size: int = Field(64, ge=16, description="square frame side in pixels")

    Strict mode means ``"3"`` is not accepted for an ``int`` (values given with ``--set`` are
    parsed as YAML, so ``--set a=3`` is already an int); an int is accepted for a ``float``.
    """

    model_config = ConfigDict(extra="forbid", strict=True, validate_default=True, frozen=False)

    def unused_settings(self) -> dict[str, str]:
        """The keys of this section whose values have no effect under its other settings, each with
        the reason; ``csdream`` warns when ``--set`` gives one of them. None by default."""
        return {}
