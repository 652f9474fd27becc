"""LayerNorm and the DreamerV3 v1 GRU gates in one autograd function that keeps only the Linear's
output for backward (:func:`norm_gru_gates`, what :class:`~csdream_cli.world_models.blocks.LayerNormGRUCell`
calls); ``tests/test_blocks.py`` compares values and gradients with the plain modules."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def norm_gru_gates(norm: nn.LayerNorm, pre: Tensor, deter: Tensor) -> Tensor:
    """``gru_gates(norm(pre), deter)``: the fused function where it applies (:func:`_gru_fusable`),
    else the plain LayerNorm and gates in float32."""
    if _gru_fusable(norm, pre, deter):
        return _LayerNormGRUGates.apply(pre, norm.weight, norm.bias, norm.eps, deter)
    return gru_gates(norm(pre).float(), deter)


def _gru_fusable(norm: nn.LayerNorm, pre: Tensor, deter: Tensor) -> bool:
    """the fused :class:`_LayerNormGRUGates` applies: gradients are needed and either one dtype throughout,
    or CPU autocast's: a low-precision Linear output with float32 LayerNorm weights and state.
    (The plain path there is ATen's mixed-dtype LayerNorm, then the gates in float32: the fused
    function runs exactly those kernels. CUDA autocast runs LayerNorm in float32 instead, so the
    plain modules stay there.)"""
    if torch.compiler.is_compiling():  # compiled code: inductor fuses (and recomputes) on its own
        return False
    if not (torch.is_grad_enabled() and (pre.requires_grad or norm.weight.requires_grad or deter.requires_grad)):
        return False
    if pre.dtype == norm.weight.dtype == deter.dtype:
        return True
    return pre.device.type == "cpu" and norm.weight.dtype == deter.dtype == torch.float32 and pre.dtype == torch.bfloat16


def gru_gates(parts: Tensor, deter: Tensor) -> Tensor:
    """v1 GRU gates on the normalised ``[r, c, u]``: ``h' = u' * tanh(sigmoid(r) * c) + (1 - u') * h``."""
    reset, cand, update = parts.chunk(3, -1)
    cand = torch.tanh(torch.sigmoid(reset) * cand)
    update = torch.sigmoid(update - 1.0)
    return update * cand + (1.0 - update) * deter


class _LayerNormGRUGates(torch.autograd.Function):
    """LayerNorm + the GRU gates of ``LayerNormGRUCell`` that save only the Linear's output.

    Unfused, one GRU step keeps ~5x its state size for backward (the normalised gates, each
    sigmoid/tanh output, the products); 15 imagination steps from 1024 start states made that
    ~0.5 GB of a size-S behaviour update. Here backward recomputes the normalised values (one
    LayerNorm pass) and the gates from the Linear's output, then applies the chain rule by hand.
    """

    @staticmethod
    def forward(ctx, pre: Tensor, weight: Tensor, bias: Tensor, eps: float, deter: Tensor) -> Tensor:
        parts, mean, rstd = torch.native_layer_norm(pre, (pre.shape[-1],), weight, bias, eps)
        ctx.save_for_backward(pre, weight, bias, mean, rstd, deter)
        ctx.eps = eps
        return gru_gates(parts.to(deter.dtype), deter)  # under CPU autocast: bf16 parts, fp32 gates

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: Tensor):
        pre, weight, bias, mean, rstd, deter = ctx.saved_tensors
        shape = (pre.shape[-1],)
        parts = torch.native_layer_norm(pre, shape, weight, bias, ctx.eps)[0].to(deter.dtype)
        r, c, u = parts.chunk(3, -1)
        reset = torch.sigmoid(r)
        cand = torch.tanh(reset * c)
        update = torch.sigmoid(u - 1.0)
        grad_deter = grad * (1.0 - update)
        grad_tanh_in = grad * update * (1.0 - cand * cand)  # d h' / d (reset * c)
        grad_parts = torch.cat([
            grad_tanh_in * c * reset * (1.0 - reset),  # d / d r
            grad_tanh_in * reset,  # d / d c
            grad * (cand - deter) * update * (1.0 - update),  # d / d u
        ], -1)
        grad_pre, grad_weight, grad_bias = torch.ops.aten.native_layer_norm_backward(
            grad_parts.to(pre.dtype), pre, shape, mean, rstd, weight, bias, list(ctx.needs_input_grad[:3])
        )
        return grad_pre, grad_weight, grad_bias, None, grad_deter if ctx.needs_input_grad[4] else None
