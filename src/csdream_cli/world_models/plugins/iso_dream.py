"""The ``iso_dream`` plugin: the Iso-Dream config and its ``PLUGIN`` (the model:
:mod:`csdream_cli.world_models.iso_dream`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ...registry import Variant, WorldModelPlugin
from ..config import WorldModelConfig
from ..lazy_factory import LazyWorldModelFactory


class IsoDreamConfig(WorldModelConfig):
    """Iso-Dream world model (defaults: DreamerV3 size S; Iso-Dream's DMC settings for its own terms)."""

    variant: Literal["iso_dream"] = Field("iso_dream", description="model variant (Iso-Dream baseline)")
    stoch: int = Field(32, ge=1, description="categorical latents of the action branch")
    classes: int = Field(32, ge=2, description="classes per latent of the action branch")
    deter: int = Field(512, ge=1, description="GRU units of the action branch")
    hidden: int = Field(512, ge=1, description="dense units of the action branch")
    free_stoch: int | None = Field(None, ge=1, description="latents of the action-free branch (None: stoch)")
    free_classes: int | None = Field(None, ge=2, description="classes of the action-free branch (None: classes)")
    free_deter: int | None = Field(None, ge=1, description="GRU units of the action-free branch (None: deter)")
    free_hidden: int | None = Field(None, ge=1, description="dense units of the action-free branch (None: hidden)")
    beta_dyn: float = Field(0.5, ge=0.0, description="dynamics KL weight of the action branch")
    beta_rep: float = Field(0.1, ge=0.0, description="representation KL weight of the action branch")
    beta_dyn_free: float | None = Field(None, ge=0.0, description="dynamics KL weight, free branch (None: beta_dyn)")
    beta_rep_free: float | None = Field(None, ge=0.0, description="representation KL weight, free branch (None: beta_rep)")
    action_scale: float = Field(1.0, ge=0.0, description="weight of the inverse-dynamics loss (Iso-Dream)")
    init_frame: int = Field(10, ge=1, description="first frames of a sequence the static background is decoded from")
    background_units: int = Field(256, ge=1, description="features of each frame's background embedding")
    action_step: int = Field(50, ge=0, description="steps decoded from the action branch's posterior, then its prior")
    free_step: int = Field(40, ge=0, description="steps decoded from the free branch's posterior, then its prior")
    free_branch: Literal["autoencoder", "rssm"] | None = Field(
        None,
        description="action-free branch: 'autoencoder' (reference DMC: no posterior, its GRU reads the previous "
        "frame's free embedding for free_step steps) or 'rssm' (reference CARLA: the full action-free RSSM); "
        "None: rssm with rollout_policy, else autoencoder (the reference's two configs)",
    )
    rollout_policy: bool = Field(
        False, description="CARLA: the actor and critic read an attention over `window` imagined action-free futures"
    )
    window: int = Field(5, ge=1, description="rollout_policy: free futures attended over (the current one first)")
    attention_factor: int = Field(2, ge=1, description="rollout_policy: q/k/v width as a multiple of the feature width")
    use_free: bool | None = Field(
        None, description="reward and continuation read both branches (CARLA); None: as rollout_policy"
    )

    @property
    def autoencoder(self) -> bool:
        """The free branch is the reference DMC's autoencoder (``free_branch``, resolved)."""
        return (self.free_branch or ("rssm" if self.rollout_policy else "autoencoder")) == "autoencoder"

    @property
    def heads_read_free(self) -> bool:
        """``use_free``, resolved: the reward and continuation heads read both branches."""
        return self.rollout_policy if self.use_free is None else self.use_free

    @model_validator(mode="after")
    def _rollout_policy_needs_the_rssm(self) -> IsoDreamConfig:
        if self.rollout_policy and self.autoencoder:
            raise ValueError(
                "rollout_policy (Iso-Dream's CARLA attention over imagined action-free futures) needs "
                "free_branch: rssm, the reference's CARLA setting (autoencoder: False); the autoencoder "
                "free branch has no posterior to roll the futures out from"
            )
        return self


PLUGIN = WorldModelPlugin(
    name="iso_dream",
    config=IsoDreamConfig,
    factory=LazyWorldModelFactory("csdream_cli.world_models.iso_dream:factory"),
    description="Iso-Dream (Pan et al. 2022): action-conditioned and action-free branches, "
    "inverse dynamics, three-way mask decoder (DreamerV3 backbone)",
    variants=(Variant("iso_dream", "Iso-Dream", {"variant": "iso_dream"}),),
    # the action branch (the policy's) is what a single-latent RSSM's sizes map onto
    size_keys={"stoch": "stoch", "classes": "classes", "deter": "deter", "hidden": "hidden",
               "beta_dyn": "beta_dyn", "beta_rep": "beta_rep"},
)
