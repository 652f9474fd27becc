"""Network building blocks shared by every world model and the actor-critic (DreamerV3 v1).

* :class:`LayerNorm` (eps 1e-3, float32 statistics like v1 ``Norm``) and :func:`norm_silu`, the
  fused ``SiLU(LayerNorm(x))`` every block uses (it keeps its input for backward, not also the
  normalised values),
* :class:`DenseNormAct`: ``Linear`` without bias + LayerNorm + SiLU, and :class:`MLP` of them,
* :class:`LayerNormGRUCell`: the v1 GRU (``Linear([h, x] -> 3 deter)`` + LN, ``update - 1`` bias),
  its LayerNorm and gates fused the same way (backward recomputes them from the Linear's output),
* :class:`ConvEncoder` / :class:`ConvDecoder`: stride-2 k=4 (transposed) convolutions down to /
  up from 4x4 (v1 ``minres 4``), channels ``depth * 2**i``; a conv's input is recomputed in
  backward (:class:`RecomputedConvInputs`),
* the v1 initialisers: truncated normal with fan-avg scaling for hidden layers, uniform with an
  ``outscale`` for output layers (``outscale 0`` = zeros).
"""

from __future__ import annotations

import itertools
import math
from typing import cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import ConfigError
from .sequence_grads import linear

#: LayerNorm epsilon of DreamerV3 v1 (``jax.nn.standardize(..., epsilon=1e-3)``).
NORM_EPS = 1e-3
#: Smallest spatial resolution of the CNN (v1 ``minres``).
MIN_RESOLUTION = 4


# ---------------------------------------------------------------------------------------------
# Initialisers (v1 ``nets.Initializer``)
# ---------------------------------------------------------------------------------------------


def _fans(weight: Tensor) -> tuple[int, int]:
    """(fan_in, fan_out) of a Linear ``[out, in]`` or (transposed) conv ``[a, b, k, k]`` weight."""
    receptive = int(math.prod(weight.shape[2:])) if weight.dim() > 2 else 1
    return weight.shape[1] * receptive, weight.shape[0] * receptive


@torch.no_grad()
def init_normal_fan_avg_(weight: Tensor, scale: float = 1.0) -> None:
    """Truncated normal (at +-2 sigma), ``std = sqrt(scale / fan_avg) / 0.8796`` (v1 ``normal``)."""
    fan_in, fan_out = _fans(weight)
    std = math.sqrt(scale / ((fan_in + fan_out) / 2)) / 0.87962566103423978
    nn.init.trunc_normal_(weight, 0.0, std, -2.0 * std, 2.0 * std)


@torch.no_grad()
def init_uniform_fan_avg_(weight: Tensor, scale: float = 1.0) -> None:
    """Uniform in ``+-sqrt(3 scale / fan_avg)``; zeros when ``scale == 0`` (v1 ``uniform``)."""
    if scale == 0.0:
        weight.zero_()
        return
    fan_in, fan_out = _fans(weight)
    limit = math.sqrt(3.0 * scale / ((fan_in + fan_out) / 2))
    weight.uniform_(-limit, limit)


def output_linear(in_features: int, out_features: int, outscale: float = 1.0) -> nn.Linear:
    """An output layer: Linear with bias, uniform fan-avg init scaled by ``outscale``, zero bias."""
    layer = nn.Linear(in_features, out_features)
    init_uniform_fan_avg_(layer.weight, outscale)
    nn.init.zeros_(layer.bias)
    return layer


def to_compute_dtype(x: Tensor) -> Tensor:
    """``x`` in the autocast dtype when autocast is active on its device, else unchanged.

    Features read by several layers are cast once here instead of once per layer (autocast
    would cast the very same values at every Linear).
    """
    device_type = x.device.type
    if torch.is_autocast_enabled(device_type):
        return x.to(torch.get_autocast_dtype(device_type))
    return x


# ---------------------------------------------------------------------------------------------
# Dense blocks
# ---------------------------------------------------------------------------------------------


class LayerNorm(nn.LayerNorm):
    """LayerNorm over the last axis with v1's epsilon. Its statistics are accumulated in float32
    even for bf16 inputs (the CPU kernel's opmath; CUDA autocast runs it in float32), as v1
    ``Norm`` does by casting."""

    def __init__(self, size: int, eps: float = NORM_EPS) -> None:
        super().__init__(size, eps=eps)


class _LayerNormSiLU(torch.autograd.Function):
    """``silu(layer_norm(x))`` that saves only ``x`` (and the per-row statistics) for backward.

    Unfused, autograd keeps three tensors of ``x``'s size per block: LayerNorm's input, SiLU's
    input (the normalised values) and SiLU's output (kept by the next layer). Here the normalised
    values are recomputed in backward from ``x`` (one LayerNorm pass), so two remain, and backward
    works in a single x-sized buffer.
    The arithmetic is ATen's own ``native_layer_norm`` / ``silu_backward`` /
    ``native_layer_norm_backward``, so values and gradients match the unfused modules.
    """

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor, eps: float) -> Tensor:
        normed, mean, rstd = torch.native_layer_norm(x, (x.shape[-1],), weight, bias, eps)
        ctx.save_for_backward(x, weight, bias, mean, rstd)
        ctx.eps = eps
        return F.silu(normed, inplace=True)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: Tensor):
        x, weight, bias, mean, rstd = ctx.saved_tensors
        mask = list(ctx.needs_input_grad[:3])
        shape = (x.shape[-1],)
        # One x-sized buffer holds, in turn, the recomputed normalised values and SiLU's backward
        buffer = torch.native_layer_norm(x, shape, weight, bias, ctx.eps)[0]
        torch.ops.aten.silu_backward.grad_input(grad.to(buffer.dtype), buffer, grad_input=buffer)
        if x.device.type != "cpu" or not mask[0]:
            grad_x, grad_weight, grad_bias = torch.ops.aten.native_layer_norm_backward(
                buffer, x, shape, mean, rstd, weight, bias, mask
            )
        else:
            # ... and then LayerNorm's input gradient: ATen's CPU kernel finishes reading a row of
            # the output gradient (for the row's sums and gamma/beta) before writing that row
            # (tests/test_blocks.py checks the result against the unfused modules). CUDA computes
            # gamma/beta gradients in a second kernel, after dX, so it gets its own buffer above.
            # (the out= variant computes all three gradients; unwanted ones are dropped below)
            grad_x, grad_weight, grad_bias = buffer, torch.empty_like(weight), torch.empty_like(bias)
            torch.ops.aten.native_layer_norm_backward.out(
                buffer, x, shape, mean, rstd, weight, bias, [True, True, True],
                out0=grad_x, out1=grad_weight, out2=grad_bias,
            )
        return (grad_x if mask[0] else None, grad_weight if mask[1] else None, grad_bias if mask[2] else None, None)


def norm_silu(norm: nn.LayerNorm, x: Tensor) -> Tensor:
    """``F.silu(norm(x))`` over the last axis, with the memory-saving fused backward.

    Falls back to the two modules where the fused function does not apply (see :func:`_fusable`):
    under autocast, for mixed dtypes, or when nothing needs a gradient.
    """
    if not _fusable(norm, x):
        return F.silu(norm(x))
    return _LayerNormSiLU.apply(x, norm.weight, norm.bias, norm.eps)


def _fusable(norm: nn.LayerNorm, x: Tensor) -> bool:
    """:class:`_LayerNormSiLU` applies: gradients are needed, no autocast, one float dtype.

    Under autocast the plain modules run: CUDA autocast puts LayerNorm in float32, and on CPU the
    fused bf16 path measured slower (5.4 s vs 4.2 s per csrssm bf16 step: ATen's mixed bf16/fp32
    LayerNorm kernel makes the recomputation cost more than the saved memory traffic).
    """
    return (
        not torch.compiler.is_compiling()  # compiled code: inductor fuses (and recomputes) on its own
        and not torch.is_autocast_enabled(x.device.type)
        and torch.is_grad_enabled()
        and (x.requires_grad or norm.weight.requires_grad)
        and x.dtype == norm.weight.dtype
    )


class DenseNormAct(nn.Module):
    """``Linear(no bias) -> LayerNorm(eps=1e-3) -> SiLU`` with v1 truncated-normal init."""

    def __init__(self, in_features: int, out_features: int) -> None:
        super().__init__()
        self.linear = nn.Linear(in_features, out_features, bias=False)
        self.norm = LayerNorm(out_features)
        init_normal_fan_avg_(self.linear.weight)

    def forward(self, x: Tensor) -> Tensor:
        return norm_silu(self.norm, linear(x, self.linear.weight))


class MLP(nn.Sequential):
    """``layers`` :class:`DenseNormAct` blocks of ``units`` units (v1 ``nets.MLP`` trunk)."""

    def __init__(self, in_features: int, units: int, layers: int) -> None:
        sizes = [in_features] + [units] * layers
        super().__init__(*[DenseNormAct(a, b) for a, b in itertools.pairwise(sizes)])
        self.out_features = sizes[-1]


class LayerNormGRUCell(nn.Module):
    """The DreamerV3 v1 GRU: ``Linear([h, x] -> 3 deter, no bias) + LayerNorm``, then
    ``reset = sigmoid(r)``, ``cand = tanh(reset * c)``, ``update = sigmoid(u - 1)``,
    ``h' = update * cand + (1 - update) * h``. The state is kept in float32."""

    def __init__(self, input_size: int, deter: int) -> None:
        super().__init__()
        self.deter = deter
        self.linear = nn.Linear(deter + input_size, 3 * deter, bias=False)
        self.norm = LayerNorm(3 * deter)
        init_normal_fan_avg_(self.linear.weight)

    def forward(self, x: Tensor, deter: Tensor) -> Tensor:
        pre = linear(torch.cat([deter.to(x.dtype), x], -1), self.linear.weight)
        if _gru_fusable(self.norm, pre, deter):
            return _LayerNormGRUGates.apply(pre, self.norm.weight, self.norm.bias, self.norm.eps, deter)
        return _gru_gates(self.norm(pre).float(), deter)


def _gru_fusable(norm: nn.LayerNorm, pre: Tensor, deter: Tensor) -> bool:
    """:class:`_LayerNormGRUGates` applies: gradients are needed and either one dtype throughout,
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


def _gru_gates(parts: Tensor, deter: Tensor) -> Tensor:
    """v1 GRU gates on the normalised ``[r, c, u]``: ``h' = u' * tanh(sigmoid(r) * c) + (1 - u') * h``."""
    reset, cand, update = parts.chunk(3, -1)
    cand = torch.tanh(torch.sigmoid(reset) * cand)
    update = torch.sigmoid(update - 1.0)
    return update * cand + (1.0 - update) * deter


class _LayerNormGRUGates(torch.autograd.Function):
    """LayerNorm + the GRU gates of :class:`LayerNormGRUCell` that save only the Linear's output.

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
        return _gru_gates(parts.to(deter.dtype), deter)  # under CPU autocast: bf16 parts, fp32 gates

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


# ---------------------------------------------------------------------------------------------
# Convolutional encoder / decoder
# ---------------------------------------------------------------------------------------------


def check_image_shape(obs_shape: tuple[int, ...]) -> tuple[int, int, int]:
    """Validate an ``(H, W, C)`` image shape for the CNN; raise :class:`ConfigError` if unsupported."""
    if len(obs_shape) != 3:
        raise ConfigError(
            f"observation shape {tuple(obs_shape)} is not an image; the CNN encoder accepts (height, width, channels)"
        )
    height, width, channels = (int(v) for v in obs_shape)
    if height != width or height < 16 or height & (height - 1) or channels < 1:
        raise ConfigError(
            f"image size {height}x{width}x{channels} is not supported by the CNN encoder; "
            "accepted: square images whose side is a power of 2 and at least 16 (16, 32, 64, 128, ...)"
        )
    return height, width, channels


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
        if _fusable(layer_norm, nhwc):  # the fused block keeps nhwc: the recipe costs no memory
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


class ConvEncoder(nn.Module):
    """v1 ``ImageEncoderResnet`` with ``cnn_blocks 0, resize stride, minres 4``.

    ``log2(H) - 2`` stride-2 4x4 convolutions (no bias) + channel LayerNorm + SiLU with
    ``depth * 2**i`` channels; input uint8 ``[N, H, W, C]`` is normalised on its device as
    ``x / 255 - 0.5``; output is the flattened ``4 x 4 x depth * 2**(stages-1)`` feature map.
    """

    def __init__(self, obs_shape: tuple[int, int, int], depth: int) -> None:
        super().__init__()
        height, _, channels = check_image_shape(obs_shape)
        stages = int(math.log2(height)) - int(math.log2(MIN_RESOLUTION))
        self.convs = nn.ModuleList()
        self.norms = nn.ModuleList()
        in_ch = channels
        for i in range(stages):
            out_ch = depth * 2**i
            conv = nn.Conv2d(in_ch, out_ch, 4, 2, 1, bias=False)
            init_normal_fan_avg_(conv.weight)
            self.convs.append(conv)
            self.norms.append(LayerNorm(out_ch))
            in_ch = out_ch
        self.out_features = in_ch * MIN_RESOLUTION * MIN_RESOLUTION

    def forward(self, image: Tensor) -> Tensor:
        """``[N, H, W, C]`` uint8 -> ``[N, out_features]``."""
        # [N, H, W, C] -> NCHW view with channels-last strides (what oneDNN convolutions prefer).
        x = image.float().div_(255.0).sub_(0.5).permute(0, 3, 1, 2)  # one buffer, not three
        with RecomputedConvInputs() as stage:
            for conv, norm in zip(self.convs, self.norms):
                x = stage.channel_norm_silu(norm, conv(x))
        return x.permute(0, 2, 3, 1).reshape(x.shape[0], -1)


class ConvDecoder(nn.Module):
    """v1 ``ImageDecoderResnet`` (``cnn_blocks 0, resize stride, minres 4``).

    ``Linear(features -> 4*4*8 depth)`` (uniform init, bias) then stride-2 4x4 transposed convs
    (channel LayerNorm + SiLU, the last one with bias and no norm). Returns the mean image in
    ``[0, 1]`` pixel units (network output ``+ 0.5``), ``[N, H, W, C]`` float.
    """

    def __init__(self, in_features: int, obs_shape: tuple[int, int, int], depth: int) -> None:
        super().__init__()
        height, _, channels = check_image_shape(obs_shape)
        stages = int(math.log2(height)) - int(math.log2(MIN_RESOLUTION))
        self.top_channels = depth * 2 ** (stages - 1)
        self.linear = output_linear(in_features, MIN_RESOLUTION**2 * self.top_channels, 1.0)
        self.convs = nn.ModuleList()
        self.norms = nn.ModuleList()
        in_ch = self.top_channels
        for i in range(stages):
            last = i == stages - 1
            out_ch = channels if last else in_ch // 2
            conv = nn.ConvTranspose2d(in_ch, out_ch, 4, 2, 1, bias=last)
            if conv.bias is not None:  # the output layer
                init_uniform_fan_avg_(conv.weight, 1.0)
                nn.init.zeros_(conv.bias)
            else:
                init_normal_fan_avg_(conv.weight)
                self.norms.append(LayerNorm(out_ch))
            self.convs.append(conv)
            in_ch = out_ch

    def forward(self, features: Tensor) -> Tensor:
        """``[N, in_features]`` -> ``[N, H, W, C]`` mean image in ``[0, 1]`` units."""
        return self.upsample(self.project(features))

    def project(self, features: Tensor) -> Tensor:
        """The first layer: ``[N, in_features]`` -> ``[N, 4*4*top_channels]``.

        Split from :meth:`upsample` so that a caller running the convolutions over chunks of
        frames (``world_model.cnn_chunk_frames``) can run this matmul over all frames at once:
        one ``[1024, F] @ [F, 4096]`` GEMM (and one weight gradient) instead of four of 256 rows,
        which in fp32 took 555 instead of 690 ms forward + backward on a 2-core CPU."""
        return self.linear(features)

    def upsample(self, projected: Tensor) -> Tensor:
        """The transposed convolutions: :meth:`project`'s output -> ``[N, H, W, C]`` mean image."""
        x = projected.reshape(-1, MIN_RESOLUTION, MIN_RESOLUTION, self.top_channels)
        x = x.permute(0, 3, 1, 2)
        with RecomputedConvInputs() as stage:
            for i, conv in enumerate(self.convs):
                x = conv(x)
                if i < len(self.norms):
                    x = stage.channel_norm_silu(self.norms[i], x)
        return x.permute(0, 2, 3, 1).float() + 0.5
