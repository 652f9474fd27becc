"""The ``tia`` plugin: the TIA config and its ``PLUGIN`` (the model: :mod:`csdream_cli.world_models.tia`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ...registry import Variant, WorldModelPlugin
from ..config import WorldModelConfig
from ..lazy_factory import LazyWorldModelFactory


class TIAConfig(WorldModelConfig):
    """TIA world model (defaults: DreamerV3 size S for the task stream, TIA's code for its terms)."""

    variant: Literal["tia"] = Field("tia", description="model variant (TIA baseline)")
    stoch: int = Field(32, ge=1, description="categorical latents of the task RSSM")
    classes: int = Field(32, ge=2, description="classes per latent of the task RSSM")
    deter: int = Field(512, ge=1, description="GRU units of the task RSSM")
    hidden: int = Field(512, ge=1, description="dense units of the task RSSM")
    beta_dyn: float = Field(0.5, ge=0.0, description="weight of the dynamics KL of each stream")
    beta_rep: float = Field(0.1, ge=0.0, description="weight of the representation KL of each stream")
    disen_stoch: int | None = Field(None, ge=1, description="latents of the distractor RSSM (None: stoch)")
    disen_classes: int | None = Field(None, ge=2, description="classes of the distractor RSSM (None: classes)")
    disen_deter: int | None = Field(None, ge=1, description="GRU units of the distractor RSSM (None: deter)")
    disen_hidden: int | None = Field(None, ge=1, description="dense units of the distractor RSSM (None: hidden)")
    disen_cnn_depth: int | None = Field(None, ge=1, description="CNN depth of the distractor encoder and "
                                        "decoders (None: cnn_depth)")
    disen_kl_scale: float = Field(1.0, ge=0.0, description="weight of the distractor's KL terms (TIA 1.0)")
    disen_rec_scale: float = Field(1.5, ge=0.0, description="weight of the distractor-only reconstruction "
                                   "(TIA DMC 1.5, Atari 1.0)")
    disen_neg_rew_scale: float = Field(
        2e4, ge=0.0, description="weight of the distractor's reward NLL, ascended (TIA DMC tia.yaml 2e4, "
        "Atari 2000; the paper tunes it per task)",
    )
    disen_neg_cont_scale: float = Field(
        0.0, ge=0.0, description="weight of the distractor's continuation NLL, ascended through an adversarial "
        "continuation head trained like the reward head (TIA Atari disen_discount_scale 2000; 0: no such head, "
        "TIA's DMC setting)",
    )
    num_reward_opt_iters: int = Field(20, ge=1, description="Adam steps of each adversarial head per update")
    disen_reward_lr: float = Field(6e-4, gt=0.0, description="Adam learning rate of the distractor reward head")
    disen_reward_eps: float = Field(1e-7, gt=0.0, description="Adam epsilon of the distractor reward head")
    disen_reward_grad_clip: float = Field(100.0, gt=0.0, description="gradient clip of the distractor reward head")
    grad_clip_per_model: bool = Field(
        True, description="clip the task model, the distractor model and the mask decoders each to grad_clip on "
        "its own (TIA's code: three optimisers, each with its clip) | false: one global clip over all of them "
        "(DreamerV3's one world-model optimiser), where the distractor's ascended reward term, weighted 2e4, "
        "dominates the norm and shrinks the task model's step",
    )
    reward_opt_when: Literal["before", "after"] = Field(
        "before", description="before: the head's inner loop on this batch precedes the model's loss (TIA's "
        "order; one extra no-grad distractor pass) | after: on the main loss's posterior, for the next update",
    )


PLUGIN = WorldModelPlugin(
    name="tia",
    config=TIAConfig,
    factory=LazyWorldModelFactory("csdream_cli.world_models.tia:factory"),
    description="TIA (Fu et al. 2021): task and distractor RSSMs, mask mixing, reward dissociation",
    variants=(Variant("tia", "TIA", {"variant": "tia"}),),
    # the task stream's keys are the common names themselves
    size_keys={"stoch": "stoch", "classes": "classes", "deter": "deter", "hidden": "hidden",
               "beta_dyn": "beta_dyn", "beta_rep": "beta_rep"},
)
