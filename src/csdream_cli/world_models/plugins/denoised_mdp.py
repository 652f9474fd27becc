"""The ``denoised_mdp`` plugin: the Denoised MDP config and its ``PLUGIN`` (the model:
:mod:`csdream_cli.world_models.denoised_mdp`)."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import Field, model_validator

from ...registry import Variant, WorldModelPlugin
from ..config import WorldModelConfig
from ..lazy_factory import LazyWorldModelFactory


class DenoisedMDPConfig(WorldModelConfig):
    """Denoised MDP world model (defaults: DreamerV3 size S for x; the paper's DMC code for the rest)."""

    variant: Literal["denoised_mdp"] = Field("denoised_mdp", description="model variant (Denoised MDP)")
    x_stoch: int = Field(32, ge=1, description="categorical latents of x (controllable, reward-relevant)")
    x_classes: int = Field(32, ge=2, description="classes per latent of x")
    x_deter: int = Field(512, ge=1, description="GRU units of h^x")
    x_hidden: int = Field(512, ge=1, description="dense units of the x-branch")
    y_stoch: int = Field(32, ge=0, description="categorical latents of y (uncontrollable); 0: no y")
    y_classes: int = Field(32, ge=2, description="classes per latent of y")
    y_deter: int = Field(512, ge=0, description="GRU units of h^y; 0: no y")
    y_hidden: int = Field(512, ge=1, description="dense units of the y-branch")
    z_stoch: int = Field(0, ge=0, description="categorical latents of z (reward-irrelevant); 0: no z (Figure 2b)")
    z_classes: int = Field(32, ge=2, description="classes per latent of z")
    z_deter: int = Field(0, ge=0, description="GRU units of h^z; 0: no z")
    z_hidden: int = Field(512, ge=1, description="dense units of the z-branch")
    z_prior_uses_y: bool = Field(True, description="the z prior reads (h^y_t, y_t) too (the code's z_prior_uses_y)")
    alpha: float = Field(1.0, ge=0.0, description="alpha: weight of all KL terms (1 for 64x64 DMC, 2 for 96x96)")
    beta_x: float = Field(1.0, ge=0.0, le=1.0, description="beta_x: KL_x is weighted alpha * beta_x")
    beta_y: float = Field(0.25, ge=0.0, le=1.0, description="beta_y: KL_y weight alpha * beta_y (smaller: stronger)")
    beta_z: float = Field(0.25, ge=0.0, le=1.0, description="beta_z: KL_z weight alpha * beta_z (smaller: stronger)")
    kl_free_y: float = Field(0.0, ge=0.0, description="free nats of the y KL terms (the code's free_nats_y)")
    kl_free_z: float = Field(0.0, ge=0.0, description="free nats of the z KL terms (the code's free_nats_z)")
    beta_dyn: float = Field(0.5, ge=0.0, description="DreamerV3 weight of each dynamics KL (times alpha * beta_g)")
    beta_rep: float = Field(0.1, ge=0.0, description="DreamerV3 weight of each representation KL (times alpha * beta_g)")

    @model_validator(mode="after")
    def _groups_are_whole(self) -> Self:
        for group in ("y", "z"):
            stoch, deter = getattr(self, f"{group}_stoch"), getattr(self, f"{group}_deter")
            if (stoch > 0) != (deter > 0):
                raise ValueError(
                    f"{group}_stoch ({stoch}) and {group}_deter ({deter}) must both be 0 (no {group}) or both positive"
                )
        return self

    def has(self, group: str) -> bool:
        """Whether latent group ``group`` exists (``x`` always does)."""
        return group == "x" or getattr(self, f"{group}_stoch") > 0

    def unused_settings(self) -> dict[str, str]:
        """The settings of an absent y or z group."""
        unused = {}
        for group in ("y", "z"):
            if not self.has(group):
                why = f"{group}_stoch and {group}_deter are 0, so there is no {group} latent"
                unused.update({f"{group}_{key}": why for key in ("classes", "hidden")})
                unused.update({f"beta_{group}": why, f"kl_free_{group}": why})
        if not (self.has("y") and self.has("z")):
            unused["z_prior_uses_y"] = "the z prior can read y only when both y and z exist"
        return unused


PLUGIN = WorldModelPlugin(
    name="denoised_mdp",
    config=DenoisedMDPConfig,
    factory=LazyWorldModelFactory("csdream_cli.world_models.denoised_mdp:factory"),
    description="Denoised MDP (Wang et al. 2022) on DreamerV3: x (signal), y (uncontrollable), z (reward-irrelevant)",
    variants=(Variant("denoised_mdp", "Denoised MDP", {"variant": "denoised_mdp"}),),
    # the signal latent x is what a single-latent RSSM's sizes map onto
    size_keys={"stoch": "x_stoch", "classes": "x_classes", "deter": "x_deter", "hidden": "x_hidden",
               "beta_dyn": "beta_dyn", "beta_rep": "beta_rep"},
)
