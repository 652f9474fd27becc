"""The CsDreamer / DreamerV3 agent: world-model learning, behaviour learning and acting.

One :class:`Agent` owns a world model (any :class:`~csdream_cli.world_models.base.WorldModel`),
the actor, the critic and its slow copy, the return normaliser and one Adam per network
(world model: its config's ``lr``/``eps``/``grad_clip``; actor and critic: ``AgentConfig``).

Numerical faults: a non-finite loss or gradient norm skips that optimiser's step (parameters and
Adam state untouched) and is reported as ``metrics["nonfinite"] = "<name>"`` with
``metrics["skipped_update"] = 1.0``.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Iterable, Iterator
from typing import Any

import gymnasium
import torch
from torch import Tensor, nn

from ..errors import ConfigError
from ..world_models.base import Batch, WorldModel, action_spec
from ..world_models.branch import State
from .behavior import (
    Actor,
    ImagineStep,
    actor_objective,
    critic_loss,
    imagine_step,
    make_critic,
    update_slow_critic,
)
from .config import AgentConfig
from .cuda_graph import CapturedTrainStep
from .returns import ReturnNormalizer

Metrics = dict[str, Any]


@contextlib.contextmanager
def frozen(*modules: nn.Module) -> Iterator[None]:
    """Set ``requires_grad=False`` on the modules' parameters for the duration (graphs built
    inside never reach them); restore afterwards."""
    params = [p for m in modules for p in m.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def _adam(params: Iterable[nn.Parameter], lr: float, eps: float, capturable: bool = False) -> torch.optim.Adam:
    """Adam (betas 0.9/0.999, as optax's ``scale_by_adam``); the fused kernel -- one pass over
    each parameter -- where the device supports it. ``capturable``: steppable inside a CUDA graph."""
    param_list = list(params)
    try:
        return torch.optim.Adam(param_list, lr=lr, eps=eps, fused=True, capturable=capturable)
    except RuntimeError:
        return torch.optim.Adam(param_list, lr=lr, eps=eps, capturable=capturable)


def _scalars(values: Iterable[Tensor]) -> list[Tensor]:
    return [v.detach().float().reshape(()) for v in values]


def _to_floats(metrics: dict[str, Tensor]) -> dict[str, float]:
    """Detached 0-d tensors -> python floats with one device sync."""
    if not metrics:
        return {}
    return dict(zip(metrics.keys(), torch.stack(_scalars(metrics.values())).tolist()))


def _first_nonfinite(metrics: dict[str, float], names: list[str]) -> str | None:
    return next((name for name in names if not math.isfinite(metrics[name])), None)


def _all_finite(values: Iterable[Tensor], device: torch.device) -> Tensor:
    """0-d bool tensor on ``device``: every value is finite (true for none); no sync."""
    values = _scalars(values)
    if not values:
        return torch.ones((), dtype=torch.bool, device=device)
    return torch.isfinite(torch.stack(values)).all()


def _step_unless_skipped(optimizer: torch.optim.Optimizer, ok: Tensor) -> None:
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


class Agent:
    """World model + actor-critic.

    Args:
        world_model: a world model built by a ``csdream.world_models`` plugin.
        cfg: behaviour settings.
        action_space: the environment's action space (``Discrete`` or 1-D ``Box`` in [-1, 1]).
        device: where every network lives and every update runs.
        precision_reason: why ``cfg.precision`` was chosen, for logs (``run.json``, ``bench``).

    ``cfg.precision`` must be ``fp32`` or ``bf16``: whoever builds the agent resolves
    ``agent.precision: auto`` for the device first (:func:`csdream_cli.hardware.choose_precision`;
    :func:`csdream_cli.training.build.build_agent` does).
    """

    def __init__(
        self,
        world_model: WorldModel,
        cfg: AgentConfig,
        action_space: gymnasium.spaces.Space,
        device: torch.device | str = "cpu",
        precision_reason: str | None = None,
    ) -> None:
        if cfg.precision not in ("fp32", "bf16"):
            raise ConfigError(
                f"the agent needs agent.precision fp32 or bf16, not '{cfg.precision}': resolve it for the device "
                "first (csdream_cli.hardware.choose_precision; training.build.build_agent does)"
            )
        self.cfg = cfg
        #: why this precision (``cfg.precision``) runs: ``auto``'s choice for the hardware, or as asked
        self.precision_reason = precision_reason or f"agent.precision: {cfg.precision}"
        self.device = torch.device(device)
        self.action_size, self.discrete = action_spec(action_space)
        if (self.action_size, self.discrete) != (world_model.action_size, world_model.discrete_actions):
            raise ConfigError(
                f"action space {action_space} does not match the world model's "
                f"({world_model.action_size} {'discrete' if world_model.discrete_actions else 'continuous'} actions)"
            )
        grad = cfg.actor_grad if cfg.actor_grad != "auto" else ("reinforce" if self.discrete else "dynamics")
        self.reinforce = grad == "reinforce"
        features = world_model.policy_feature_size
        self.world_model = world_model.to(self.device)
        self.actor = Actor(features, self.action_size, self.discrete, cfg).to(self.device)
        self.critic = make_critic(features, cfg).to(self.device)
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.normalizer = ReturnNormalizer(cfg.retnorm_decay, cfg.retnorm_limit, cfg.retnorm_low, cfg.retnorm_high)
        self.normalizer.to(self.device)
        if cfg.cuda_graph and self.device.type != "cuda":
            raise ConfigError(
                f"agent.cuda_graph needs a CUDA device, and this run uses {self.device}; "
                "set agent.cuda_graph=false or train with --device cuda"
            )
        wm_cfg = world_model.config
        graphed = cfg.cuda_graph
        self.wm_optimizer = _adam(world_model.parameters(), wm_cfg.lr, wm_cfg.eps, graphed)
        self.actor_optimizer = _adam(self.actor.parameters(), cfg.actor_lr, cfg.ac_eps, graphed)
        self.critic_optimizer = _adam(self.critic.parameters(), cfg.critic_lr, cfg.ac_eps, graphed)
        #: what ``agent.compile`` compiled (see :mod:`.compile`): qualified module names (``modules``)
        #: or step functions (``steps``)
        self.compiled: list[str] = []
        #: one imagination step and the critic loss: compiled by ``agent.compile: steps``
        self._imagine_step: ImagineStep = imagine_step
        self._critic_loss = critic_loss
        if cfg.compile != "off":
            from .compile import check_compiler

            check_compiler(cfg.compile, self.device)
        if cfg.compile == "modules":
            from .compile import compile_networks

            self.compiled = compile_networks(self.world_model, self.actor, self.critic, self.slow_critic)
        elif cfg.compile == "steps":
            from .compile import compile_step

            self.compiled = [f"world_model.{name}" for name in self.world_model.compile_steps(compile_step)]
            self._imagine_step, self._critic_loss = compile_step(imagine_step), compile_step(critic_loss)
            self.compiled += ["imagine_step", "critic_loss"]
        self._wm_metric_names: list[str] = []
        #: ``agent.cuda_graph``: the train step, captured after a few eager steps (see :mod:`.cuda_graph`)
        self._graphed_step: CapturedTrainStep | None = None
        if graphed:
            self._graphed_step = CapturedTrainStep(self._train_step_tensors)
        #: optimiser phases done / skipped for non-finite values, and slow-critic EMA calls
        self.counters = {
            "wm_updates": 0,
            "wm_skipped": 0,
            "behavior_updates": 0,
            "behavior_skipped": 0,
            "slow_critic_updates": 0,
        }

    # ------------------------------------------------------------------ helpers

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.cfg.precision == "bf16":
            # CUDA graphs need autocast's weight-cast cache off (its casts would be captured once)
            return torch.autocast(self.device.type, dtype=torch.bfloat16, cache_enabled=not self.cfg.cuda_graph)
        return contextlib.nullcontext()

    def _optimize(
        self, name: str, loss: Tensor, finite: Tensor, optimizer: torch.optim.Optimizer, module: nn.Module, clip: float
    ) -> dict[str, Tensor]:
        """Backward, clip, and step unless ``finite`` (the loss values) or the gradient norm is not
        finite (decided on the device, see :func:`_step_unless_skipped`); returns ``{name/grad_norm: norm}``."""
        params = [p for p in module.parameters() if p.requires_grad]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(params, clip)
        ok = finite & torch.isfinite(norm)
        _step_unless_skipped(optimizer, ok)
        optimizer.zero_grad(set_to_none=True)
        return {f"{name}/grad_norm": norm.detach()}

    @staticmethod
    def _finish(metrics: Metrics, bad: str | None) -> Metrics:
        metrics["skipped_update"] = 0.0 if bad is None else 1.0
        if bad is not None:
            metrics["nonfinite"] = bad
        return metrics

    # ------------------------------------------------------------------ training

    # Each update first queues all of its work on the device and keeps its metrics as tensors
    # (``_world_model_update``, ``_behavior_update``: no host sync, so the whole step can be captured
    # as one CUDA graph, see :mod:`.cuda_graph`); then one sync turns them into floats, from which
    # the skipped optimiser steps are named and counted (``_report``).

    def _world_model_update(self, batch: Batch) -> tuple[dict[str, Tensor], State]:
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        wm = self.world_model
        with self._autocast():
            loss, tensors, post = wm.loss(batch)
        metrics = {k: v.detach() for k, v in tensors.items()}
        grad_metrics = self._optimize(
            "wm", loss, _all_finite(metrics.values(), loss.device), self.wm_optimizer, wm, wm.config.grad_clip
        )
        start = {k: v.reshape(-1, *v.shape[2:]) for k, v in post.items()}
        start["is_terminal"] = batch["is_terminal"].reshape(-1)
        metrics.update(grad_metrics)
        self._wm_metric_names = list(metrics)  # all of them gate the step: losses, then the grad norm
        return metrics, start

    def _behavior_update(self, start_states: State) -> dict[str, Tensor]:
        wm, cfg = self.world_model, self.cfg
        start = {k: start_states[k].detach() for k in ("deter", "stoch", "is_terminal")}
        with self._autocast(), frozen(wm, self.critic):
            actor = actor_objective(
                wm, self.actor, self.critic, self.normalizer, start, cfg, self.reinforce, self._imagine_step
            )
        metrics = dict(actor.metrics)
        # The actor's backward frees its graph before the critic's is built, so the update's peak
        # memory holds one of the two graphs, not both. The critic loss reads only detached
        # tensors of the imagination, so computing it after the actor's step changes no value.
        actor_finite = _all_finite([metrics["actor/loss"]], self.device)
        actor_grads = self._optimize(
            "actor", actor.loss, actor_finite, self.actor_optimizer, self.actor, cfg.ac_grad_clip
        )
        with self._autocast():
            value_loss = self._critic_loss(
                self.critic, self.slow_critic, actor.features, actor.returns, actor.weight, cfg
            )
        metrics["critic/loss"] = value_loss.detach()
        critic_finite = _all_finite([metrics["critic/loss"]], self.device)
        critic_grads = self._optimize(
            "critic", value_loss, critic_finite, self.critic_optimizer, self.critic, cfg.ac_grad_clip
        )
        return {**metrics, **actor_grads, **critic_grads}  # grad norms after the losses, as before

    def _train_step_tensors(self, batch: Batch) -> dict[str, Tensor]:
        """Both updates of :meth:`train_step`, queued without a host sync; metrics as tensors."""
        wm_metrics, start = self._world_model_update(batch)
        return {**wm_metrics, **self._behavior_update(start)}

    def _after_behavior_update(self) -> None:
        update_slow_critic(self.slow_critic, self.critic, self.counters["slow_critic_updates"], self.cfg)
        self.counters["slow_critic_updates"] += 1

    def _report(self, metrics: Metrics, world_model: bool, behavior: bool) -> str | None:
        """Count the updates in ``metrics`` (floats) as done or skipped; the first non-finite value
        that made one skip (the same tests :meth:`_optimize` made on the device), else None."""
        bad = None
        if world_model:
            bad = _first_nonfinite(metrics, self._wm_metric_names)
            self.counters["wm_updates" if bad is None else "wm_skipped"] += 1
        if behavior:
            behavior_bad = _first_nonfinite(metrics, ["actor/loss", "actor/grad_norm"]) or _first_nonfinite(
                metrics, ["critic/loss", "critic/grad_norm"]
            )
            self.counters["behavior_updates" if behavior_bad is None else "behavior_skipped"] += 1
            bad = bad or behavior_bad
        return bad

    def train_world_model(self, batch: Batch) -> tuple[Metrics, State]:
        """One world-model update on ``batch`` (see :mod:`..world_models.base` for the keys).

        Returns:
            ``(metrics, start_states)``: start states are every posterior state of the batch,
            flattened to ``[B*T, ...]`` and detached, plus ``is_terminal`` ``[B*T]``.
        """
        tensors, start = self._world_model_update(batch)
        metrics: Metrics = _to_floats(tensors)
        return self._finish(metrics, self._report(metrics, world_model=True, behavior=False)), start

    def train_behavior(self, start_states: State) -> Metrics:
        """One actor and one critic update from imagination of ``start_states`` (``[N, ...]``:
        ``deter``, ``stoch``, ``is_terminal``), then the slow-critic EMA."""
        tensors = self._behavior_update(start_states)
        self._after_behavior_update()
        metrics: Metrics = _to_floats(tensors)
        return self._finish(metrics, self._report(metrics, world_model=False, behavior=True))

    def train_step(self, batch: Batch) -> Metrics:
        """World-model update, then behaviour update from its posterior states; one host sync
        (the metrics), or one CUDA-graph replay with ``agent.cuda_graph``."""
        if self._graphed_step is not None:
            batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        if self._graphed_step is not None and self._graphed_step.accepts(batch):
            with torch.cuda.device(self.device) if self.device.index is not None else contextlib.nullcontext():
                tensors = self._graphed_step(batch)
        else:
            tensors = self._train_step_tensors(batch)
        self._after_behavior_update()
        metrics: Metrics = _to_floats(tensors)
        return self._finish(metrics, self._report(metrics, world_model=True, behavior=True))

    @property
    def cuda_graph_captured(self) -> bool:
        """``agent.cuda_graph`` and the train step is captured: :meth:`train_step` replays it."""
        return self._graphed_step is not None and self._graphed_step.captured

    # ------------------------------------------------------------------ acting

    def initial_policy_state(self, n: int) -> State:
        """State of ``n`` fresh environments: the initial latent and a zero previous action."""
        with torch.no_grad():
            state = {k: v.clone() for k, v in self.world_model.initial(n).items()}
        state["action"] = torch.zeros(n, self.action_size, device=self.device)
        return state

    @torch.no_grad()
    def act(self, obs: Tensor, state: State, is_first: Tensor, explore: bool) -> tuple[Tensor, State]:
        """Filter one observation per environment and choose actions.

        Args:
            obs: uint8 ``[N, H, W, C]``.
            state: from :meth:`initial_policy_state` or the previous call (latent + ``action``).
            is_first: bool ``[N]``; the latent and previous action are reset there.
            explore: sample from the policy (True) or take its mode (False, deterministic).

        Returns:
            ``(action [N, A], new_state)``; one-hot for discrete spaces, in ``[-1, 1]`` otherwise.
        """
        wm = self.world_model
        obs, is_first = obs.to(self.device), is_first.to(self.device)
        latent = {k: v for k, v in state.items() if k != "action"}
        with self._autocast():
            post = wm.obs_step(latent, state["action"], wm.encode(obs), is_first)
            dist = self.actor(wm.policy_features(post))
        action = dist.sample() if explore else dist.mode()
        if not self.discrete:
            action = action.clamp(-1.0, 1.0)
        return action, {**post, "action": action}

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: tensors and plain containers only
        (``torch.load(path, weights_only=True)`` loads it)."""
        return {
            "world_model": self.world_model.state_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "slow_critic": self.slow_critic.state_dict(),
            "return_normalizer": self.normalizer.state_dict(),
            "wm_optimizer": self.wm_optimizer.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "counters": dict(self.counters),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` produced (and drop a CUDA-graph capture: the optimisers'
        state tensors it reads are replaced)."""
        if self._graphed_step is not None:
            self._graphed_step.reset()
        self.world_model.load_state_dict(state["world_model"])
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.slow_critic.load_state_dict(state["slow_critic"])
        self.normalizer.load_state_dict(state["return_normalizer"])
        for optimizer, key in ((self.wm_optimizer, "wm_optimizer"), (self.actor_optimizer, "actor_optimizer"),
                               (self.critic_optimizer, "critic_optimizer")):
            optimizer.load_state_dict(state[key])
            # a saved param group carries its run's flags: a checkpoint of an agent.cuda_graph run
            # would make Adam capturable (CUDA only) in a run resumed without it, on a CPU say
            for group in optimizer.param_groups:
                group["capturable"] = self.cfg.cuda_graph
        self.counters.update({k: int(v) for k, v in state["counters"].items()})
