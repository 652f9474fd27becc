"""The ``cstssm`` plugin: the CsTSSM config and its ``PLUGIN`` (the model: :mod:`csdream_cli.world_models.cstssm`)."""

from __future__ import annotations

from pydantic import Field, model_validator

from ...registry import Variant, WorldModelPlugin
from ..lazy_factory import LazyWorldModelFactory
from .csrssm import PLUGIN as CSRSSM_PLUGIN
from .csrssm import CsRSSMConfig
from .transformer_fields import TransformerFields, width_problem


class CsTSSMConfig(CsRSSMConfig, TransformerFields):
    """CsTSSM world model: csrssm's latent sizes, weights and variants, TSSM's transformer settings."""

    s_deter: int = Field(512, ge=2, description="width of h^s_t, the s-transformer's units")
    c_deter: int = Field(512, ge=2, description="width of h^c_t, the c-transformer's units (Atari 128)")

    @model_validator(mode="after")
    def _heads_fit(self) -> CsTSSMConfig:
        for name, width in (("s_deter", self.s_deter), ("c_deter", self.c_deter)):
            problem = width_problem(name, width, self.heads)
            if problem:
                raise ValueError(problem)
        return self


PLUGIN = WorldModelPlugin(
    name="cstssm",
    config=CsTSSMConfig,
    factory=LazyWorldModelFactory("csdream_cli.world_models.cstssm:factory"),
    description="Collider-structure TSSM (CsTransDreamer, App. E.7): two causal transformers, parallel collider inference",
    # csrssm owns the names csdreamer/no_mi/no_cd; the same ablations (D.3) under TransDreamer names
    variants=(
        Variant("cstransdreamer", "CsTransDreamer", {"variant": "csdreamer"}, lambda_key="lambda_mi"),
        Variant("cstransdreamer_no_mi", "CsTransDreamer w/o MI", {"variant": "no_mi", "lambda_mi": 0.0}),
        Variant("cstransdreamer_no_cd", "CsTransDreamer w/o CD", {"variant": "no_cd", "lambda_mi": 0.0}),
    ),
    size_keys=CSRSSM_PLUGIN.size_keys,  # its config is csrssm's: the same keys for the shared sizes
)
