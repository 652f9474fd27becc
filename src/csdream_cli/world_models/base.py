"""The world-model interface (v2): what the agent, the trainer, probe, visualize and bench ask of a
world model, and nothing more.

A world model is an ``nn.Module`` subclass of :class:`WorldModel` built by its plugin's factory::

    wm = plugin.factory(config, obs_shape=(64, 64, 3), action_space=env.action_space)

(:meth:`WorldModel.factory` is such a factory for a subclass). The agent never reads a model's
parameters, submodules or state keys by name: what a loss is, what an imagination state holds
and how it rolls out are the model's. Parts the built-in models share, to use or to ignore:
:class:`~.elbo.ElboWorldModel` (one CNN encoder and decoder, reward and continuation heads, the
DreamerV3 ELBO), :class:`~.filtering.FilteringWorldModel` (the observe loop of models built from
:class:`~.branch.LatentBranch` es) and :class:`~.imagination.PolicyBranchImagination`
(imagination in one such branch).

Batch convention (what the replay produces, already on the model's device)
--------------------------------------------------------------------------
=============== ======================== =====================================================
key             dtype, shape             meaning
=============== ======================== =====================================================
``image``       uint8 ``[B, T, H, W, C]`` observation ``o_t`` (normalised on the device)
``action``      float32 ``[B, T, A]``    the action that PRODUCED ``o_t`` (``a_{t-1}``); zeros
                                         where ``is_first``; one-hot for discrete spaces
``reward``      float32 ``[B, T]``       reward received on arriving at ``o_t`` (0 on first)
``is_first``    bool ``[B, T]``          ``o_t`` starts an episode: the latent is reset there
``is_terminal`` bool ``[B, T]``          ``o_t`` is terminal; continue target ``1 - is_terminal``
=============== ======================== =====================================================

States
------
A state is a ``dict[str, Tensor]`` whose keys the model chooses; every tensor has the batch (or
start) axis first, so the agent may slice, reshape and detach a state key by key without knowing
what the keys mean. Two keys are reserved: ``action`` (the agent keeps the previous action next to
an acting state) and :data:`TERMINAL_KEY` (``is_terminal``, see :meth:`WorldModel.imagination_start`).

Methods (``...`` = any leading shape)
-------------------------------------
Acting (the agent, one environment step at a time):

* ``initial(batch_size) -> State``: the state of fresh environments.
* ``encode(image uint8 [..., H, W, C]) -> embed [..., E]``.
* ``obs_step(state [N], prev_action [N, A], embed [N, E], is_first [N]) -> post [N]``: one
  filtering step; resets to :meth:`~WorldModel.initial` where ``is_first``.
* ``policy_features(state) -> [..., F]``: what the reward and continuation heads read, of a
  posterior or an imagination state (width ``policy_feature_size``), and by default the actor
  and the critic too.
* ``behaviour_features(state, features) -> [..., F_b]``: what the actor and the critic read of a
  state whose ``policy_features`` are ``features`` (width ``behaviour_feature_size``); by default
  ``features`` itself. Iso-Dream's CARLA ``rollout_policy``: an attention over imagined
  action-free futures.
* ``critic_parameters() -> Sequence[Parameter]``: model parameters trained by the critic's
  optimiser on the critic's loss, not by the world model's (Iso-Dream's attention); none by default.

Learning (one call each per train step):

* ``loss(batch) -> (loss, metrics, post)``: the scalar loss the world-model optimiser minimises,
  built from any decoders, masks and terms the model likes; metrics as detached 0-d tensors named
  ``wm/...`` (each one gates the update: a non-finite value skips it); ``post``: whatever the
  model later reads to start imagination and its auxiliary losses, detached -- opaque to the agent.
* ``auxiliary_updates() -> Sequence[AuxiliaryUpdate]``: parameter groups trained by their own
  Adam on their own loss and schedule (TIA's adversarial reward head: an inner loop of steps to its
  optimum before the model ascends the head's loss); none by default.
* ``compile_steps(compile_step) -> list[str]``: what ``agent.compile: steps`` compiles inside the
  model (see :meth:`~WorldModel.compile_steps`); nothing by default.

Imagination (the behaviour update):

* ``imagination_start(post, batch) -> State``: the start states, ``[N, ...]``, one per posterior
  step in the order of ``[B, T]`` flattened (row ``b * T + t`` starts from step ``t`` of sequence
  ``b``), plus ``is_terminal`` ``[N]``; by default every key of ``post`` flattened.
* ``imagination_noise(batch_size, device) -> Noise``: the random numbers one imagined step of
  ``batch_size`` states draws (a tensor or a tuple of tensors); the agent draws them outside the
  (possibly compiled) step, in the order an eager step would draw them.
* ``imagine_step(state, action [N, A], noise=None) -> State``: one imagined step; given its
  ``noise`` it draws no random numbers (``agent.compile: steps`` compiles it), and draws them
  itself where None. It may carry anything in its state -- a second branch rolled out without
  actions, a context of past states -- as long as every call of a rollout gets and returns the
  same keys from its second step on.
* ``reward(features) -> TwoHot``, ``cont(features) -> Bernoulli``: the reward and continuation the
  imagined returns use, from policy features (``.mean()`` and ``.mode()`` are read).

Analysis (probe, visualize):

* ``observe(embed [B, T, E], action [B, T, A], is_first [B, T], state=None) -> (post, prior)``,
  states ``[B, T, ...]``; starts from ``state`` (default: :meth:`~WorldModel.initial`).
* ``task_irrelevant_features(state) -> [..., F_c] | None``: the part of a posterior the policy
  does not read (CsRSSM: ``[h^c, c]``); ``None`` (the default) for a model without one.
* ``reconstructions(post) -> {row: images [B, T, H, W, C] in [0, 1]}``: the reconstruction
  (``joint``) and any decomposition of it the model has (CsRSSM: ``c_only``, ``s_only``; others:
  their masks, their branches' images).
* ``imagined_images(state) -> [..., H, W, C]`` in ``[0, 1]``: what the model renders of imagination
  states (CsRSSM: the s-features with c zeroed).

Where a step runs on an accelerator, ``loss``, the auxiliary losses, ``imagination_start`` and
``imagine_step`` must not read a tensor's value on the host nor make a tensor from host data:
the whole train step is queued without a sync and may be captured as one CUDA graph
(``agent.cuda_graph``). A class that leaves an abstract method out cannot be built:
:class:`~csdream_cli.errors.PluginError` names the missing methods.
"""

from __future__ import annotations

import abc
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Self

import gymnasium
import torch
from torch import Tensor, nn

from ..errors import ConfigError, PluginError
from .blocks import check_image_shape
from .branch import State
from .config import WorldModelConfig  # here since interface v1; it lives in the torch-free .config
from .distributions import Bernoulli, TwoHot

Batch = dict[str, Tensor]
#: The random draws of one imagined step (:meth:`WorldModel.imagination_noise`).
Noise = Tensor | tuple[Tensor, ...]
#: The key of :meth:`WorldModel.imagination_start`'s result that says whether each start is terminal.
TERMINAL_KEY = "is_terminal"


def action_spec(action_space: gymnasium.spaces.Space) -> tuple[int, bool]:
    """``(action_size, discrete)`` of a gymnasium space: ``Discrete(n)`` -> one-hot of ``n``,
    1-D ``Box`` -> its length (actions in ``[-1, 1]``)."""
    if isinstance(action_space, gymnasium.spaces.Discrete):
        return int(action_space.n), True
    if isinstance(action_space, gymnasium.spaces.Box) and len(action_space.shape) == 1:
        return int(action_space.shape[0]), False
    raise ConfigError(f"action space {action_space} is not supported; accepted: gymnasium Discrete(n) or a 1-D Box")


def flatten_batch(x: Tensor) -> Tensor:
    """``[B, T, ...]`` -> ``[B*T, ...]`` (row ``b * T + t``; a view where ``x`` allows one)."""
    return x.reshape(-1, *x.shape[2:])


def imagination_state(start: State) -> State:
    """The imagination state of a :meth:`WorldModel.imagination_start` result: every key but
    :data:`TERMINAL_KEY`."""
    return {key: value for key, value in start.items() if key != TERMINAL_KEY}


#: ``loss(batch, context) -> (scalar loss, metrics)`` of an :class:`AuxiliaryUpdate`
AuxiliaryLoss = Callable[[Batch, State | None], tuple[Tensor, dict[str, Tensor]]]

_NAME = re.compile(r"[a-z][a-z0-9_]*")


@dataclass(frozen=True, eq=False)
class AuxiliaryUpdate:
    """A group of a world model's parameters trained by its own Adam, on its own loss and schedule.

    The agent builds one Adam per group (``capturable`` under ``agent.cuda_graph``) and gives the
    main world-model optimiser only the parameters in no group. The main loss runs with every
    group's parameters frozen (its graph can pass through them, as TIA's distractor model ascends
    the loss of its frozen reward head, but never changes them); a group's loss runs with every
    other world-model parameter frozen.

    Attributes:
        name: names the group's metrics (``wm_<name>/loss``, ``wm_<name>/grad_norm`` and
            ``wm_<name>/<metric>`` for each metric its loss returns), its counters and its
            optimiser state in checkpoints: lower-case letters, digits and underscores.
        parameters: the group's parameters, all of them the world model's.
        loss: ``loss(batch, context) -> (loss, metrics)``: the scalar loss and detached 0-d metrics
            of the group; ``context`` is None ``before`` the main update and the main loss's
            ``post`` (detached) ``after`` it. Runs under the agent's autocast.
        lr, eps: the group's Adam learning rate and epsilon.
        grad_clip: the global gradient-norm clip of the group.
        iterations: optimiser steps per train step (an inner loop), each on a fresh ``loss``; each
            step is skipped on the device where its loss, metrics or gradient norm is not finite,
            and the group reports its metrics averaged over the steps.
        when: ``before`` the main world-model update or ``after`` it.
    """

    name: str
    parameters: tuple[nn.Parameter, ...]
    loss: AuxiliaryLoss
    lr: float
    eps: float = 1e-8
    grad_clip: float = 100.0
    iterations: int = 1
    when: Literal["before", "after"] = "after"

    def __post_init__(self) -> None:
        object.__setattr__(self, "parameters", tuple(self.parameters))
        problem = None
        if not _NAME.fullmatch(self.name):
            problem = "its name must be lower-case letters, digits and underscores, starting with a letter"
        elif not self.parameters:
            problem = "it has no parameters"
        elif self.iterations < 1:
            problem = f"iterations must be at least 1, not {self.iterations}"
        elif min(self.lr, self.eps, self.grad_clip) <= 0:
            problem = "lr, eps and grad_clip must be positive"
        elif self.when not in ("before", "after"):
            problem = f"when must be 'before' or 'after', not {self.when!r}"
        if problem:
            raise PluginError(f"auxiliary update '{self.name}' of a world model is invalid: {problem}")


class WorldModel(nn.Module, abc.ABC):
    """The interface every world model implements (module docstring); see :mod:`.elbo`,
    :mod:`.filtering` and :mod:`.imagination` for parts to build one from."""

    config: WorldModelConfig
    #: width of :meth:`policy_features`
    policy_feature_size: int

    def __new__(cls, *args: Any, **kwargs: Any) -> Self:
        missing = sorted(getattr(cls, "__abstractmethods__", ()))
        if missing:
            hint = ""
            if "imagine_step" in missing and hasattr(cls, "img_step"):
                hint = ("; interface v2 replaced policy_branch and img_step by imagination_start, "
                        "imagination_noise, imagine_step and policy_features")
            raise PluginError(
                f"world model {cls.__module__}.{cls.__qualname__} does not implement "
                f"{', '.join(missing)} of the world-model interface (csdream_cli.world_models.base){hint}"
            )
        return super().__new__(cls)

    def __init__(
        self,
        config: WorldModelConfig,
        obs_shape: tuple[int, int, int],
        action_space: gymnasium.spaces.Space,
    ) -> None:
        super().__init__()
        self.config = config
        self.obs_shape = check_image_shape(tuple(obs_shape))
        self.action_size, self.discrete_actions = action_spec(action_space)

    @classmethod
    def factory(
        cls, params: WorldModelConfig, *, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space
    ) -> Self:
        """A plugin's ``factory``: this model built from its config for ``obs_shape`` images and
        ``action_space`` (``cls(params, obs_shape, action_space)``)."""
        return cls(params, obs_shape, action_space)

    # ----------------------------------------------------------------- acting

    @abc.abstractmethod
    def initial(self, batch_size: int) -> State:
        """The state of ``batch_size`` fresh environments."""

    @abc.abstractmethod
    def encode(self, image: Tensor) -> Tensor:
        """Embedding ``[..., E]`` of uint8 images ``[..., H, W, C]``."""

    @abc.abstractmethod
    def obs_step(self, state: State, prev_action: Tensor, embed: Tensor, is_first: Tensor) -> State:
        """One filtering step ``[N, ...]``: the posterior after ``embed`` given the previous state
        and action, reset to :meth:`initial` where ``is_first``."""

    @abc.abstractmethod
    def policy_features(self, state: State) -> Tensor:
        """``[..., policy_feature_size]``: what the actor, critic, reward and continuation read."""

    # ----------------------------------------------------------------- learning

    @abc.abstractmethod
    def loss(self, batch: Batch) -> tuple[Tensor, dict[str, Tensor], State]:
        """``(loss, metrics, post)``: the scalar loss, its metrics (detached 0-d tensors named
        ``wm/...``) and what :meth:`imagination_start` and the auxiliary losses read (detached)."""

    def auxiliary_updates(self) -> Sequence[AuxiliaryUpdate]:
        """The parameter groups trained by their own optimiser (:class:`AuxiliaryUpdate`); the
        agent asks once, after moving the model to its device. None by default."""
        return ()

    def gradient_clip_groups(self) -> Sequence[tuple[str, Sequence[nn.Parameter]]]:
        """``(name, parameters)`` groups whose gradients the main world-model update clips each to
        its own global norm ``config.grad_clip`` (TIA's code gives each of its models its own
        optimiser and clip, so one model's large gradient does not shrink the other's). They must
        cover every main parameter (those in no :meth:`auxiliary_updates` group) exactly once;
        the agent reports ``wm/grad_norm_<name>`` for each. None (the default): one global clip
        over all main parameters, as DreamerV3."""
        return ()

    def compile_steps(self, compile_step: Callable[[Callable], Callable]) -> list[str]:
        """``agent.compile: steps``: have the model's time loops run ``compile_step(f)`` (a
        compiled ``f``) for the function ``f`` one of their steps runs (the loops stay Python);
        returns the names of what was compiled.

        A compiled step must draw no random numbers itself: its samples' noise is drawn outside
        it, in the order an eager step would draw it, so compiled and eager runs see the same
        random stream. A model without such a step compiles nothing (the default). The agent
        compiles the imagination step itself, :meth:`imagine_step` included."""
        return []

    # ----------------------------------------------------------------- imagination

    def imagination_start(self, post: State, batch: Batch) -> State:
        """Imagination's start states ``[B*T, ...]`` from the ``post`` of :meth:`loss` on
        ``batch``, in the order of ``[B, T]`` flattened, with :data:`TERMINAL_KEY` ``[B*T]``
        (bool: the start is terminal, its first continuation flag is 0). By default every key of
        ``post`` flattened; a model whose imagination state is another returns that."""
        start = {key: flatten_batch(value) for key, value in post.items()}
        start[TERMINAL_KEY] = flatten_batch(batch["is_terminal"])
        return start

    @abc.abstractmethod
    def imagination_noise(self, batch_size: int, device: torch.device | str) -> Noise:
        """The random numbers one :meth:`imagine_step` of ``batch_size`` states draws."""

    @abc.abstractmethod
    def imagine_step(self, state: State, action: Tensor, noise: Noise | None = None) -> State:
        """The next imagination state after ``action`` ``[N, A]`` (``noise``: from
        :meth:`imagination_noise`, drawn here where None)."""

    @abc.abstractmethod
    def reward(self, features: Tensor) -> TwoHot:
        """The reward predicted from policy features (imagination reads its ``mean()``)."""

    @abc.abstractmethod
    def cont(self, features: Tensor) -> Bernoulli:
        """The continuation predicted from policy features (imagination reads its ``mode()``)."""

    # ----------------------------------------------------------------- analysis

    @abc.abstractmethod
    def observe(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None = None
    ) -> tuple[State, State]:
        """``(post, prior)`` ``[B, T, ...]`` over a sequence, from ``state`` (default:
        :meth:`initial`), reset where ``is_first``."""

    def task_irrelevant_features(self, state: State) -> Tensor | None:
        """``[..., F_c]``: the part of a posterior the policy does not read; None (the default)
        for a model without one."""
        return None

    @abc.abstractmethod
    def reconstructions(self, post: State) -> dict[str, Tensor]:
        """Images ``[B, T, H, W, C]`` in ``[0, 1]`` of a posterior sequence by row name: ``joint``
        (the reconstruction) first, then the model's decomposition of it, if any."""

    @abc.abstractmethod
    def imagined_images(self, state: State) -> Tensor:
        """Images ``[..., H, W, C]`` in ``[0, 1]`` of imagination states."""

    # ----------------------------------------------------------------- behaviour

    @property
    def behaviour_feature_size(self) -> int:
        """Width of :meth:`behaviour_features` (the actor's and the critic's input); by default
        :attr:`policy_feature_size`."""
        return self.policy_feature_size

    def behaviour_features(self, state: State, features: Tensor) -> Tensor:
        """``[..., behaviour_feature_size]``: what the actor and the critic read of ``state``, whose
        :meth:`policy_features` are ``features``. ``state`` is an acting posterior ``[N, ...]``, an
        imagination state ``[N, ...]``, or imagination states stacked over a rollout
        ``[H + 1, N, ...]`` (the keys every state of the rollout has: how the critic's loss reads
        them when :meth:`critic_parameters` is not empty). Called inside the imagination step
        (``agent.compile: steps`` compiles it), so on an imagination state it draws no random
        numbers; on a posterior (acting) it may. The actor reads it detached. The default:
        ``features`` itself (DreamerV3: the actor and the critic read the policy features)."""
        return features

    def critic_parameters(self) -> Sequence[nn.Parameter]:
        """The model's parameters trained by the critic's optimiser, with the critic's, on the
        critic's loss (and clipped with them): the agent gives them to no other optimiser, freezes
        them while the actor's loss is built, and reads :meth:`behaviour_features` of the detached
        imagined states again for the critic's loss so that its gradient reaches them (Iso-Dream's
        ``_value_opt`` over the value and attention parameters). None by default."""
        return ()

    def extra_repr(self) -> str:
        params = sum(p.numel() for p in self.parameters())
        return f"obs_shape={self.obs_shape}, action_size={self.action_size}, parameters={params:,}"
