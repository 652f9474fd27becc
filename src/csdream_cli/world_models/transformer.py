"""The causal transformer over time of the transformer state-space models (``tssm``, ``cstssm``).

TransDreamer's TSSM (Chen et al. 2022, public code ``changchencc/TransDreamer``,
``model/transformer.py`` and ``model/modules_transformer.py``) replaces the RSSM's GRU by a causal
transformer: ``h_t = f(z_{<t}, a_{<t})``. A :class:`TransformerStream` is one such stream (TSSM has
one; CsTSSM, paper Appendix E.7, has two: ``h^s`` from past ``(s, a)`` and ``h^c`` from past ``c``
only): the token of step ``t`` embeds ``[z_{t-1}, a_{t-1}]`` (a learned initial latent and a zero
action where ``is_first``), each attention layer reads the tokens of the last ``context`` steps of
the same episode, and ``p(z_t | h_t)`` is an MLP head.

What is TransDreamer's and what changed (values from ``config_files/configs_atari.py``):

* pre-LayerNorm blocks (``pre_lnorm: True``), ``num_heads: 8`` with ``d_inner: 64`` per head
  (here ``width / heads``: 64 at width 512), ``n_layers: 6``, causal self-attention
  (``_generate_square_subsequent_mask``); attention by
  :func:`torch.nn.functional.scaled_dot_product_attention`, ``is_causal=True`` where a sequence has
  no episode start after its first step (on the CPU), a boolean mask (causal, same episode, window)
  elsewhere.
* context: TransDreamer imagines and acts from the last ``batch_length - 1 = 49`` states
  (``imagine_ahead(..., sample_len=batch_length-1)``, ``policy(context_len=49)``), i.e. all that a
  training sequence shows the prior; csdream's sequences are 64 steps, so ``context: 64``. Each
  layer attends to the tokens of the last ``context`` steps (sliding-window attention; over a
  training sequence of at most ``context`` steps, plain causal attention): the keys and values of
  the past steps are cached in the state (the last ``context - 1`` tokens' of every layer), so a
  step costs one token, not the window. A cached key of layer ``l > 1`` carries what its own step
  attended to, so the prior at t can reach ``layers x (context - 1)`` steps back (TransDreamer
  re-runs its window at every step: exactly 49) -- the same in training, acting and imagination.
  The cache is what a state costs: ``2 x (context - 1) x layers x width`` numbers per state (1.5 MiB
  in fp32 at the defaults, 1.6 GB for the 1024 imagination starts of a 16 x 64 batch).
* positional encoding: TransDreamer adds the sinusoidal table of positions ``0..T-1`` of its window
  to the tokens. Cached keys cannot be re-numbered as the window slides, so here the same
  frequencies (``1 / 10000^(2i/d)``) rotate queries and keys (rotary encoding): attention depends on
  the distance between steps only, never on where a training sequence started.
* DreamerV3 machinery instead of TransDreamer's: LayerNorm eps 1e-3 and SiLU (TransDreamer: ReLU
  feed-forward of 1024 units, ELU token embedding); feed-forward ``2 x width``; no dropout
  (TransDreamer: 0.1; a step must draw no random numbers of its own); a final LayerNorm, and
  ``h_t`` is the last layer's output (TransDreamer's ``deter_type: concat_o`` concatenates all six
  layers' outputs); discrete latents with unimix and straight-through samples.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from . import branch
from .blocks import DenseNormAct, LayerNorm, init_normal_fan_avg_, output_linear
from .branch import State, clip_action, expand_state
from .distributions import unimix_probs
from .plugins.transformer_fields import width_problem as width_problem  # torch-free, re-exported here

#: base of the rotary frequencies (TransDreamer's sinusoidal ``PositionalEmbedding``: 10000)
ROPE_BASE = 10000.0
#: feed-forward units per model unit
FF_MULT = 2
#: the keys of a stream's state (a CsTSSM prefixes its c-stream's)
STREAM_KEYS = ("deter", "stoch", "logit", "keys", "values", "valid")


def rope_tables(positions: Tensor, head_dim: int) -> tuple[Tensor, Tensor]:
    """``(cos, sin)`` ``[P, head_dim / 2]`` of the rotary angles ``p / 10000^(2i / head_dim)``."""
    inv_freq = ROPE_BASE ** (-torch.arange(0, head_dim, 2, device=positions.device, dtype=torch.float32) / head_dim)
    angles = positions.float()[:, None] * inv_freq[None]
    return angles.cos(), angles.sin()


def rotate(x: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """Rotary encoding of ``x`` ``[..., P, head_dim]`` (half-split pairs) by the angles of ``cos``/``sin``."""
    a, b = x.float().chunk(2, -1)
    return torch.cat([a * cos - b * sin, b * cos + a * sin], -1).to(x.dtype)


class CausalBlock(nn.Module):
    """A pre-LayerNorm transformer block: ``x + Attn(LN(x))``, then ``x + FF(LN(x))``."""

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, width // heads
        self.attn_norm = LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width, bias=False)
        self.attn_out = nn.Linear(width, width, bias=False)
        self.ff_norm = LayerNorm(width)
        self.ff_in = nn.Linear(width, FF_MULT * width, bias=False)
        self.ff_out = nn.Linear(FF_MULT * width, width, bias=False)
        for layer in (self.qkv, self.attn_out, self.ff_in, self.ff_out):
            init_normal_fan_avg_(layer.weight)

    def _heads(self, x: Tensor) -> Tensor:
        return x.unflatten(-1, (self.heads, self.head_dim)).transpose(1, 2)  # [B, H, P, dh]

    def forward(
        self, x: Tensor, past: tuple[Tensor, Tensor] | None, rope: tuple[Tensor, Tensor, Tensor, Tensor],
        mask: Tensor | None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``x`` ``[B, T, D]`` attending to the ``past`` keys/values ``[B, P, D]`` and to itself
        (``mask`` ``[B, 1, T, P + T]``, True = attend; None: causal, no past). Returns the new
        ``x`` and its keys (before rotation) and values ``[B, T, D]``."""
        q, k, v = self.qkv(self.attn_norm(x)).chunk(3, -1)
        keys, values = (k, v) if past is None else (torch.cat([past[0].to(k.dtype), k], 1),
                                                    torch.cat([past[1].to(v.dtype), v], 1))
        cos_q, sin_q, cos_k, sin_k = rope
        qh, kh = rotate(self._heads(q), cos_q, sin_q), rotate(self._heads(keys), cos_k, sin_k)
        attended = F.scaled_dot_product_attention(
            qh, kh, self._heads(values), attn_mask=mask, is_causal=mask is None
        )
        x = x + self.attn_out(attended.transpose(1, 2).flatten(-2))
        x = x + self.ff_out(F.silu(self.ff_in(self.ff_norm(x))))
        return x, k, v


class CausalTransformer(nn.Module):
    """``layers`` :class:`CausalBlock` s and a final LayerNorm over a sequence of tokens."""

    def __init__(self, width: int, layers: int, heads: int) -> None:
        super().__init__()
        self.width, self.heads = width, heads
        self.blocks = nn.ModuleList(CausalBlock(width, heads) for _ in range(layers))
        self.norm = LayerNorm(width)

    def forward(
        self, x: Tensor, past: tuple[Tensor, Tensor] | None = None, mask: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Tokens ``x`` ``[B, T, D]`` at positions ``0..T-1`` after ``past`` keys and values
        ``[B, P, L, D]`` (per layer, positions ``-P..-1``). Returns ``h`` ``[B, T, D]`` and the
        tokens' keys and values ``[B, T, L, D]`` (what a cache keeps)."""
        steps, before = x.shape[1], 0 if past is None else past[0].shape[1]
        head_dim = self.width // self.heads
        cos_k, sin_k = rope_tables(torch.arange(-before, steps, device=x.device), head_dim)
        rope = (cos_k[before:], sin_k[before:], cos_k, sin_k)
        keys, values = [], []
        for i, block in enumerate(self.blocks):
            layer_past = None if past is None else (past[0][:, :, i], past[1][:, :, i])
            x, k, v = block(x, layer_past, rope, mask)
            keys.append(k)
            values.append(v)
        return self.norm(x), torch.stack(keys, 2), torch.stack(values, 2)


def attention_mask(is_first: Tensor, past_valid: Tensor | None, context: int) -> Tensor | None:
    """Which tokens each of ``T`` new tokens attends to, ``[B, 1, T, P + T]`` (True = attend):
    itself and the earlier tokens of its episode (``is_first`` ``[B, T]`` starts one) within the
    last ``context`` steps, including the valid ``past_valid`` ``[B, P]`` slots (positions
    ``-P..-1``) before the sequence's first episode start. None where that is plain causal
    attention (no past, ``T <= context``, no episode start after step 0; read on the CPU only)."""
    steps = is_first.shape[1]
    if past_valid is None and steps <= context and branch.host_reads_are_free(is_first.device):
        if not bool(is_first[:, 1:].any()):
            return None
    segment = is_first.long().cumsum(1)  # [B, T]
    position = torch.arange(steps, device=is_first.device)
    distance = position[:, None] - position[None, :]
    new = (distance >= 0) & (distance < context)
    new = new[None] & (segment[:, :, None] == segment[:, None, :])
    if past_valid is None:
        return new[:, None]
    before = past_valid.shape[1]
    past_distance = position[:, None] + before - torch.arange(before, device=is_first.device)[None]
    past = (past_distance < context)[None] & past_valid[:, None, :] & (segment == 0)[:, :, None]
    return torch.cat([past, new], -1)[:, None]


class LatentHead(nn.Module):
    """``Linear + LayerNorm + SiLU`` then the logits of ``stoch`` categoricals of ``classes`` (v1
    ``img_out``/``img_stats`` and ``obs_out``/``obs_stats``), unimixed."""

    def __init__(self, in_features: int, hidden: int, stoch: int, classes: int, unimix: float) -> None:
        super().__init__()
        self.stoch, self.classes, self.unimix = stoch, classes, unimix
        self.trunk = DenseNormAct(in_features, hidden)
        self.stats = output_linear(hidden, stoch * classes, 1.0)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(log-probs, probs, hidden features)``; the first two ``[..., stoch, classes]``."""
        hidden = self.trunk(x)
        raw = self.stats(hidden).unflatten(-1, (self.stoch, self.classes))
        probs = unimix_probs(raw, self.unimix)
        return torch.log(probs), probs, hidden


class TransformerStream(nn.Module):
    """One TSSM stream: tokens ``[z_{t-1}, a_{t-1}]``, :class:`CausalTransformer` ``h_t`` and the
    prior ``p(z_t | h_t)`` (module docstring); ``action_size=0`` for a stream that never reads an
    action (CsTSSM's ``h^c``).

    Its state (:data:`STREAM_KEYS`): ``deter`` ``h_t`` ``[N, width]``, ``stoch``/``logit`` ``z_t``
    ``[N, stoch, classes]``, and the KV cache of the tokens of the last ``context - 1`` steps,
    ``keys``/``values`` ``[N, context - 1, layers, width]`` with ``valid`` ``[N, context - 1]``
    (False before the episode's start): the same keys and shapes at every step.
    """

    def __init__(
        self, *, stoch: int, classes: int, deter: int, hidden: int, action_size: int, layers: int, heads: int,
        context: int, unimix: float,
    ) -> None:
        super().__init__()
        self.stoch, self.classes, self.deter = stoch, classes, deter
        self.action_size, self.context, self.layers = action_size, context, layers
        self.latent_size = stoch * classes
        self.token = DenseNormAct(self.latent_size + action_size, deter)
        self.transformer = CausalTransformer(deter, layers, heads)
        self.prior_head = LatentHead(deter, hidden, stoch, classes, unimix)
        #: the latent a reset puts before an episode's first step (learned, as v1's initial state)
        self.initial_logit = nn.Parameter(torch.zeros(stoch, classes))

    @property
    def feature_size(self) -> int:
        """Width of ``[h, flatten(z)]``."""
        return self.deter + self.latent_size

    def initial_stoch(self) -> Tensor:
        """The learned latent ``[stoch, classes]`` before an episode's first step (its probabilities)."""
        return torch.softmax(self.initial_logit, -1)

    def initial(self, batch_size: int) -> State:
        """The state of fresh environments: the learned initial latent and an empty cache."""
        logit = torch.log_softmax(self.initial_logit, -1).unsqueeze(0)
        deter = logit.new_zeros(1, self.deter)
        cache = logit.new_zeros(1, self.context - 1, self.layers, self.deter)
        valid = torch.zeros(1, self.context - 1, dtype=torch.bool, device=logit.device)
        state = {"deter": deter, "stoch": logit.exp(), "logit": logit, "keys": cache, "values": cache, "valid": valid}
        return expand_state(state, batch_size)

    def prior(self, deter: Tensor) -> tuple[Tensor, Tensor]:
        """``p(z_t | h_t)``: ``(log-probs, probs)`` for any leading shape."""
        logit, probs, _ = self.prior_head(deter)
        return logit, probs

    def tokens(self, prev_stoch: Tensor, prev_action: Tensor | None, is_first: Tensor | None) -> Tensor:
        """The tokens ``[..., width]`` of ``[z_{t-1}, clip(a_{t-1})]`` with the initial latent and a zero
        action where ``is_first``."""
        if is_first is not None:
            first = is_first.bool()[..., None, None]
            prev_stoch = torch.where(first, self.initial_stoch().to(prev_stoch.dtype), prev_stoch)
        x = prev_stoch.flatten(-2)
        if self.action_size:
            assert prev_action is not None, "this stream's tokens read the previous action"
            action = clip_action(prev_action)
            if is_first is not None:
                action = action * (~is_first.bool()).unsqueeze(-1).to(action.dtype)
            x = torch.cat([x, action.to(x.dtype)], -1)
        return self.token(x)

    def observe(
        self, stoch: Tensor, action: Tensor | None, is_first: Tensor, state: State | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``h_t`` ``[B, T, width]`` of a posterior sample sequence ``stoch`` ``[B, T, stoch, classes]``
        (step ``t``'s token reads ``z_{t-1}``: ``state``'s ``stoch`` at ``t = 0``, the initial latent
        by default) and the tokens' keys and values ``[B, T, layers, width]``; one pass over the
        sequence."""
        before = self.initial_stoch().expand(stoch.shape[0], -1, -1) if state is None else state["stoch"]
        prev = torch.cat([before[:, None].to(stoch.dtype), stoch[:, :-1]], 1)
        tokens = self.tokens(prev, action, is_first)
        past = None if state is None else (state["keys"], state["values"])
        mask = attention_mask(is_first.bool(), None if state is None else state["valid"], self.context)
        return self.transformer(tokens, past, mask)

    def step(self, state: State, action: Tensor | None, is_first: Tensor | None) -> State:
        """``h_t`` and the cache after one step from ``state`` (``z_{t-1}`` its ``stoch``):
        ``deter``, ``keys``, ``values``, ``valid``; the cache is emptied where ``is_first``."""
        valid = state["valid"] if is_first is None else state["valid"] & ~is_first.bool()[:, None]
        token = self.tokens(state["stoch"][:, None], None if action is None else action[:, None],
                            None if is_first is None else is_first[:, None])
        mask = torch.cat([valid, torch.ones_like(valid[:, :1])], 1)[:, None, None]
        deter, keys, values = self.transformer(token, (state["keys"], state["values"]), mask)
        return {
            "deter": deter[:, 0],
            "keys": torch.cat([state["keys"][:, 1:].to(keys.dtype), keys], 1),
            "values": torch.cat([state["values"][:, 1:].to(values.dtype), values], 1),
            "valid": torch.cat([valid[:, 1:], torch.ones_like(valid[:, :1])], 1),
        }

    def start_cache(self, keys: Tensor, values: Tensor, is_first: Tensor) -> State:
        """The cache of every step of a sequence, ``[B*T, context - 1, ...]`` (row ``b * T + t``):
        the keys and values ``[B, T, layers, width]`` of steps ``t - context + 2 .. t`` of sequence
        ``b``, valid where they are of the same episode as step ``t`` (no later ``is_first``)."""
        steps = keys.shape[1]
        position = torch.arange(steps, device=keys.device)
        index = position[:, None] - (self.context - 2) + torch.arange(self.context - 1, device=keys.device)[None]
        clamped = index.clamp(min=0)
        segment = is_first.long().cumsum(1)  # [B, T]
        valid = (index >= 0)[None] & (segment[:, clamped] == segment[:, :, None])
        return {"keys": keys[:, clamped].flatten(0, 1), "values": values[:, clamped].flatten(0, 1),
                "valid": valid.flatten(0, 1)}
