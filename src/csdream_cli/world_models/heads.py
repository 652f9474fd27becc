"""Prediction heads: an MLP trunk plus a distribution layer (DreamerV3 v1 ``nets.MLP`` + ``Dist``).

* :class:`TwoHotHead` -- reward ``p(r_t | h^s_t, s_t)`` and critic ``V(h^s_t, s_t)``: 255 bins in
  symlog space, output layer initialised to zero (v1 ``outscale 0.0``).
* :class:`BernoulliHead` -- continuation ``p(x_t | h^s_t, s_t)`` (v1 ``outscale 1.0``).
"""

from __future__ import annotations

from torch import Tensor, nn

from .blocks import MLP, output_linear
from .distributions import Bernoulli, TwoHot

#: Number of two-hot bins of DreamerV3 (reward and critic).
TWO_HOT_BINS = 255


class TwoHotHead(nn.Module):
    """MLP -> ``bins`` logits -> :class:`TwoHot` (zero-initialised output layer by default)."""

    def __init__(
        self, in_features: int, units: int, layers: int, bins: int = TWO_HOT_BINS, outscale: float = 0.0
    ) -> None:
        super().__init__()
        self.trunk = MLP(in_features, units, layers)
        self.out = output_linear(self.trunk.out_features, bins, outscale)

    def forward(self, features: Tensor) -> TwoHot:
        return TwoHot(self.out(self.trunk(features)))


class BernoulliHead(nn.Module):
    """MLP -> one logit -> :class:`Bernoulli`."""

    def __init__(self, in_features: int, units: int, layers: int, outscale: float = 1.0) -> None:
        super().__init__()
        self.trunk = MLP(in_features, units, layers)
        self.out = output_linear(self.trunk.out_features, 1, outscale)

    def forward(self, features: Tensor) -> Bernoulli:
        return Bernoulli(self.out(self.trunk(features)).squeeze(-1))
