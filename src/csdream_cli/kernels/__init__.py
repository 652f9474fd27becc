"""Performance kernels behind small functions the model code calls; each is exact (the same values
and gradients as the plain PyTorch it replaces, tested in ``tests/test_blocks.py`` and
``tests/test_sequence_grads.py``), so the model modules read without them:

* :func:`norm_silu`: ``SiLU(LayerNorm(x))`` keeping only ``x`` for backward;
* :func:`norm_gru_gates`: LayerNorm + the v1 GRU gates keeping only the Linear's output;
* :class:`RecomputedConvInputs`: a conv stack keeps one activation per stage;
* :func:`linear` and :class:`SequenceWeightGradients`: an observe loop's per-step linears on
  oneDNN-packed weights, with each weight's gradient summed over the sequence in one product.
"""

from .gru_gates import norm_gru_gates
from .norm_silu import norm_silu
from .recompute import RecomputedConvInputs
from .sequence_grads import SequenceWeightGradients, linear

__all__ = ["RecomputedConvInputs", "SequenceWeightGradients", "linear", "norm_gru_gates", "norm_silu"]
