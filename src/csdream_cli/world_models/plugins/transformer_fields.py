"""The transformer settings the ``tssm`` and ``cstssm`` configs share, and the check of a
transformer's width (torch-free; the transformer itself: :mod:`csdream_cli.world_models.transformer`)."""

from __future__ import annotations

from pydantic import Field

from ..config import WorldModelConfig


def width_problem(name: str, width: int, heads: int) -> str | None:
    """Why a transformer of ``width`` units cannot have ``heads`` heads (None if it can): each head
    needs an even number of units (rotary pairs)."""
    if width % heads or (width // heads) % 2:
        return f"{name} ({width}) must be a multiple of 2 x heads ({heads}): each head rotates pairs of units"
    return None


class TransformerFields(WorldModelConfig):
    """The transformer settings the ``tssm`` and ``cstssm`` configs share."""

    layers: int = Field(6, ge=1, description="transformer blocks (TransDreamer Atari: n_layers 6)")
    heads: int = Field(8, ge=1, description="attention heads of a block (TransDreamer: num_heads 8)")
    context: int = Field(
        64, ge=2,
        description="steps each attention layer reads back (its KV cache in acting and imagination; TransDreamer: 49)",
    )
