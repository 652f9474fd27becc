"""DreamerV3's RSSM world model (v1, size S), the ``rssm`` plugin and the ``dreamer`` baseline.

One :class:`~csdream_cli.world_models.branch.LatentBranch`: ``h_t = f(h_{t-1}, z_{t-1},
a_{t-1})``, prior ``p(z_t | h_t)``, posterior ``q(z_t | h_t, e_t)``, decoder, reward and
continuation heads on ``[h_t, z_t]``; loss = ELBO with KL balancing and free bits
(paper Sec. 2 / DreamerV3).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import gymnasium
import torch
from pydantic import Field
from torch import Tensor

from ..kernels import SequenceWeightGradients
from ..registry import Variant, WorldModelPlugin
from .base import Batch, WorldModel, WorldModelConfig
from .branch import (
    LatentBranch,
    State,
    clip_action,
    expand_state,
    observe_steps,
    reset_where_first,
    stack_states,
    time_steps,
)
from .distributions import categorical_entropy, kl_balance


class RSSMConfig(WorldModelConfig):
    """DreamerV3 v1 RSSM world model (defaults: size S, ``dmc_vision``)."""

    variant: Literal["dreamer"] = Field("dreamer", description="model variant (DreamerV3 baseline)")
    stoch: int = Field(32, ge=1, description="number of categorical latents")
    classes: int = Field(32, ge=2, description="classes per categorical latent")
    deter: int = Field(512, ge=1, description="GRU recurrent units")
    hidden: int = Field(512, ge=1, description="units of the RSSM's dense layers")
    beta_dyn: float = Field(0.5, ge=0.0, description="weight of the dynamics KL (trains the prior)")
    beta_rep: float = Field(0.1, ge=0.0, description="weight of the representation KL (trains the posterior)")


class RSSMWorldModel(WorldModel):
    """DreamerV3 world model with a single latent branch (see :mod:`.base` for the interface)."""

    config: RSSMConfig

    def __init__(
        self, config: RSSMConfig, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space
    ) -> None:
        super().__init__(config, obs_shape, action_space)
        self.branch = LatentBranch(
            stoch=config.stoch,
            classes=config.classes,
            deter=config.deter,
            hidden=config.hidden,
            action_size=self.action_size,
            posterior_step_size=config.deter,
            embed_size=self.embed_size,
            unimix=config.unimix,
        )
        self._build_heads(self.branch.feature_size, self.branch.feature_size)

    @property
    def policy_branch(self) -> LatentBranch:
        return self.branch

    def initial(self, batch_size: int) -> State:
        return self.branch.initial(batch_size)

    def _filter(
        self,
        prev: State,
        prev_action: Tensor,
        embed_projection: Tensor,
        is_first: Tensor | None,
        initial: State,
        noise: Tensor | None = None,
    ) -> State:
        """``h_t = f(h_{t-1}, z_{t-1}, a_{t-1})``, ``z_t ~ q(z_t | h_t, e_t)``; ``prev_action`` is
        clipped already; ``is_first=None`` means no environment starts an episode here; ``noise``:
        the sample's :meth:`LatentBranch.latent_noise` (drawn here if None)."""
        if is_first is not None:
            prev, prev_action = reset_where_first(prev, initial, prev_action, is_first)
        deter = self.branch.history(prev["stoch"], prev["deter"], prev_action)
        logit, stoch, _ = self.branch.posterior(deter, embed_projection, noise)
        return {"deter": deter, "stoch": stoch, "logit": logit}

    def compile_steps(self, compile_step: Callable[[Callable], Callable]) -> list[str]:
        """The observe loop runs ``compile_step(self._filter)``."""
        self._observe_step = compile_step(self._filter)
        return ["_filter"]

    def observe(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None = None
    ) -> tuple[State, State]:
        initial = self.initial(1)
        batch = is_first.shape[0]
        state = expand_state(initial, batch) if state is None else {k: state[k] for k in initial}
        projection = time_steps(self.branch.obs_out.project_embed(embed))
        actions, firsts = observe_steps(action, is_first)
        posts = []
        step = self._observe_step or self._filter
        with SequenceWeightGradients(self.branch):  # one weight-gradient matmul per layer, not T
            for prev_action, proj, first in zip(actions, projection, firsts):
                noise = self.branch.latent_noise(batch, proj.device)  # drawn outside a compiled step
                state = step(state, prev_action, proj, first, initial, noise)
                posts.append(state)
        post = stack_states(posts)
        prior = {"deter": post["deter"], "logit": self.branch.prior_logits(post["deter"])}
        return post, prior

    def obs_step(self, state: State, prev_action: Tensor, embed: Tensor, is_first: Tensor) -> State:
        initial = self.initial(1)
        state = {k: state[k] for k in initial}
        projection = self.branch.obs_out.project_embed(embed)
        return self._filter(state, clip_action(prev_action), projection, is_first, initial)

    def task_irrelevant_features(self, state: State) -> None:
        """The RSSM has no task-irrelevant latent: always ``None``."""

    def decoder_features(self, state: State, zero_s: bool = False, zero_c: bool = False) -> Tensor:
        """``[h, flatten(z)]``; ``zero_s`` zeroes them, ``zero_c`` is a no-op (no c-branch)."""
        features = self.policy_features(state)
        return torch.zeros_like(features) if zero_s else features

    def latent_losses(
        self, embed: Tensor, batch: Batch
    ) -> tuple[State, dict[str, tuple[float, Tensor]], dict[str, Tensor]]:
        """KL balancing with free bits: ``beta_dyn max(free, KL[sg(q)||p]) + beta_rep max(free,
        KL[q||sg(p)])`` per time step (DreamerV3; paper Eq. 9-10 for one branch)."""
        cfg = self.config
        post, prior = self.observe(embed, batch["action"], batch["is_first"])
        dyn, rep = kl_balance(post["logit"], prior["logit"], cfg.kl_free)
        terms = {"wm/kl_dyn": (cfg.beta_dyn, dyn), "wm/kl_rep": (cfg.beta_rep, rep)}
        metrics = {"wm/prior_entropy": categorical_entropy(prior["logit"].detach()).mean()}
        return post, terms, metrics


def factory(
    params: RSSMConfig, *, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space
) -> RSSMWorldModel:
    """Build the DreamerV3 RSSM world model for ``obs_shape`` images and ``action_space``."""
    return RSSMWorldModel(params, obs_shape, action_space)


PLUGIN = WorldModelPlugin(
    name="rssm",
    config=RSSMConfig,
    factory=factory,
    description="DreamerV3 RSSM world model (v1, size S): the Dreamer baseline",
    variants=(Variant("dreamer", "Dreamer", {"variant": "dreamer"}),),
)
