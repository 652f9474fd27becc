"""``agent.compile``: ``torch.compile`` the networks the time loops call (``--compile`` in ``csdream bench``).

Compiled in place with :meth:`torch.nn.Module.compile`, so parameter names, ``state_dict`` and
checkpoints are those of the eager modules: a run trained with ``agent.compile: true`` resumes or
is probed without it. The units compiled are the ones that repeat inside the observe and imagine
loops (the LayerNorm GRU cells, the Linear+LayerNorm+SiLU blocks and MLPs, the heads' trunks) and the image
encoder/decoder; the loops themselves stay Python (64 observe steps or 15 imagination steps
unrolled into one graph would take minutes to compile and recompile for every sequence length).
Dynamo's default shape policy applies: a second batch size (acting with 1 environment, observing
``batch_size`` sequences, imagining from ``batch_size * batch_length`` states) recompiles once with
dynamic shapes.

Measured on the 2-core CPU this project targets (``csdream bench --preset walker_run_clean
--compile``, alternating with eager runs): no gain (8.36 s against 8.21 s per csrssm train step,
+0.6 GiB peak memory, ~50 s of compiling in the first steps): the step is matmul-bound there and
the elementwise work it fuses is small. It is meant for GPUs, where the per-step kernels are
launch-bound; off by default.
"""

from __future__ import annotations

import torch
from torch import nn

from ..world_models.blocks import MLP, ConvDecoder, ConvEncoder, DenseNormAct, LayerNormGRUCell
from ..world_models.branch import PosteriorTrunk

#: the module types compiled (a world model from a plugin gets its instances of these compiled too)
COMPILED_TYPES: tuple[type[nn.Module], ...] = (
    LayerNormGRUCell, MLP, DenseNormAct, PosteriorTrunk, ConvEncoder, ConvDecoder,
)


def compile_networks(*networks: nn.Module) -> list[str]:
    """Compile, in place, every outermost submodule of ``networks`` of a :data:`COMPILED_TYPES` type.

    Returns:
        the compiled modules' qualified names (``"0.s_branch.gru"``: network index, then path).
    """
    # Instances of one class share a code object, and Dynamo's cache per code object is 8 graphs
    # by default: room for every instance x grad mode (frozen in the behaviour update) x shape.
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
    compiled: list[str] = []
    for index, network in enumerate(networks):
        inside: list[str] = []
        for name, module in network.named_modules():
            if any(name.startswith(prefix + ".") for prefix in inside):
                continue  # already inside a compiled module
            if isinstance(module, COMPILED_TYPES):
                module.compile()
                inside.append(name)
                compiled.append(f"{index}.{name}" if name else str(index))
    return compiled
