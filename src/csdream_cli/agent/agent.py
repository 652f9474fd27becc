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
from .behavior import Actor, actor_objective, critic_loss, make_critic, update_slow_critic
from .config import AgentConfig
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


def _adam(params: Iterable[nn.Parameter], lr: float, eps: float) -> torch.optim.Adam:
    """Adam (betas 0.9/0.999, as optax's ``scale_by_adam``); the fused kernel -- one pass over
    each parameter -- where the device supports it."""
    param_list = list(params)
    try:
        return torch.optim.Adam(param_list, lr=lr, eps=eps, fused=True)
    except RuntimeError:
        return torch.optim.Adam(param_list, lr=lr, eps=eps)


def _to_floats(metrics: dict[str, Tensor]) -> dict[str, float]:
    """Detached 0-d tensors -> python floats with one device sync."""
    if not metrics:
        return {}
    values = torch.stack([v.detach().float().reshape(()) for v in metrics.values()]).tolist()
    return dict(zip(metrics.keys(), values))


def _first_nonfinite(metrics: dict[str, float], names: list[str]) -> str | None:
    return next((name for name in names if not math.isfinite(metrics[name])), None)


class Agent:
    """World model + actor-critic.

    Args:
        world_model: a world model built by a ``csdream.world_models`` plugin.
        cfg: behaviour settings.
        action_space: the environment's action space (``Discrete`` or 1-D ``Box`` in [-1, 1]).
        device: where every network lives and every update runs.
    """

    def __init__(
        self,
        world_model: WorldModel,
        cfg: AgentConfig,
        action_space: gymnasium.spaces.Space,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg = cfg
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
        wm_cfg = world_model.config
        self.wm_optimizer = _adam(world_model.parameters(), wm_cfg.lr, wm_cfg.eps)
        self.actor_optimizer = _adam(self.actor.parameters(), cfg.actor_lr, cfg.ac_eps)
        self.critic_optimizer = _adam(self.critic.parameters(), cfg.critic_lr, cfg.ac_eps)
        #: qualified names of the modules compiled by ``agent.compile`` (see :mod:`.compile`)
        self.compiled: list[str] = []
        if cfg.compile:
            from .compile import compile_networks

            self.compiled = compile_networks(self.world_model, self.actor, self.critic, self.slow_critic)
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
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _step(
        self, name: str, loss: Tensor, optimizer: torch.optim.Optimizer, params: list[nn.Parameter], clip: float
    ) -> tuple[dict[str, float], str | None]:
        """Backward, clip, and step unless the gradient norm is non-finite (then skip)."""
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = float(torch.nn.utils.clip_grad_norm_(params, clip))
        bad = None if math.isfinite(norm) else f"{name}/grad_norm"
        if bad is None:
            optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return {f"{name}/grad_norm": norm}, bad

    def _step_if_finite(
        self, name: str, loss_value: float, loss: Tensor, optimizer: torch.optim.Optimizer, module: nn.Module
    ) -> tuple[dict[str, float], str | None]:
        """:meth:`_step` for a behaviour loss, skipped (``name/loss`` is bad) if its value is non-finite."""
        if not math.isfinite(loss_value):
            return {}, f"{name}/loss"
        return self._step(name, loss, optimizer, list(module.parameters()), self.cfg.ac_grad_clip)

    @staticmethod
    def _finish(metrics: Metrics, bad: str | None) -> Metrics:
        metrics["skipped_update"] = 0.0 if bad is None else 1.0
        if bad is not None:
            metrics["nonfinite"] = bad
        return metrics

    # ------------------------------------------------------------------ training

    def train_world_model(self, batch: Batch) -> tuple[Metrics, State]:
        """One world-model update on ``batch`` (see :mod:`..world_models.base` for the keys).

        Returns:
            ``(metrics, start_states)``: start states are every posterior state of the batch,
            flattened to ``[B*T, ...]`` and detached, plus ``is_terminal`` ``[B*T]``.
        """
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        wm = self.world_model
        with self._autocast():
            loss, tensors, post = wm.loss(batch)
        metrics: Metrics = _to_floats(tensors)
        bad = _first_nonfinite(metrics, list(tensors))
        if bad is None:
            params = [p for p in wm.parameters() if p.requires_grad]
            grad_metrics, bad = self._step("wm", loss, self.wm_optimizer, params, wm.config.grad_clip)
            metrics.update(grad_metrics)
        self.counters["wm_updates" if bad is None else "wm_skipped"] += 1
        start = {k: v.reshape(-1, *v.shape[2:]) for k, v in post.items()}
        start["is_terminal"] = batch["is_terminal"].reshape(-1)
        return self._finish(metrics, bad), start

    def train_behavior(self, start_states: State) -> Metrics:
        """One actor and one critic update from imagination of ``start_states`` (``[N, ...]``:
        ``deter``, ``stoch``, ``is_terminal``), then the slow-critic EMA."""
        wm, cfg = self.world_model, self.cfg
        start = {k: start_states[k].detach() for k in ("deter", "stoch", "is_terminal")}
        with self._autocast(), frozen(wm, self.critic):
            actor = actor_objective(wm, self.actor, self.critic, self.normalizer, start, cfg, self.reinforce)
        metrics: Metrics = _to_floats(actor.metrics)
        # The actor's backward frees its graph before the critic's is built, so the update's peak
        # memory holds one of the two graphs, not both. The critic loss reads only detached
        # tensors of the imagination, so computing it after the actor's step changes no value.
        actor_grads, bad = self._step_if_finite(
            "actor", metrics["actor/loss"], actor.loss, self.actor_optimizer, self.actor
        )
        with self._autocast():
            value_loss = critic_loss(self.critic, self.slow_critic, actor.features, actor.returns, actor.weight, cfg)
        metrics["critic/loss"] = float(value_loss.detach())
        critic_grads, critic_bad = self._step_if_finite(
            "critic", metrics["critic/loss"], value_loss, self.critic_optimizer, self.critic
        )
        bad = bad or critic_bad
        metrics.update({**actor_grads, **critic_grads})  # grad norms after the losses, as before
        update_slow_critic(self.slow_critic, self.critic, self.counters["slow_critic_updates"], cfg)
        self.counters["slow_critic_updates"] += 1
        self.counters["behavior_updates" if bad is None else "behavior_skipped"] += 1
        return self._finish(metrics, bad)

    def train_step(self, batch: Batch) -> Metrics:
        """World-model update, then behaviour update from its posterior states."""
        wm_metrics, start = self.train_world_model(batch)
        behavior_metrics = self.train_behavior(start)
        bad = wm_metrics.pop("nonfinite", None) or behavior_metrics.pop("nonfinite", None)
        wm_metrics.pop("skipped_update")
        behavior_metrics.pop("skipped_update")
        return self._finish({**wm_metrics, **behavior_metrics}, bad)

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
        """Restore what :meth:`state_dict` produced."""
        self.world_model.load_state_dict(state["world_model"])
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.slow_critic.load_state_dict(state["slow_critic"])
        self.normalizer.load_state_dict(state["return_normalizer"])
        self.wm_optimizer.load_state_dict(state["wm_optimizer"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.counters.update({k: int(v) for k, v in state["counters"].items()})
