"""Actor, critic and imagination in the task-relevant latent space (paper Sec. 4.4, DreamerV3 v1).

* :class:`Actor` -- ``pi(a_t | h^s_t, s_t)``: continuous ``N(tanh(mu), sigma)`` with
  ``sigma = (max - min) sigmoid(x + 2) + min``, or a one-hot categorical with 1% unimix and
  straight-through samples (v1 ``actor_dist_cont: normal`` / ``actor_dist_disc: onehot``).
* critic ``V(h^s_t, s_t)``: :class:`~csdream_cli.world_models.heads.TwoHotHead` (zero-init output).
* :func:`imagine` -- rollouts with the world model's ``imagine_step`` (for CsRSSM the prior
  ``p(s_t | h^s_t)``, never the c-branch), from its detached imagination start states. The actor
  and the critic read the model's ``behaviour_features`` (by default its policy features), the
  reward and continuation heads its policy features.
* :func:`actor_objective` -- actor loss (dynamics backprop or REINFORCE, entropy bonus, weights
  ``cumprod(gamma cont) / gamma``) and :func:`critic_loss` (``-log p(R_lambda) - slow_reg log
  p(sg(slow.mean))``), as v1 ``ImagActorCritic.loss`` / ``VFunction.loss``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ..config.agent import AgentConfig
from ..world_models.base import TERMINAL_KEY, Noise, WorldModel, imagination_state
from ..world_models.blocks import MLP, output_linear
from ..world_models.branch import State
from ..world_models.distributions import mode_one_hot, one_hot_noise, straight_through, unimix_logits
from ..world_models.heads import TwoHotHead
from .returns import ReturnNormalizer, discount_weights, lambda_returns

_HALF_LOG_2PI_E = 0.5 * math.log(2 * math.pi * math.e)


class NormalActionDist:
    """Independent normals over the action dimensions (event = last axis)."""

    def __init__(self, mean: Tensor, std: Tensor) -> None:
        self.mean, self.std = mean.float(), std.float()

    def sample(self, noise: Tensor | None = None) -> Tensor:
        """``mean + std * noise``; ``noise``: standard normals shaped like the mean (drawn if None)."""
        return self.mean + self.std * (torch.randn_like(self.mean) if noise is None else noise)

    def params(self) -> tuple[Tensor, ...]:
        return self.mean, self.std

    def mode(self) -> Tensor:
        return self.mean

    def entropy(self) -> Tensor:
        return (_HALF_LOG_2PI_E + torch.log(self.std)).sum(-1)

    def log_prob(self, action: Tensor) -> Tensor:
        z = (action.float() - self.mean) / self.std
        return (-0.5 * z.square() - torch.log(self.std) - 0.5 * math.log(2 * math.pi)).sum(-1)


class OneHotActionDist:
    """Categorical over one-hot actions with unimixed log-probs; straight-through samples."""

    def __init__(self, logits: Tensor) -> None:
        self.logits = logits.float()

    def sample(self, noise: Tensor | None = None) -> Tensor:
        """Straight-through one-hot sample; ``noise``: :func:`one_hot_noise` uniforms (drawn if None)."""
        return straight_through(self.logits.exp(), noise)  # the logits are normalised log-probs

    def params(self) -> tuple[Tensor, ...]:
        return (self.logits,)

    def mode(self) -> Tensor:
        return mode_one_hot(self.logits)

    def entropy(self) -> Tensor:
        log_p = torch.log_softmax(self.logits, -1)
        return -(log_p.exp() * log_p).sum(-1)

    def log_prob(self, action: Tensor) -> Tensor:
        return (torch.log_softmax(self.logits, -1) * action.float()).sum(-1)


ActionDist = NormalActionDist | OneHotActionDist


class Actor(nn.Module):
    """``pi(a | h^s, s)``: MLP trunk + v1 ``Dist`` output layers (uniform init, outscale 1)."""

    def __init__(self, feature_size: int, action_size: int, discrete: bool, cfg: AgentConfig) -> None:
        super().__init__()
        self.min_std, self.max_std, self.unimix = cfg.actor_min_std, cfg.actor_max_std, cfg.actor_unimix
        self.trunk = MLP(feature_size, cfg.mlp_units, cfg.mlp_layers)
        self.out = output_linear(self.trunk.out_features, action_size, 1.0)
        self.std_out = None if discrete else output_linear(self.trunk.out_features, action_size, 1.0)

    def forward(self, features: Tensor) -> ActionDist:
        x = self.trunk(features)
        if self.std_out is None:
            return OneHotActionDist(unimix_logits(self.out(x), self.unimix))
        mean = torch.tanh(self.out(x).float())
        std = (self.max_std - self.min_std) * torch.sigmoid(self.std_out(x).float() + 2.0) + self.min_std
        return NormalActionDist(mean, std)

    def distribution(self, params: tuple[Tensor, ...]) -> ActionDist:
        """The action distribution whose :meth:`~NormalActionDist.params` are ``params``."""
        return OneHotActionDist(*params) if self.std_out is None else NormalActionDist(*params)

    def noise(self, batch_size: int, device: torch.device | str) -> Tensor:
        """The random numbers one ``sample()`` of ``batch_size`` actions draws (see :func:`imagine_step`)."""
        size = self.out.out_features
        if self.std_out is None:
            return one_hot_noise((batch_size, size), device)
        return torch.randn(batch_size, size, device=device)


def make_critic(feature_size: int, cfg: AgentConfig) -> TwoHotHead:
    """``V(h^s, s)``: two-hot over ``critic_bins`` bins, zero-initialised output (v1 outscale 0)."""
    return TwoHotHead(feature_size, cfg.mlp_units, cfg.mlp_layers, cfg.critic_bins, 0.0)


#: :func:`imagine_step`'s signature (the compiled form of ``agent.compile: steps`` has it too)
ImagineStep = Callable[
    [WorldModel, Actor, Tensor, State, Tensor, Noise], tuple[tuple[Tensor, ...], Tensor, State, Tensor, Tensor]
]


@dataclass
class Imagination:
    """An imagined trajectory, time-major.

    Attributes:
        features: ``[H + 1, N, F]`` policy features of the start and the imagined states.
        actions: ``[H, N, A]`` the actions taken in states ``0 .. H-1``.
        policy: the actor's distributions in states ``0 .. H-1`` (batch ``[H, N]``).
        behaviour: ``[H + 1, N, F_b]`` what the actor and the critic read of those states (the
            world model's ``behaviour_features``; by default ``features`` itself).
        states: the states stacked ``[H + 1, N, ...]`` (keys all of them have), detached, where
            asked for (``keep_states``), else None.
    """

    features: Tensor
    actions: Tensor
    policy: ActionDist
    behaviour: Tensor
    states: State | None = None


def imagine_step(
    world_model: WorldModel, actor: Actor, behaviour: Tensor, state: State, action_noise: Tensor, latent_noise: Noise
) -> tuple[tuple[Tensor, ...], Tensor, State, Tensor, Tensor]:
    """One step of :func:`imagine`: the actor on ``sg(behaviour)`` (the state's behaviour features),
    an action from ``action_noise`` (:meth:`Actor.noise`), the world model's ``imagine_step`` with
    ``latent_noise`` (its ``imagination_noise``). Draws no random numbers, so ``agent.compile:
    steps`` can compile it. Returns ``(policy params, action, next state, next policy features,
    next behaviour features)``."""
    dist = actor(behaviour.detach())
    action = dist.sample(action_noise)
    state = world_model.imagine_step(state, action, latent_noise)
    features = world_model.policy_features(state)
    return dist.params(), action, state, features, world_model.behaviour_features(state, features)


def _stack_common(states: list[State]) -> State:
    """The keys every state of ``states`` has, stacked ``[len, ...]`` and detached."""
    keys = [key for key in states[-1] if all(key in state for state in states)]
    return {key: torch.stack([state[key].detach() for state in states]) for key in keys}


def imagine(
    world_model: WorldModel, actor: Actor, start: State, horizon: int, step: ImagineStep = imagine_step,
    keep_states: bool = False,
) -> Imagination:
    """Roll out ``horizon`` of the world model's ``imagine_step`` under the actor, which sees
    ``sg(behaviour features)``, from ``start`` (its ``imagination_start``; ``is_terminal``, if
    there, is not part of the state); ``keep_states``: also return the states, stacked.

    Gradients flow from the actions through the dynamics (for ``actor_grad='dynamics'``); call
    under ``torch.no_grad()`` for REINFORCE. The last state's action is never used (v1 drops it
    with ``[:-1]``), so the actor is not evaluated there. ``step``: :func:`imagine_step` or its
    compiled form; the noise of each step is drawn here (the action's, then the latent's: the
    order in which an eager step samples).
    """
    state = imagination_state(start)
    features, actions, params = [world_model.policy_features(state)], [], []
    behaviour = [world_model.behaviour_features(state, features[0])]
    states = [state]
    batch, device = features[0].shape[0], features[0].device
    for _ in range(horizon):
        action_noise = actor.noise(batch, device)
        latent_noise = world_model.imagination_noise(batch, device)
        dist_params, action, state, next_features, next_behaviour = step(
            world_model, actor, behaviour[-1], state, action_noise, latent_noise
        )
        features.append(next_features)
        behaviour.append(next_behaviour)
        actions.append(action)
        params.append(dist_params)
        if keep_states:
            states.append(state)
    policy = actor.distribution(tuple(torch.stack(p) for p in zip(*params)))
    stacked = torch.stack(features)
    # the default behaviour features are the policy features: one stack serves both (no copy)
    behaviour_stack = stacked if all(b is f for b, f in zip(behaviour, features)) else torch.stack(behaviour)
    return Imagination(stacked, torch.stack(actions), policy, behaviour_stack,
                       _stack_common(states) if keep_states else None)


@dataclass
class ActorObjective:
    """What :func:`actor_objective` returns (trajectory tensors are detached where noted)."""

    loss: Tensor
    #: ``[H + 1, N, F_b]`` the trajectory's behaviour features, what the critic reads (attached to
    #: the actor's graph for dynamics backprop; the policy features where the model has no others)
    features: Tensor
    #: ``[H, N]`` lambda-returns, detached: the critic's target
    returns: Tensor
    #: ``[H + 1, N]`` ``cumprod(gamma cont) / gamma``, no gradient
    weight: Tensor
    metrics: dict[str, Tensor]
    #: ``[H + 1, N, F]`` the trajectory's policy features, detached
    policy_features: Tensor | None = None
    #: the imagined states stacked ``[H + 1, N, ...]``, detached (``keep_states``), else None
    states: State | None = None


def actor_objective(
    world_model: WorldModel,
    actor: Actor,
    critic: TwoHotHead,
    normalizer: ReturnNormalizer,
    start: State,
    cfg: AgentConfig,
    reinforce: bool,
    step: ImagineStep = imagine_step,
    keep_states: bool = False,
) -> ActorObjective:
    """Imagine from ``start`` and compute the actor loss (v1 ``ImagActorCritic.loss``).

    ``loss = mean((-adv - entropy * H[pi]) * sg(weight))`` over states ``0..H-1`` with
    ``adv = (R - offset) / scale - (v - offset) / scale`` (dynamics backprop) or
    ``log pi(sg(a)) * sg(adv)`` in place of ``adv`` (REINFORCE). The caller freezes the world
    model and the critic so that this graph reaches the actor's parameters only. ``start``: the
    world model's detached imagination start states, with ``is_terminal`` ``[N]`` for the first
    continuation flag. The reward and continuation read the policy features, the actor and the
    critic the behaviour features; ``keep_states``: keep the imagined states for the critic.
    """
    gamma = cfg.discount
    if reinforce:
        with torch.no_grad():
            traj = imagine(world_model, actor, start, cfg.horizon, step, keep_states)
        policy = actor(traj.behaviour[:-1])  # one batched pass for log pi and entropy
    else:
        traj = imagine(world_model, actor, start, cfg.horizon, step, keep_states)
        policy = traj.policy
    features = traj.features
    with torch.set_grad_enabled(torch.is_grad_enabled() and not reinforce):
        # heads on all H + 1 states and slice the outputs: backward through a slice of the
        # [H + 1, N, F] features would allocate and zero a full copy of them
        reward = world_model.reward(features).mean()[1:]
        value = critic(traj.behaviour).mean()
    with torch.no_grad():
        first_cont = 1.0 - start[TERMINAL_KEY].float()
        cont = torch.cat([first_cont[None], world_model.cont(features[1:]).mode()], 0)
        weight = discount_weights(cont, gamma)
    returns = lambda_returns(reward, value, cont, gamma, cfg.return_lambda)
    offset, scale = normalizer(returns)
    advantage = (returns - offset) / scale - (value[:-1] - offset) / scale
    entropy = policy.entropy()
    if reinforce:
        objective = policy.log_prob(traj.actions.detach()) * advantage.detach()
    else:
        objective = advantage
    loss = (-(objective + cfg.entropy * entropy) * weight[:-1]).mean()
    metrics = {
        "actor/loss": loss.detach(),
        "actor/entropy": entropy.detach().mean(),
        "critic/value": value.detach().mean(),
        "return/mean": returns.detach().mean(),
        "return/scale": scale,
        "return/offset": offset,
        "imag/reward": reward.detach().mean(),
        "imag/cont": cont[1:].mean(),
        "imag/advantage": advantage.detach().mean(),
    }
    return ActorObjective(loss, traj.behaviour, returns.detach(), weight, metrics, features.detach(), traj.states)


def critic_loss(
    critic: TwoHotHead, slow_critic: TwoHotHead, features: Tensor, returns: Tensor, weight: Tensor, cfg: AgentConfig
) -> Tensor:
    """v1 ``VFunction.loss`` on states ``0..H-1``: ``mean((-log p(R_lambda) - slow_reg log
    p(sg(slow.mean))) * sg(weight))``. The caller detaches ``features`` but for a graph to the world
    model's :meth:`~csdream_cli.world_models.base.WorldModel.critic_parameters`, which this loss trains."""
    features = features[:-1]
    dist = critic(features)
    with torch.no_grad():
        slow_target = slow_critic(features).mean()
    nll = -dist.log_prob(returns.detach()) - cfg.slow_reg * dist.log_prob(slow_target)
    return (nll * weight[:-1]).mean()


@torch.no_grad()
def update_slow_critic(slow_critic: nn.Module, critic: nn.Module, updates: int, cfg: AgentConfig) -> None:
    """v1 ``SlowUpdater``: copy on the first call, then ``slow += fraction (critic - slow)`` every
    ``slow_critic_update`` calls (``updates`` counts previous calls)."""
    if updates % cfg.slow_critic_update:
        return
    mix = 1.0 if updates == 0 else cfg.slow_critic_fraction
    for slow, fast in zip(slow_critic.parameters(), critic.parameters()):
        slow.lerp_(fast, mix)
