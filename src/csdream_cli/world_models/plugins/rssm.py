"""The ``rssm`` plugin: the DreamerV3 RSSM config and its ``PLUGIN`` (the model: :mod:`csdream_cli.world_models.rssm`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ...registry import Variant, WorldModelPlugin
from ..config import WorldModelConfig
from ..lazy_factory import LazyWorldModelFactory


class RSSMConfig(WorldModelConfig):
    """DreamerV3 v1 RSSM world model (defaults: size S, ``dmc_vision``)."""

    variant: Literal["dreamer"] = Field("dreamer", description="model variant (DreamerV3 baseline)")
    stoch: int = Field(32, ge=1, description="number of categorical latents")
    classes: int = Field(32, ge=2, description="classes per categorical latent")
    deter: int = Field(512, ge=1, description="GRU recurrent units")
    hidden: int = Field(512, ge=1, description="units of the RSSM's dense layers")
    beta_dyn: float = Field(0.5, ge=0.0, description="weight of the dynamics KL (trains the prior)")
    beta_rep: float = Field(0.1, ge=0.0, description="weight of the representation KL (trains the posterior)")


PLUGIN = WorldModelPlugin(
    name="rssm",
    config=RSSMConfig,
    factory=LazyWorldModelFactory("csdream_cli.world_models.rssm:factory"),
    description="DreamerV3 RSSM world model (v1, size S): the Dreamer baseline",
    variants=(Variant("dreamer", "Dreamer", {"variant": "dreamer"}),),
)
