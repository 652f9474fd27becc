"""DreamerV3's RSSM world model (v1, size S), the ``rssm`` plugin and the ``dreamer`` baseline.

One :class:`~csdream_cli.world_models.branch.LatentBranch`: ``h_t = f(h_{t-1}, z_{t-1},
a_{t-1})``, prior ``p(z_t | h_t)``, posterior ``q(z_t | h_t, e_t)``, decoder, reward and
continuation heads on ``[h_t, z_t]``; loss = ELBO with KL balancing and free bits
(paper Sec. 2 / DreamerV3).
"""

from __future__ import annotations

import gymnasium
import torch
from torch import Tensor

from .base import Batch
from .branch import LatentBranch, State, reset_where_first
from .distributions import categorical_entropy, kl_balance
from .elbo import ElboWorldModel, LossTerms
from .filtering import FilteringWorldModel
from .imagination import PolicyBranchImagination
from .plugins.rssm import PLUGIN, RSSMConfig  # the config and PLUGIN, torch-free

__all__ = ["PLUGIN", "RSSMConfig", "RSSMWorldModel", "factory"]


class RSSMWorldModel(FilteringWorldModel, PolicyBranchImagination, ElboWorldModel):
    """DreamerV3 world model with a single latent branch (see :mod:`.base` for the interface,
    :mod:`.filtering` for the observe loop, :mod:`.imagination` for imagination, :mod:`.elbo`
    for the loss)."""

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

    @property
    def latent_branches(self) -> tuple[LatentBranch]:
        return (self.branch,)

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
    ) -> tuple[State, tuple[()]]:
        """``h_t = f(h_{t-1}, z_{t-1}, a_{t-1})``, ``z_t ~ q(z_t | h_t, e_t)``; ``prev_action`` is
        clipped already; ``is_first=None`` means no environment starts an episode here; ``noise``:
        the sample's :meth:`LatentBranch.latent_noise` (drawn here if None). No extras."""
        if is_first is not None:
            prev, prev_action = reset_where_first(prev, initial, prev_action, is_first)
        deter = self.branch.history(prev["stoch"], prev["deter"], prev_action)
        logit, stoch, _ = self.branch.posterior(deter, embed_projection, noise)
        return {"deter": deter, "stoch": stoch, "logit": logit}, ()

    def _priors(self, post: State) -> State:
        """``p(z_t | h_t)``."""
        return {"deter": post["deter"], "logit": self.branch.prior_logits(post["deter"])}

    def task_irrelevant_features(self, state: State) -> None:
        """The RSSM has no task-irrelevant latent: always ``None``."""

    def decoder_features(self, state: State, zero_s: bool = False, zero_c: bool = False) -> Tensor:
        """``[h, flatten(z)]``; ``zero_s`` zeroes them, ``zero_c`` is a no-op (no c-branch)."""
        features = self.policy_features(state)
        return torch.zeros_like(features) if zero_s else features

    def latent_losses(self, embed: Tensor, batch: Batch) -> tuple[State, LossTerms, dict[str, Tensor]]:
        """KL balancing with free bits: ``beta_dyn max(free, KL[sg(q)||p]) + beta_rep max(free,
        KL[q||sg(p)])`` per time step (DreamerV3; paper Eq. 9-10 for one branch)."""
        cfg = self.config
        post, prior = self.observe(embed, batch["action"], batch["is_first"])
        dyn, rep = kl_balance(post["logit"], prior["logit"], cfg.kl_free)
        terms = {"wm/kl_dyn": (cfg.beta_dyn, dyn), "wm/kl_rep": (cfg.beta_rep, rep)}
        metrics = {"wm/prior_entropy": categorical_entropy(prior["logit"].detach()).mean()}
        return post, terms, metrics


#: Build the DreamerV3 RSSM world model: ``factory(params, *, obs_shape, action_space)``.
factory = RSSMWorldModel.factory
