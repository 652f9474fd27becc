"""The agent's optimiser steps: Adam steps skipped on the device where a value is not finite, and
the world model's auxiliary parameter groups (:class:`~csdream_cli.world_models.base.AuxiliaryUpdate`).

Every update here queues its work without a host sync: whether a step is taken is decided on the
device (:func:`step_unless_skipped`), and its metrics stay tensors until the agent reads them all
at once, so a whole train step can be captured as one CUDA graph (``agent.cuda_graph``).
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Callable, Iterable, Iterator, Sequence

import torch
from torch import Tensor, nn

from ..errors import PluginError
from ..world_models.base import AuxiliaryUpdate, Batch
from ..world_models.branch import State

_GROUP_NAME = re.compile(r"[a-z][a-z0-9_]*")


@contextlib.contextmanager
def frozen_parameters(params: Iterable[nn.Parameter]) -> Iterator[None]:
    """Set ``requires_grad=False`` on ``params`` for the duration (graphs built inside never reach
    them); restore afterwards."""
    trainable = [p for p in params if p.requires_grad]
    for p in trainable:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in trainable:
            p.requires_grad_(True)


def frozen(*modules: nn.Module) -> contextlib.AbstractContextManager[None]:
    """:func:`frozen_parameters` of every parameter of ``modules``."""
    return frozen_parameters(p for m in modules for p in m.parameters())


def adam(params: Iterable[nn.Parameter], lr: float, eps: float, capturable: bool = False) -> torch.optim.Adam:
    """Adam (betas 0.9/0.999, as optax's ``scale_by_adam``); the fused kernel -- one pass over
    each parameter -- where the device supports it. ``capturable``: steppable inside a CUDA graph."""
    param_list = list(params)
    try:
        return torch.optim.Adam(param_list, lr=lr, eps=eps, fused=True, capturable=capturable)
    except RuntimeError:
        return torch.optim.Adam(param_list, lr=lr, eps=eps, capturable=capturable)


def scalars(values: Iterable[Tensor]) -> list[Tensor]:
    """Each value as a detached float32 0-d tensor."""
    return [v.detach().float().reshape(()) for v in values]


def to_floats(metrics: dict[str, Tensor]) -> dict[str, float]:
    """Detached 0-d tensors -> python floats with one device sync."""
    if not metrics:
        return {}
    return dict(zip(metrics.keys(), torch.stack(scalars(metrics.values())).tolist()))


def first_nonfinite(metrics: dict[str, float], names: list[str]) -> str | None:
    """The first of ``names`` whose value in ``metrics`` is not finite, else None."""
    return next((name for name in names if not math.isfinite(metrics[name])), None)


def all_finite(values: Iterable[Tensor], device: torch.device) -> Tensor:
    """0-d bool tensor on ``device``: every value is finite (true for none); no sync."""
    values = scalars(values)
    if not values:
        return torch.ones((), dtype=torch.bool, device=device)
    return torch.isfinite(torch.stack(values)).all()


def step_unless_skipped(optimizer: torch.optim.Optimizer, ok: Tensor) -> None:
    """``optimizer.step()`` where ``ok`` (0-d bool) is true; where it is false, parameters and Adam
    state (moments and step count) stay as they were.

    The decision is taken on the device: the fused Adam kernel reads ``found_inf`` (the hook
    ``torch.amp.GradScaler`` uses) and returns before touching anything, and ``_fused_adam``
    takes the step count back. No host sync, so a whole train step can be queued ahead of the
    GPU or captured as one CUDA graph. An optimiser without that kernel syncs once instead.
    """
    if optimizer.defaults.get("fused") and ok.device.type in ("cpu", "cuda"):
        optimizer.found_inf = (~ok).float()  # type: ignore[attr-defined]
        try:
            optimizer.step()
        finally:
            del optimizer.found_inf  # type: ignore[attr-defined]
    elif bool(ok):
        optimizer.step()


def optimize(
    name: str, loss: Tensor, finite: Tensor, optimizer: torch.optim.Optimizer, params: list[nn.Parameter], clip: float,
    clip_groups: Sequence[tuple[str, Sequence[nn.Parameter]]] = (),
) -> dict[str, Tensor]:
    """Backward, clip ``params`` to global norm ``clip``, and step unless ``finite`` (the loss
    values) or the gradient norm is not finite (decided on the device, see
    :func:`step_unless_skipped`); returns ``{name/grad_norm: norm}``.

    With ``clip_groups`` (``(group, parameters)`` pairs covering ``params``), each group is clipped
    to ``clip`` on its own; ``name/grad_norm`` is then the norm over all of them (before clipping)
    and ``name/grad_norm_<group>`` each group's."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    metrics: dict[str, Tensor] = {}
    if clip_groups:
        norms = [torch.nn.utils.clip_grad_norm_(list(group), clip) for _, group in clip_groups]
        norm = torch.linalg.vector_norm(torch.stack(norms))
        metrics.update({f"{name}/grad_norm_{group}": n.detach() for (group, _), n in zip(clip_groups, norms)})
    else:
        norm = torch.nn.utils.clip_grad_norm_(params, clip)
    ok = finite & torch.isfinite(norm)
    step_unless_skipped(optimizer, ok)
    optimizer.zero_grad(set_to_none=True)
    return {f"{name}/grad_norm": norm.detach(), **metrics}


def checked_clip_groups(groups: Iterable[tuple[str, Sequence[nn.Parameter]]],
                        params: list[nn.Parameter]) -> list[tuple[str, list[nn.Parameter]]]:
    """A world model's :meth:`~csdream_cli.world_models.base.WorldModel.gradient_clip_groups`,
    checked: valid distinct names, and together exactly ``params`` (its main parameters), each
    once; else a :class:`~csdream_cli.errors.PluginError` naming the problem."""
    checked = [(name, list(group)) for name, group in groups]
    if not checked:
        return []
    wanted = {id(p) for p in params}
    seen: dict[int, str] = {}
    for name, group in checked:
        if not _GROUP_NAME.fullmatch(name) or sum(other == name for other, _ in checked) > 1:
            raise PluginError(f"gradient clip group '{name}' of the world model needs a unique name of "
                              "lower-case letters, digits and underscores")
        for param in group:
            if id(param) not in wanted:
                raise PluginError(f"gradient clip group '{name}' has a parameter outside the world model's main "
                                  "update (an auxiliary group's, or not the model's)")
            if id(param) in seen:
                raise PluginError(f"gradient clip groups '{seen[id(param)]}' and '{name}' share a parameter")
            seen[id(param)] = name
    if len(seen) != len(wanted):
        raise PluginError(f"the world model's gradient clip groups leave {len(wanted) - len(seen)} of its main "
                          "parameters out; every one must be in a group")
    return checked


class AuxiliaryOptimizer:
    """One :class:`~csdream_cli.world_models.base.AuxiliaryUpdate` of a world model with its Adam.

    Args:
        update: the group as the world model declared it.
        world_model: the model it belongs to (every other parameter of it is frozen while the
            group's loss runs).
        capturable: build Adam ``capturable`` (``agent.cuda_graph``).
    """

    def __init__(self, update: AuxiliaryUpdate, world_model: nn.Module, capturable: bool) -> None:
        self.update = update
        self.parameters = list(update.parameters)
        mine = {id(p) for p in self.parameters}
        #: the world model's parameters outside the group
        self.others = [p for p in world_model.parameters() if id(p) not in mine]
        self.optimizer = adam(self.parameters, update.lr, update.eps, capturable)
        self.prefix = f"wm_{update.name}"
        #: the names of the metrics that gate its steps, as the last update reported them
        self.metric_names: list[str] = []

    def run(self, batch: Batch, context: State | None,
            autocast: Callable[[], contextlib.AbstractContextManager]) -> dict[str, Tensor]:
        """The group's ``iterations`` optimiser steps on ``batch`` (``context``: see
        :class:`~csdream_cli.world_models.base.AuxiliaryUpdate`); its metrics ``wm_<name>/...``
        averaged over the steps."""
        spec = self.update
        totals: dict[str, Tensor] = {}
        for _ in range(spec.iterations):
            with autocast(), frozen_parameters(self.others):
                loss, values = spec.loss(batch, context)
            metrics = {f"{self.prefix}/loss": loss.detach()}
            metrics.update({f"{self.prefix}/{key}": value.detach() for key, value in values.items()})
            finite = all_finite(metrics.values(), loss.device)
            metrics.update(optimize(self.prefix, loss, finite, self.optimizer, self.parameters, spec.grad_clip))
            totals = metrics if not totals else {key: totals[key] + value for key, value in metrics.items()}
        self.metric_names = list(totals)
        if spec.iterations == 1:
            return totals
        return {key: value / spec.iterations for key, value in totals.items()}


def auxiliary_optimizers(world_model: nn.Module, updates: Iterable[AuxiliaryUpdate],
                         capturable: bool) -> list[AuxiliaryOptimizer]:
    """One :class:`AuxiliaryOptimizer` per declared group; a group with a parameter that is not
    the model's, or shares one with another group, or a name used twice, is a
    :class:`~csdream_cli.errors.PluginError`."""
    own = {id(p) for p in world_model.parameters()}
    seen: dict[int, str] = {}
    groups: list[AuxiliaryOptimizer] = []
    for update in updates:
        if any(group.update.name == update.name for group in groups):
            raise PluginError(f"the world model declares two auxiliary updates named '{update.name}'")
        for param in update.parameters:
            if id(param) not in own:
                raise PluginError(f"auxiliary update '{update.name}' has a parameter that is not the world model's")
            if id(param) in seen:
                raise PluginError(f"auxiliary updates '{seen[id(param)]}' and '{update.name}' share a parameter")
            seen[id(param)] = update.name
        groups.append(AuxiliaryOptimizer(update, world_model, capturable))
    return groups
