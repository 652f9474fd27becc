"""The CsDreamer / DreamerV3 agent: world-model learning, behaviour learning and acting.

One :class:`Agent` owns a world model (any :class:`~csdream_cli.world_models.base.WorldModel`),
the actor, the critic and its slow copy, the return normaliser and one Adam per network
(world model: its config's ``lr``/``eps``/``grad_clip``; actor and critic: ``AgentConfig``), plus
one Adam per auxiliary parameter group the world model declares
(:meth:`~csdream_cli.world_models.base.WorldModel.auxiliary_updates`, run before or after the
main world-model update; the main optimiser never gets their parameters). World-model parameters
the model declares trained by the critic
(:meth:`~csdream_cli.world_models.base.WorldModel.critic_parameters`) go to the critic's Adam.

The agent talks to the world model only through that interface: the model's loss and its
posterior, the imagination start states it makes of that posterior, its imagined steps and their
noise, its policy features, reward and continuation, the behaviour features the actor and the
critic read, and for acting its initial state, encoder and filtering step.

Numerical faults: a non-finite loss or gradient norm skips that optimiser's step (parameters and
Adam state untouched) and is reported as ``metrics["nonfinite"] = "<name>"`` with
``metrics["skipped_update"] = 1.0``.
"""

from __future__ import annotations

import contextlib
import copy
from typing import Any

import gymnasium
import torch
from torch import Tensor

from ..config.agent import AgentConfig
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
from .cuda_graph import CapturedTrainStep
from .optimizers import (
    adam,
    all_finite,
    auxiliary_optimizers,
    checked_clip_groups,
    first_nonfinite,
    frozen,
    frozen_parameters,
    optimize,
    to_floats,
)
from .returns import ReturnNormalizer

Metrics = dict[str, Any]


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
        features = world_model.behaviour_feature_size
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
        graphed = cfg.cuda_graph
        self._build_optimizers(graphed)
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
        for group in self.auxiliary:
            self.counters.update({f"{group.prefix}_updates": 0, f"{group.prefix}_skipped": 0})

    # ------------------------------------------------------------------ helpers

    def _build_optimizers(self, capturable: bool) -> None:
        """One Adam per network and one per auxiliary group of the world model, whose parameters
        the world model's own Adam never gets (``capturable``: ``agent.cuda_graph``)."""
        wm, cfg = self.world_model, self.cfg
        #: the world model's auxiliary parameter groups, each with its own Adam
        self.auxiliary = auxiliary_optimizers(wm, wm.auxiliary_updates(), capturable)
        self._auxiliary_parameters = [p for group in self.auxiliary for p in group.parameters]
        #: world-model parameters trained by the critic's Adam on the critic's loss (none by default)
        self._critic_wm_parameters = list(wm.critic_parameters())
        grouped = {id(p) for p in self._auxiliary_parameters + self._critic_wm_parameters}
        self._wm_parameters = [p for p in wm.parameters() if id(p) not in grouped]
        #: the main update's gradient-clip groups (empty: one global clip), see gradient_clip_groups
        self._wm_clip_groups = checked_clip_groups(wm.gradient_clip_groups(), self._wm_parameters)
        self._actor_parameters = list(self.actor.parameters())
        self._critic_parameters = list(self.critic.parameters()) + self._critic_wm_parameters
        self.wm_optimizer = adam(self._wm_parameters, wm.config.lr, wm.config.eps, capturable)
        self.actor_optimizer = adam(self._actor_parameters, cfg.actor_lr, cfg.ac_eps, capturable)
        self.critic_optimizer = adam(self._critic_parameters, cfg.critic_lr, cfg.ac_eps, capturable)

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.cfg.precision == "bf16":
            # CUDA graphs need autocast's weight-cast cache off (its casts would be captured once)
            return torch.autocast(self.device.type, dtype=torch.bfloat16, cache_enabled=not self.cfg.cuda_graph)
        return contextlib.nullcontext()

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
        auxiliary: dict[str, Tensor] = {}
        for group in self.auxiliary:
            if group.update.when == "before":
                auxiliary.update(group.run(batch, None, self._autocast))
        with self._autocast(), frozen_parameters(self._auxiliary_parameters):
            loss, tensors, post = wm.loss(batch)
        metrics = {k: v.detach() for k, v in tensors.items()}
        grad_metrics = optimize(
            "wm", loss, all_finite(metrics.values(), loss.device), self.wm_optimizer, self._wm_parameters,
            wm.config.grad_clip, self._wm_clip_groups,
        )
        metrics.update(grad_metrics)
        self._wm_metric_names = list(metrics)  # all of them gate the step: losses, then the grad norm
        for group in self.auxiliary:
            if group.update.when == "after":
                auxiliary.update(group.run(batch, post, self._autocast))
        with self._autocast():
            start = wm.imagination_start(post, batch)
        metrics.update({name: auxiliary[name] for group in self.auxiliary for name in group.metric_names})
        return metrics, start

    def _behavior_update(self, start_states: State) -> dict[str, Tensor]:
        wm, cfg = self.world_model, self.cfg
        start = {k: v.detach() for k, v in start_states.items()}
        retrace = bool(self._critic_wm_parameters)  # the critic's loss reads the states' features again
        with self._autocast(), frozen(wm, self.critic):
            actor = actor_objective(
                wm, self.actor, self.critic, self.normalizer, start, cfg, self.reinforce, self._imagine_step, retrace
            )
        metrics = dict(actor.metrics)
        # The actor's backward frees its graph before the critic's is built, so the update's peak
        # memory holds one of the two graphs, not both. The critic loss reads only detached
        # tensors of the imagination, so computing it after the actor's step changes no value.
        actor_finite = all_finite([metrics["actor/loss"]], self.device)
        actor_grads = optimize(
            "actor", actor.loss, actor_finite, self.actor_optimizer, self._actor_parameters, cfg.ac_grad_clip
        )
        with self._autocast():
            features = actor.features.detach()
            if retrace and actor.states is not None and actor.policy_features is not None:
                # with a graph to the model's critic parameters only: the states are detached
                features = wm.behaviour_features(actor.states, actor.policy_features)
            value_loss = self._critic_loss(self.critic, self.slow_critic, features, actor.returns, actor.weight, cfg)
        metrics["critic/loss"] = value_loss.detach()
        critic_finite = all_finite([metrics["critic/loss"]], self.device)
        critic_grads = optimize(
            "critic", value_loss, critic_finite, self.critic_optimizer, self._critic_parameters, cfg.ac_grad_clip
        )
        return {**metrics, **actor_grads, **critic_grads}  # the losses' metrics first, then the grad norms

    def _train_step_tensors(self, batch: Batch) -> dict[str, Tensor]:
        """Both updates of :meth:`train_step`, queued without a host sync; metrics as tensors."""
        wm_metrics, start = self._world_model_update(batch)
        return {**wm_metrics, **self._behavior_update(start)}

    def _after_behavior_update(self) -> None:
        update_slow_critic(self.slow_critic, self.critic, self.counters["slow_critic_updates"], self.cfg)
        self.counters["slow_critic_updates"] += 1

    def _report(self, metrics: Metrics, world_model: bool, behavior: bool) -> str | None:
        """Count the updates in ``metrics`` (floats) as done or skipped; the first non-finite value
        that made one skip (the same tests :func:`~.optimizers.optimize` made on the device), else None."""
        bad = None
        if world_model:
            bad = first_nonfinite(metrics, self._wm_metric_names)
            self.counters["wm_updates" if bad is None else "wm_skipped"] += 1
            for group in self.auxiliary:
                group_bad = first_nonfinite(metrics, group.metric_names)
                self.counters[f"{group.prefix}_updates" if group_bad is None else f"{group.prefix}_skipped"] += 1
                bad = bad or group_bad
        if behavior:
            behavior_bad = first_nonfinite(metrics, ["actor/loss", "actor/grad_norm"]) or first_nonfinite(
                metrics, ["critic/loss", "critic/grad_norm"]
            )
            self.counters["behavior_updates" if behavior_bad is None else "behavior_skipped"] += 1
            bad = bad or behavior_bad
        return bad

    def train_world_model(self, batch: Batch) -> tuple[Metrics, State]:
        """One world-model update on ``batch`` (see :mod:`..world_models.base` for the keys).

        Returns:
            ``(metrics, start_states)``: the world model's imagination start states of the batch
            (:meth:`~csdream_cli.world_models.base.WorldModel.imagination_start`: one per
            posterior step, ``[B*T, ...]``, detached, with ``is_terminal`` ``[B*T]``).
        """
        tensors, start = self._world_model_update(batch)
        metrics: Metrics = to_floats(tensors)
        return self._finish(metrics, self._report(metrics, world_model=True, behavior=False)), start

    def train_behavior(self, start_states: State) -> Metrics:
        """One actor and one critic update from imagination of ``start_states`` (``[N, ...]``, as
        :meth:`train_world_model` returns them), then the slow-critic EMA."""
        tensors = self._behavior_update(start_states)
        self._after_behavior_update()
        metrics: Metrics = to_floats(tensors)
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
        metrics: Metrics = to_floats(tensors)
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
            dist = self.actor(wm.behaviour_features(post, wm.policy_features(post)))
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
            **({"wm_auxiliary_optimizers": {g.update.name: g.optimizer.state_dict() for g in self.auxiliary}}
               if self.auxiliary else {}),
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
        optimizers = [(self.wm_optimizer, state["wm_optimizer"]), (self.actor_optimizer, state["actor_optimizer"]),
                      (self.critic_optimizer, state["critic_optimizer"])]
        optimizers += [(g.optimizer, state["wm_auxiliary_optimizers"][g.update.name]) for g in self.auxiliary]
        for optimizer, saved in optimizers:
            optimizer.load_state_dict(saved)
            # a saved param group carries its run's flags: a checkpoint of an agent.cuda_graph run
            # would make Adam capturable (CUDA only) in a run resumed without it, on a CPU say
            for group in optimizer.param_groups:
                group["capturable"] = self.cfg.cuda_graph
        self.counters.update({k: int(v) for k, v in state["counters"].items()})
