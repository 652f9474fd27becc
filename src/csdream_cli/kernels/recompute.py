"""Convolution inputs recomputed in backward instead of kept (:class:`RecomputedConvInputs`),
what the CNN encoder and decoder run their stages in."""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .norm_silu import fusable, norm_silu


def _tensor_key(t: Tensor) -> tuple:
    return (t.data_ptr(), tuple(t.shape), t.stride(), t.dtype)


class RecomputedConvInputs:
    """Within ``with``: a conv's input that is a channel :func:`norm_silu` block's output is not
    kept for backward; the conv gets it recomputed from the block's input, which the block keeps anyway.

    A conv stack then keeps one activation per stage instead of two (the conv output; its
    ``SiLU(LayerNorm(.))`` is recomputed once more in backward, ~2 elementwise passes). Implemented
    with :func:`torch.autograd.graph.saved_tensors_hooks`: every tensor saved inside the block
    passes ``pack``; the outputs of :meth:`channel_norm_silu` (``silu(layer_norm(x)).permute(0, 3, 1, 2)``)
    are stored as that recipe, everything else as itself. The recomputation runs the same ATen kernels on the
    same input, so the conv's gradients are bit-identical to keeping the tensor.
    """

    def __init__(self) -> None:
        self._recipes: dict[tuple, tuple[Tensor, Tensor, Tensor, float]] = {}
        self._hooks = torch.autograd.graph.saved_tensors_hooks(self._pack, self._unpack)

    def __enter__(self) -> RecomputedConvInputs:
        self._hooks.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._hooks.__exit__(*exc)
        self._recipes.clear()

    def channel_norm_silu(self, norm: nn.Module, x: Tensor) -> Tensor:
        """SiLU(LayerNorm over the channels) of an NCHW tensor, noted for recomputation when fused."""
        layer_norm = cast(nn.LayerNorm, norm)  # an item of an nn.ModuleList
        nhwc = x.permute(0, 2, 3, 1)
        out = norm_silu(layer_norm, nhwc).permute(0, 3, 1, 2)
        if fusable(layer_norm, nhwc):  # the fused block keeps nhwc: the recipe costs no memory
            self._recipes[_tensor_key(out)] = (nhwc, layer_norm.weight, layer_norm.bias, layer_norm.eps)
        return out

    def _pack(self, t: Tensor) -> object:
        # popped: each block output is saved once, by the next conv (and an address reused later
        # by another tensor of the same shape must not match)
        recipe = self._recipes.pop(_tensor_key(t), None) if not isinstance(t, nn.Parameter) else None
        return t if recipe is None else _Recipe(recipe)

    @staticmethod
    def _unpack(packed: object) -> Tensor:
        if isinstance(packed, _Recipe):
            x, weight, bias, eps = packed.recipe
            with torch.no_grad():
                normed = torch.native_layer_norm(x, (x.shape[-1],), weight, bias, eps)[0]
                return F.silu(normed, inplace=True).permute(0, 3, 1, 2)
        return packed  # type: ignore[return-value]


class _Recipe:
    __slots__ = ("recipe",)

    def __init__(self, recipe: tuple) -> None:
        self.recipe = recipe
