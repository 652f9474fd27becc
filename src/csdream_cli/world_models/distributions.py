"""The distributions DreamerV3 (v1) uses, as plain functions and two tiny classes.

* Discrete latents: ``stoch`` categoricals with ``classes`` classes each, 1% uniform mixture on the
  logits (``unimix_logits``), straight-through samples ``sg(s) + p - sg(p)``
  (``straight_through``) and KL/entropy summed over the latents (``categorical_kl``).
* ``symlog``/``symexp`` squashing.
* :class:`TwoHot`: reward and critic distribution, 255 bins ``linspace(-20, 20)`` in symlog space,
  ``mean = symexp(sum p_i b_i)`` and the two-hot log-likelihood.
* :class:`Bernoulli`: the continuation flag.

Everything here computes in float32 (inputs are cast), so bf16 autocast never reaches a
log-probability, a KL or a two-hot target.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def symlog(x: Tensor) -> Tensor:
    """``sign(x) * log(1 + |x|)``."""
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: Tensor) -> Tensor:
    """``sign(x) * (exp(|x|) - 1)``, the inverse of :func:`symlog`."""
    return torch.sign(x) * torch.expm1(torch.abs(x))


# ---------------------------------------------------------------------------------------------
# Categorical latents (and the discrete actor)
# ---------------------------------------------------------------------------------------------


def unimix_probs(logits: Tensor, unimix: float) -> Tensor:
    """``(1 - unimix) * softmax(logits) + unimix / K`` over the last axis, in float32."""
    probs = torch.softmax(logits.float(), -1)
    if unimix <= 0.0:
        return probs
    return (probs * (1.0 - unimix)).add_(unimix / logits.shape[-1])


def unimix_logits(logits: Tensor, unimix: float) -> Tensor:
    """Mix ``unimix`` of a uniform distribution into ``softmax(logits)``; return the new log-probs.

    ``p = (1 - unimix) * softmax(logits) + unimix / K`` and ``logit = log p`` (DreamerV3 v1
    ``RSSM._stats`` and the one-hot actor). The result is normalised, so it is also a log-prob.
    """
    if unimix <= 0.0:
        return torch.log_softmax(logits.float(), -1)
    return torch.log(unimix_probs(logits, unimix))


def one_hot_noise(probs_shape: tuple[int, ...] | torch.Size, device: torch.device | str) -> Tensor:
    """The uniforms :func:`sample_one_hot` draws for categoricals of shape ``probs_shape`` (one per
    categorical, ``[..., 1]``): drawn ahead of a compiled step, they are the numbers an eager step
    would have drawn at that point of the random stream."""
    return torch.rand(*probs_shape[:-1], 1, device=device)


def sample_one_hot(probs: Tensor, uniform: Tensor | None = None) -> Tensor:
    """A one-hot sample of each categorical ``probs`` (last axis; no gradient); ``uniform``: the
    :func:`one_hot_noise` to use (drawn here if None)."""
    with torch.no_grad():
        probs = probs.float()
        # inverse-CDF sampling: one uniform per categorical (much faster on CPU than Gumbel noise)
        if uniform is None:
            uniform = one_hot_noise(probs.shape, probs.device)
        index = (probs.cumsum(-1) < uniform).sum(-1, keepdim=True).clamp_(max=probs.shape[-1] - 1)
        return torch.zeros_like(probs).scatter_(-1, index, 1.0)


def straight_through(probs: Tensor, uniform: Tensor | None = None) -> Tensor:
    """One-hot sample of ``probs`` with straight-through gradients ``sg(s) + p - sg(p)`` (v1
    ``OneHotDist.sample``); exactly one-hot when no gradient is being recorded. ``uniform``: as
    :func:`sample_one_hot`."""
    sample = sample_one_hot(probs, uniform)
    if not (probs.requires_grad and torch.is_grad_enabled()):
        return sample
    return sample + probs - probs.detach()


def mode_one_hot(logits: Tensor) -> Tensor:
    """The most likely class of each categorical, one-hot (no gradient)."""
    index = logits.argmax(-1, keepdim=True)
    return torch.zeros_like(logits, dtype=torch.float32).scatter_(-1, index, 1.0)


def categorical_kl(p_logits: Tensor, q_logits: Tensor) -> Tensor:
    """``KL[p || q]`` of independent categoricals, summed over the last two axes (latents, classes).

    Logits need not be normalised. Returns one value per leading index (e.g. ``[B, T]``).
    """
    p_log = torch.log_softmax(p_logits.float(), -1)
    q_log = torch.log_softmax(q_logits.float(), -1)
    return (p_log.exp() * (p_log - q_log)).sum((-2, -1))


def categorical_entropy(logits: Tensor) -> Tensor:
    """Entropy of independent categoricals, summed over the last two axes."""
    log_p = torch.log_softmax(logits.float(), -1)
    return -(log_p.exp() * log_p).sum((-2, -1))


def kl_balance(post_logits: Tensor, prior_logits: Tensor, free: float) -> tuple[Tensor, Tensor]:
    """DreamerV3 KL balancing with free bits, Eq. (10) of the paper (per branch).

    ``dyn = max(free, KL[sg(q) || p])`` trains the prior, ``rep = max(free, KL[q || sg(p)])``
    trains the posterior; the KL is summed over the latents of one time step before the clamp.
    Both have the same value, they differ only in where gradients go.

    Returns:
        ``(dyn, rep)``, each shaped like the leading axes of the logits.
    """
    dyn = categorical_kl(post_logits.detach(), prior_logits)
    rep = categorical_kl(post_logits, prior_logits.detach())
    return torch.clamp(dyn, min=free), torch.clamp(rep, min=free)


# ---------------------------------------------------------------------------------------------
# Reward / value and continuation
# ---------------------------------------------------------------------------------------------

_BINS_CACHE: dict[tuple[int, float, float, torch.device], Tensor] = {}


def symlog_bins(num: int, device: torch.device, low: float = -20.0, high: float = 20.0) -> Tensor:
    """``linspace(low, high, num)`` on ``device`` (cached): the two-hot bins in symlog space."""
    key = (num, low, high, torch.device(device))
    if key not in _BINS_CACHE:
        _BINS_CACHE[key] = torch.linspace(low, high, num, device=device)
    return _BINS_CACHE[key]


def two_hot(x: Tensor, bins: Tensor) -> Tensor:
    """Dense two-hot encoding of ``x`` (already in bin space) over evenly spaced ``bins``.

    The two neighbouring bins get weights that linearly interpolate ``x``; values outside the
    range put all weight on the edge bin (as DreamerV3 v1 ``DiscDist.log_prob``).
    """
    below, above, w_below, w_above = _two_hot_parts(x, bins)
    target = torch.zeros(*x.shape, bins.numel(), device=x.device, dtype=torch.float32)
    target.scatter_add_(-1, below.unsqueeze(-1), w_below.unsqueeze(-1))
    target.scatter_add_(-1, above.unsqueeze(-1), w_above.unsqueeze(-1))
    return target


def _two_hot_parts(x: Tensor, bins: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    low, high, num = bins[0], bins[-1], bins.numel()
    x = x.float().clamp(low, high)
    step = (high - low) / (num - 1)
    below = torch.floor((x - low) / step).long().clamp(0, num - 2)
    above = below + 1
    low_bin, high_bin = bins[below], bins[above]
    w_above = ((x - low_bin) / (high_bin - low_bin)).clamp(0.0, 1.0)
    return below, above, 1.0 - w_above, w_above


class TwoHot:
    """Categorical over evenly spaced bins in symlog space, read out as a real number.

    ``mean() = symexp(sum_i p_i b_i)``, ``mode() = symexp(b_argmax)``, and ``log_prob(y)`` is the
    cross-entropy of the logits against the two-hot encoding of ``symlog(y)`` (DreamerV3 v1
    ``DiscDist``, ``-20..20``, 255 bins).
    """

    def __init__(self, logits: Tensor, low: float = -20.0, high: float = 20.0) -> None:
        self.logits = logits.float()
        self.bins = symlog_bins(self.logits.shape[-1], self.logits.device, low, high)

    def mean(self) -> Tensor:
        probs = torch.softmax(self.logits, -1)
        return symexp((probs * self.bins).sum(-1))

    def mode(self) -> Tensor:
        return symexp(self.bins[self.logits.argmax(-1)])

    def log_prob(self, value: Tensor) -> Tensor:
        below, above, w_below, w_above = _two_hot_parts(symlog(value.float()), self.bins)
        log_p = torch.log_softmax(self.logits, -1)
        lp_below = log_p.gather(-1, below.unsqueeze(-1)).squeeze(-1)
        lp_above = log_p.gather(-1, above.unsqueeze(-1)).squeeze(-1)
        return w_below * lp_below + w_above * lp_above


class Bernoulli:
    """Bernoulli over ``{0, 1}`` from logits (the continuation flag)."""

    def __init__(self, logits: Tensor) -> None:
        self.logits = logits.float()

    def mean(self) -> Tensor:
        return torch.sigmoid(self.logits)

    def mode(self) -> Tensor:
        return (self.logits > 0).to(torch.float32)

    def log_prob(self, value: Tensor) -> Tensor:
        return -F.binary_cross_entropy_with_logits(self.logits, value.float(), reduction="none")
