"""Iso-Dream's configuration and networks (Pan et al. 2022; panmt/Iso-Dream ``dmc_carla_iso/networks.py``).

* :class:`IsoDreamConfig`: the ``iso_dream`` plugin's fields (what each reads: :mod:`.iso_dream`), defined
  without torch in :mod:`.plugins.iso_dream` and re-exported here.

* :class:`SplitConvEncoder`: one CNN whose lower stages are shared and whose last two stages are
  three heads -- the action-conditioned half, the action-free half and the background head
  (``ConvEncoder`` of the reference: ``layers`` shared, then ``encoder_action``, ``encoder_free``,
  ``encoder_back``); every stage is DreamerV3's ``Conv(k4, s2) + LayerNorm + SiLU``.
* :class:`EmbedSliceTrunk`: a branch's posterior trunk that reads only its own slice of the
  embedding (``obs_step``: ``embed_action, embed_free = chunk(embed, 2)``).
* :class:`MaskDecoder`: a branch's decoder emitting an image and a mask logit (``MaskDecoder``),
  and :func:`compose` -- the three-way mask of ``TrippleDecoder``:
  ``o = m1 * x_action + m2 * x_free + (1 - m1 - m2) * x_static``, ``m_i = sigmoid(logit_i)``.
* :class:`StaticBackground`: the static image decoded from the first ``init_frame`` frames'
  background embeddings (``background_decoder(embed_back[:, :init_frame])``).
* :class:`EmbedInputBranch`: the action-free branch of ``autoencoder: True`` (the reference's DMC
  setting): no posterior, its GRU reads a frame's free embedding (``_inp_layers_free`` on
  ``last_embed_free``) where the RSSM reads ``z_{t-1}``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .blocks import MIN_RESOLUTION, ConvDecoder, DenseNormAct, LayerNorm, check_image_shape, init_normal_fan_avg_
from .branch import LatentBranch, PosteriorTrunk, State, expand_state
from .distributions import mode_one_hot, straight_through
from .plugins.iso_dream import IsoDreamConfig as IsoDreamConfig  # torch-free, re-exported here

#: the stages of each encoder head (the reference splits its 4-stage CNN after stage 2)
HEAD_STAGES = 2


def _conv_stage(in_ch: int, out_ch: int) -> tuple[nn.Conv2d, LayerNorm]:
    conv = nn.Conv2d(in_ch, out_ch, 4, 2, 1, bias=False)
    init_normal_fan_avg_(conv.weight)
    return conv, LayerNorm(out_ch)


def _run_stages(convs: nn.ModuleList, norms: nn.ModuleList, x: Tensor) -> Tensor:
    """``SiLU(LayerNorm_channels(conv(x)))`` per stage on NCHW ``x`` (DreamerV3 v1 encoder stage)."""
    for conv, norm in zip(convs, norms):
        x = F.silu(norm(conv(x).permute(0, 2, 3, 1))).permute(0, 3, 1, 2)
    return x


class _Head(nn.Module):
    def __init__(self, channels: list[int]) -> None:
        super().__init__()
        stages = [_conv_stage(a, b) for a, b in zip(channels[:-1], channels[1:])]
        self.convs = nn.ModuleList(c for c, _ in stages)
        self.norms = nn.ModuleList(n for _, n in stages)

    def forward(self, x: Tensor) -> Tensor:
        x = _run_stages(self.convs, self.norms, x)
        return x.permute(0, 2, 3, 1).reshape(x.shape[0], -1)


class SplitConvEncoder(nn.Module):
    """Shared stem + action, free and background heads (reference ``ConvEncoder``).

    ``log2(H) - 2`` stride-2 stages as DreamerV3's encoder (channels ``depth * 2**i``); the last
    :data:`HEAD_STAGES` are built three times. ``forward`` returns ``(e_action, e_free, e_back)``,
    each ``[N, head_size]`` (the flattened 4x4 map of its head).
    """

    def __init__(self, obs_shape: tuple[int, int, int], depth: int) -> None:
        super().__init__()
        height, _, channels = check_image_shape(obs_shape)
        stages = int(math.log2(height)) - int(math.log2(MIN_RESOLUTION))
        widths = [channels] + [depth * 2**i for i in range(stages)]
        split = max(0, stages - HEAD_STAGES)
        stem = [_conv_stage(a, b) for a, b in zip(widths[:split], widths[1 : split + 1])]
        self.stem_convs = nn.ModuleList(c for c, _ in stem)
        self.stem_norms = nn.ModuleList(n for _, n in stem)
        self.action_head, self.free_head, self.back_head = (_Head(widths[split:]) for _ in range(3))
        self.head_size = widths[-1] * MIN_RESOLUTION * MIN_RESOLUTION

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """uint8 ``[N, H, W, C]`` (normalised here as ``x / 255 - 0.5``) -> three ``[N, head_size]``."""
        x = image.float().div(255.0).sub(0.5).permute(0, 3, 1, 2)
        x = _run_stages(self.stem_convs, self.stem_norms, x)
        return self.action_head(x), self.free_head(x), self.back_head(x)


class EmbedSliceTrunk(PosteriorTrunk):
    """A :class:`~.branch.PosteriorTrunk` that reads only ``embed[..., start:start + embed_size]``:
    a branch's posterior sees its own half of the embedding, never the other (reference
    ``RSSM.obs_step``: ``x = cat([deter, embed_action])``, ``x_free = cat([deter_free, embed_free])``)."""

    def __init__(self, step_size: int, embed_size: int, hidden: int, start: int) -> None:
        super().__init__(step_size, embed_size, hidden)
        self.start, self.stop = start, start + embed_size

    def project_embed(self, embed: Tensor) -> Tensor:
        return F.linear(embed[..., self.start : self.stop], self.embed_weight)


class MaskDecoder(nn.Module):
    """DreamerV3's :class:`~.blocks.ConvDecoder` with one more output channel, the mask logit
    (reference ``MaskDecoder``: ``channels + 1`` outputs). ``forward(features [N, F])`` returns the
    image clamped to ``[0, 1]`` (reference: ``clamp(-0.5, 0.5)`` in its centred units) and the mask
    ``sigmoid(logit)`` ``[N, H, W, 1]``."""

    def __init__(self, in_features: int, obs_shape: tuple[int, int, int], depth: int) -> None:
        super().__init__()
        height, width, channels = obs_shape
        self.channels = channels
        self.decoder = ConvDecoder(in_features, (height, width, channels + 1), depth)

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        out = self.decoder(features)  # ConvDecoder adds 0.5 to every channel: undo it on the logit
        return out[..., : self.channels].clamp(0.0, 1.0), torch.sigmoid(out[..., self.channels :] - 0.5)


def compose(
    action_image: Tensor, action_mask: Tensor, free_image: Tensor, free_mask: Tensor, static: Tensor
) -> Tensor:
    """Iso-Dream's three-way mask (reference ``TrippleDecoder``):
    ``o = m1 * x_action + m2 * x_free + (1 - m1 - m2) * x_static``. As in the reference the masks
    are two independent sigmoids, so ``m3 = 1 - m1 - m2`` is negative where ``m1 + m2 > 1``."""
    return action_mask * action_image + free_mask * free_image + (1.0 - action_mask - free_mask) * static


class StaticBackground(nn.Module):
    """The static image of a sequence from its first ``init_frame`` frames (reference
    ``background_decoder(embed_back[:, :init_frame].reshape(B, -1))``, clamped to the image range).

    Changed from the reference: each frame's background embedding first goes through
    ``Linear + LayerNorm + SiLU`` to ``units`` features (DreamerV3's 4x4 heads give 4096 features
    at 64x64, where the reference's give 1024; ten of them straight into the decoder's first
    layer would be 168M weights). A sequence shorter than ``init_frame`` repeats its last frame.
    """

    def __init__(self, head_size: int, units: int, init_frame: int, obs_shape: tuple[int, int, int], depth: int):
        super().__init__()
        self.init_frame, self.units = init_frame, units
        self.project = DenseNormAct(head_size, units)
        self.decoder = ConvDecoder(init_frame * units, obs_shape, depth)

    def context(self, back_embed: Tensor) -> Tensor:
        """``[B, T, units]`` projected background embeddings -> ``[B, init_frame * units]``: the
        first ``init_frame`` frames only (the last one repeated where ``T < init_frame``)."""
        first = back_embed[:, : self.init_frame]
        if first.shape[1] < self.init_frame:
            pad = first[:, -1:].expand(-1, self.init_frame - first.shape[1], -1)
            first = torch.cat([first, pad], 1)
        return first.reshape(first.shape[0], -1)

    def forward(self, context: Tensor) -> Tensor:
        """``[..., init_frame * units]`` -> static image ``[..., H, W, C]`` in ``[0, 1]``."""
        lead = context.shape[:-1]
        image = self.decoder(context.reshape(-1, context.shape[-1])).clamp(0.0, 1.0)
        return image.reshape(*lead, *image.shape[1:])


class EmbedInput(PosteriorTrunk):
    """The GRU input of the autoencoder free branch: ``Linear(no bias) + LayerNorm + SiLU`` of
    ``embed[..., start:start + embed_size]`` (reference ``_inp_layers_free``, whose first layer is
    ``Linear(embed, hidden)`` under ``autoencoder``). It stands where a branch's posterior trunk
    stands, so the observe loop applies it to all ``B*T`` frames in one pass (:meth:`project_embed`);
    it reads no per-step inputs."""

    def __init__(self, embed_size: int, hidden: int, start: int) -> None:
        super().__init__(0, embed_size, hidden)
        del self.step_weight  # no per-step inputs: the GRU input is the embedding's alone
        self.start, self.stop, self.embed_size = start, start + embed_size, embed_size

    def project_embed(self, embed: Tensor) -> Tensor:
        """``[..., E]`` -> ``[..., hidden]``: the GRU input read from that frame's free embedding."""
        return self._activate(embed[..., self.start : self.stop])

    def _activate(self, free_embed: Tensor) -> Tensor:
        return F.silu(self.norm(F.linear(free_embed, self.embed_weight)))

    def forward(self, step_inputs: Tensor, embed_projection: Tensor) -> Tensor:
        """The GRU input is :meth:`project_embed`'s already."""
        return embed_projection

    def blank(self, like: Tensor) -> Tensor:
        """``[1, hidden]``: the GRU input of a zero embedding (the reference's ``last_embed_free``
        of zeros after ``free_step`` steps and in imagination)."""
        return self._activate(like.new_zeros(1, self.embed_size))


class EmbedInputBranch(LatentBranch):
    """The action-free branch under ``autoencoder: True`` (reference ``RSSM`` with
    ``config.autoencoder``): ``h'_t = GRU(h'_{t-1}, x_t)`` with ``x_t`` an :class:`EmbedInput` of the
    previous frame's free embedding (or of zeros), ``z_t`` a straight-through sample of the prior
    ``p(z_t | h'_t)``; there is no posterior (no ``img_in`` on ``z_{t-1}``, no ``obs_stats``).

    Its state adds ``input`` (``[N, hidden]``): the ``x`` the next step's GRU reads."""

    obs_out: EmbedInput

    def __init__(self, *, stoch: int, classes: int, deter: int, hidden: int, embed_size: int, start: int,
                 unimix: float) -> None:
        super().__init__(stoch=stoch, classes=classes, deter=deter, hidden=hidden, action_size=0,
                         posterior_step_size=deter, embed_size=embed_size, unimix=unimix)
        del self.img_in, self.obs_stats  # the GRU reads the embedding; there is no posterior
        self.obs_out = EmbedInput(embed_size, hidden, start)

    def initial(self, batch_size: int) -> State:
        """The learned initial state plus the GRU input of a zero embedding (no previous frame)."""
        deter = torch.tanh(self.initial_deter).unsqueeze(0)
        logit = self.prior_logits(deter)
        state = {"deter": deter, "stoch": mode_one_hot(logit), "logit": logit, "input": self.obs_out.blank(deter)}
        return expand_state(state, batch_size)

    def prior_step(self, prev_input: Tensor, prev_deter: Tensor, noise: Tensor | None = None) -> State:
        """``h'_t = GRU(h'_{t-1}, x)``, ``z_t ~ p(z_t | h'_t)`` (straight-through; ``noise``: its
        :meth:`latent_noise`, drawn here if None): ``deter``, ``stoch``, ``logit``."""
        deter = self.gru(prev_input, prev_deter)
        logit, probs = self._distribution(self.img_stats, self.img_out(deter))
        return {"deter": deter, "stoch": straight_through(probs, noise), "logit": logit}

    def img_step(self, prev: State, prev_action: Tensor | None = None, noise: Tensor | None = None) -> State:
        """One imagined step: the GRU reads a zero embedding (the reference's ``last_embed_free`` of
        an imagined state is zeros)."""
        blank = self.obs_out.blank(prev["deter"]).expand(prev["deter"].shape[0], -1)
        return self.prior_step(blank, prev["deter"], noise)


class Attention(nn.Module):
    """Iso-Dream's attention over imagined action-free futures (reference ``networks.Attention``,
    CARLA's ``rollout_policy``): ``q = W_q x``, ``k = W_k f``, ``v = W_v f`` (width ``factor x
    features``), ``o = W_o softmax(q k^T / sqrt(width)) v + x`` for the action-branch feature ``x``
    ``[..., F]`` and the window of free features ``f`` ``[..., W, F_free]`` (the reference's are of
    one size; here ``F_free`` may differ). Any leading shape. PyTorch's default ``nn.Linear``
    initialisation and biases, as the reference (DreamerV3 has no such layer)."""

    def __init__(self, features: int, free_features: int, factor: int) -> None:
        super().__init__()
        width = factor * features
        self.query, self.key = nn.Linear(features, width), nn.Linear(free_features, width)
        self.value, self.out = nn.Linear(free_features, width), nn.Linear(width, features)

    def forward(self, action: Tensor, free: Tensor) -> Tensor:
        """``[..., F]``, ``[..., W, F_free]`` -> ``[..., F]`` (one query per state; PyTorch's
        attention scales by ``1 / sqrt(width)``, the query's width)."""
        attended = F.scaled_dot_product_attention(self.query(action).unsqueeze(-2), self.key(free), self.value(free))
        return self.out(attended.squeeze(-2)) + action
