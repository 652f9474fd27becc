"""lambda-returns and DreamerV3's percentile return normaliser (v1 ``VFunction.score``,
``jaxutils.Moments(impl='perc_ema')``)."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def lambda_returns(reward: Tensor, value: Tensor, cont: Tensor, discount: float, lam: float) -> Tensor:
    """TD(lambda) returns over an imagined trajectory, time-major.

    ``R_t = r_{t+1} + gamma c_{t+1} ((1 - lambda) v_{t+1} + lambda R_{t+1})`` with ``R_H = v_H``.

    Args:
        reward: ``[H, N]``, ``reward[t]`` is predicted for trajectory state ``t + 1``.
        value: ``[H + 1, N]`` critic values of the trajectory states.
        cont: ``[H + 1, N]`` continuation flags of the trajectory states (``cont[0]`` unused).

    Returns:
        ``[H, N]`` returns ``R_0 .. R_{H-1}``.
    """
    reward, value, cont = reward.float(), value.float(), cont.float()
    disc = cont[1:] * discount
    interm = reward + disc * value[1:] * (1.0 - lam)
    returns = [value[-1]]
    for t in reversed(range(reward.shape[0])):
        returns.append(interm[t] + disc[t] * lam * returns[-1])
    return torch.stack(returns[::-1][:-1])


def discount_weights(cont: Tensor, discount: float) -> Tensor:
    """v1 trajectory weights ``cumprod(gamma * cont) / gamma`` (``[H + 1, N]``): 1 for the start
    state (if not terminal), then the discounted probability of still being in the episode."""
    return torch.cumprod(discount * cont.float(), 0) / discount


class ReturnNormalizer(nn.Module):
    """EMA of the ``low``/``high`` percentiles of the returns, no debiasing (EMA starts at 0).

    ``offset = EMA(P_low)``, ``scale = max(1 / limit, EMA(P_high) - EMA(P_low))``; the actor's
    advantage is ``(R - offset) / scale - (v - offset) / scale``. Non-finite percentiles leave
    the EMA unchanged (the update they came from is skipped anyway).
    """

    low: Tensor
    high: Tensor
    quantiles: Tensor

    def __init__(self, decay: float = 0.99, limit: float = 1.0, low: float = 5.0, high: float = 95.0) -> None:
        super().__init__()
        self.decay, self.limit = decay, limit
        self.register_buffer("quantiles", torch.tensor([low / 100.0, high / 100.0]), persistent=False)
        self.register_buffer("low", torch.zeros(()))
        self.register_buffer("high", torch.zeros(()))

    @torch.no_grad()
    def update(self, returns: Tensor) -> None:
        """Move the EMAs toward the percentiles of ``returns`` (all elements together)."""
        lo, hi = torch.quantile(returns.detach().float().flatten(), self.quantiles)
        finite = torch.isfinite(lo) & torch.isfinite(hi)
        d = self.decay
        self.low.copy_(torch.where(finite, d * self.low + (1 - d) * lo, self.low))
        self.high.copy_(torch.where(finite, d * self.high + (1 - d) * hi, self.high))

    def stats(self) -> tuple[Tensor, Tensor]:
        """``(offset, scale)``."""
        scale = torch.clamp(self.high - self.low, min=1.0 / self.limit)
        return self.low.clone(), scale

    def forward(self, returns: Tensor) -> tuple[Tensor, Tensor]:
        """Update with ``returns``, then return ``(offset, scale)`` (v1 order)."""
        self.update(returns)
        return self.stats()
