"""Network building blocks shared by every world model and the actor-critic (DreamerV3 v1).

* :class:`LayerNorm` (eps 1e-3, float32 statistics like v1 ``Norm``); every block applies it as
  ``SiLU(LayerNorm(x))``,
* :class:`DenseNormAct`: ``Linear`` without bias + LayerNorm + SiLU, and :class:`MLP` of them,
* :class:`LayerNormGRUCell`: the v1 GRU (``Linear([h, x] -> 3 deter)`` + LN, ``update - 1`` bias),
* :class:`ConvEncoder` / :class:`ConvDecoder`: stride-2 k=4 (transposed) convolutions down to /
  up from 4x4 (v1 ``minres 4``), channels ``depth * 2**i``,
* the v1 initialisers: truncated normal with fan-avg scaling for hidden layers, uniform with an
  ``outscale`` for output layers (``outscale 0`` = zeros).

How the blocks save memory and time (exact fused backwards, packed per-step linears) lives in
:mod:`csdream_cli.kernels`, behind the functions called here.
"""
from __future__ import annotations

import itertools
import math

import torch
from torch import Tensor, nn

from ..errors import ConfigError
from ..kernels import RecomputedConvInputs, linear, norm_gru_gates, norm_silu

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
        return norm_gru_gates(self.norm, pre, deter)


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
        one ``[1024, F] @ [F, 4096]`` GEMM (and one weight gradient) instead of one per chunk
        (timed in the README's Performance section)."""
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
