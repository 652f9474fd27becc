"""The ``tssm`` plugin: the TSSM config and its ``PLUGIN`` (the model: :mod:`csdream_cli.world_models.tssm`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ...registry import Variant, WorldModelPlugin
from ..lazy_factory import LazyWorldModelFactory
from .transformer_fields import TransformerFields, width_problem


class TSSMConfig(TransformerFields):
    """TSSM world model (defaults: DreamerV3 size S widths, TransDreamer's Atari transformer)."""

    variant: Literal["transdreamer"] = Field("transdreamer", description="model variant (TransDreamer baseline)")
    stoch: int = Field(32, ge=1, description="number of categorical latents (TransDreamer: 32)")
    classes: int = Field(32, ge=2, description="classes per categorical latent (TransDreamer: 32)")
    deter: int = Field(512, ge=2, description="width of h_t, the transformer's units (TransDreamer: 600)")
    hidden: int = Field(512, ge=1, description="units of the prior and posterior heads (TransDreamer: 600)")
    beta_dyn: float = Field(0.5, ge=0.0, description="weight of the dynamics KL (trains the prior)")
    beta_rep: float = Field(0.1, ge=0.0, description="weight of the representation KL (trains the posterior)")

    @model_validator(mode="after")
    def _heads_fit(self) -> TSSMConfig:
        problem = width_problem("deter", self.deter, self.heads)
        if problem:
            raise ValueError(problem)
        return self


PLUGIN = WorldModelPlugin(
    name="tssm",
    config=TSSMConfig,
    factory=LazyWorldModelFactory("csdream_cli.world_models.tssm:factory"),
    description="TransDreamer's Transformer State-Space Model (myopic posterior, causal transformer dynamics)",
    variants=(Variant("transdreamer", "TransDreamer", {"variant": "transdreamer"}),),
    size_keys={"stoch": "stoch", "classes": "classes", "deter": "deter", "hidden": "hidden",
               "beta_dyn": "beta_dyn", "beta_rep": "beta_rep"},
)
