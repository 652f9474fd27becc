"""``WorldModelConfig``, the fields every world model's config shares.

A torch-free module (pydantic only), so that a config is validated -- ``csdream`` checking a preset,
a ``--set`` value, a plugin's schema -- without importing torch: the model modules import torch,
their configs live in :mod:`csdream_cli.world_models.plugins` (a plugin package's in a module of
its own, see :class:`~csdream_cli.world_models.lazy_factory.LazyWorldModelFactory`).
:mod:`csdream_cli.world_models.base` re-exports it.
"""

from __future__ import annotations

from pydantic import Field

from ..config.base import PluginConfig


class WorldModelConfig(PluginConfig):
    """Fields every world model shares (defaults: DreamerV3 v1 size S, paper Table 1)."""

    cnn_depth: int = Field(32, ge=1, description="CNN channels of the first stage (x1, x2, x4, x8)")
    mlp_units: int = Field(512, ge=1, description="units of the reward and continuation head MLPs")
    mlp_layers: int = Field(2, ge=1, description="hidden layers of the reward and continuation heads")
    unimix: float = Field(0.01, ge=0.0, lt=1.0, description="uniform mixture on latent logits")
    kl_free: float = Field(1.0, ge=0.0, description="free nats of each KL term (summed over latents)")
    image_scale: float = Field(1.0, ge=0.0, description="weight of the image reconstruction loss")
    reward_scale: float = Field(1.0, ge=0.0, description="weight of the reward loss")
    cont_scale: float = Field(1.0, ge=0.0, description="weight of the continuation loss")
    lr: float = Field(1e-4, gt=0.0, description="Adam learning rate of the world model")
    eps: float = Field(1e-8, gt=0.0, description="Adam epsilon of the world model")
    grad_clip: float = Field(1000.0, gt=0.0, description="global gradient-norm clip of the world model")
    reward_bins: int = Field(255, ge=2, description="two-hot bins of the reward head (symlog space, -20..20)")
    cnn_chunk_frames: int = Field(
        256, ge=0,
        description="frames per encoder/decoder pass in the loss (0: all at once); same values, smaller buffers",
    )
