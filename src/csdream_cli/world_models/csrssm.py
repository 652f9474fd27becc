"""The Collider-structure RSSM (CsRSSM, paper Sec. 4, Eq. 3-10, Appendix D.2-D.3): ``csrssm``.

Two :class:`~csdream_cli.world_models.branch.LatentBranch` es (Eq. 3):

* task-irrelevant history ``h^c_t = f(h^c_{t-1}, c_{t-1})`` -- no action input -- and prior
  ``p(c_t | h^c_t)``;
* task-relevant history ``h^s_t = f(h^s_{t-1}, s_{t-1}, a_{t-1})`` and prior ``p(s_t | h^s_t)``;
* collider inference (Eq. 2): first ``q(c_t | h^c_t, h^s_t, e_t)``, then ``q(s_t | h^c_t,
  h^s_t, c_t, e_t)`` with the c-sample concatenated to the s-posterior's input (D.2);
* decoder ``p(o_t | h^s, s, h^c, c)`` on the concatenated features; reward and continuation on
  ``(h^s, s)`` only;
* loss ``L_ELBO + lambda L_MI`` (Eq. 6): Eq. 4 with each branch's KL balanced as Eq. 9-10, and the
  conditional-MI upper bound ``L_MI = KL[q_phi(s_t | c_t, h^c, h^s, o_t) || q_xi(s_t |
  sg(h^c, h^s, e_t))]`` (Eq. 5).

q_xi (D.2: "we utilize the part network of c_t to get the embedding of (h^c_t, h^s_t, o_t), and we use
the embedding to get the variational approximate distribution after a linear layer") can be read
two ways, both offered by ``mi_estimator``: ``c_hidden`` (the default) is one linear layer on the
*detached output* of the c-posterior's hidden layer, so xi is that linear layer and q_xi shares the
c-posterior's features; ``own_trunk`` gives q_xi its own copy of that network (Linear + LayerNorm +
SiLU, ``c_hidden`` units) on ``sg(h^c_t, h^s_t, e_t)`` before the linear layer, so xi learns its
own features. In both, the inputs are detached: L_MI reaches phi only through q_phi.

Variants: ``csdreamer`` (all of the above), ``no_mi`` (no ``L_MI`` and no ``q_xi``; D.3 "w/o MI")
and ``no_cd`` (``q(c_t | h^c_t, e_t)``, ``q(s_t | h^s_t, e_t)``, ELBO only; D.3 "w/o CD").
"""

from __future__ import annotations

import gymnasium
import torch
from torch import Tensor, nn

from .base import Batch
from .blocks import DenseNormAct, output_linear, to_compute_dtype
from .branch import LatentBranch, State, reset_where_first
from .distributions import categorical_entropy, categorical_kl, kl_balance, unimix_logits
from .elbo import ElboWorldModel, LossTerms
from .filtering import FilteringWorldModel
from .imagination import PolicyBranchImagination
from .plugins.csrssm import PLUGIN, CsRSSMConfig  # the config and PLUGIN, torch-free

__all__ = ["C_PREFIX", "PLUGIN", "CsRSSMConfig", "CsRSSMWorldModel", "collider_kl_terms", "factory"]

#: State keys of the task-irrelevant branch (its branch keys with this prefix).
C_PREFIX = "c_"


class CsRSSMWorldModel(FilteringWorldModel, PolicyBranchImagination, ElboWorldModel):
    """CsRSSM (see module docstring; interface in :mod:`.base`, observe loop in :mod:`.filtering`,
    imagination in the s-branch by :mod:`.imagination`, loss parts in :mod:`.elbo`)."""

    config: CsRSSMConfig

    def __init__(
        self, config: CsRSSMConfig, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space
    ) -> None:
        super().__init__(config, obs_shape, action_space)
        cfg = config
        self.collider = cfg.variant != "no_cd"
        c_latent = cfg.c_stoch * cfg.c_classes
        histories = cfg.c_deter + cfg.s_deter
        self.c_branch = LatentBranch(
            stoch=cfg.c_stoch,
            classes=cfg.c_classes,
            deter=cfg.c_deter,
            hidden=cfg.c_hidden,
            action_size=0,  # Eq. 3: h^c_t = f(h^c_{t-1}, c_{t-1}), the noise ignores actions
            posterior_step_size=histories if self.collider else cfg.c_deter,
            embed_size=self.embed_size,
            unimix=cfg.unimix,
        )
        self.s_branch = LatentBranch(
            stoch=cfg.s_stoch,
            classes=cfg.s_classes,
            deter=cfg.s_deter,
            hidden=cfg.s_hidden,
            action_size=self.action_size,
            posterior_step_size=histories + c_latent if self.collider else cfg.s_deter,
            embed_size=self.embed_size,
            unimix=cfg.unimix,
        )
        #: lambda of Eq. 6 actually applied (0 for ``no_mi`` and ``no_cd``).
        self.mi_weight = cfg.lambda_mi if cfg.variant == "csdreamer" else 0.0
        #: q_xi (D.2, ``mi_estimator``): a linear layer on the detached c-posterior hidden features, or
        #: its own hidden layer on sg(h^c, h^s, e_t) and then the linear layer; absent at lambda 0.
        self.variational_estimator: nn.Module | None = None
        if self.mi_weight > 0:
            head = output_linear(cfg.c_hidden, cfg.s_stoch * cfg.s_classes, 1.0)
            self.variational_estimator = (
                head if cfg.mi_estimator == "c_hidden"
                else nn.Sequential(DenseNormAct(histories + self.embed_size, cfg.c_hidden), head)
            )
        self._build_heads(self.s_branch.feature_size, self.s_branch.feature_size + self.c_branch.feature_size)

    @property
    def policy_branch(self) -> LatentBranch:
        return self.s_branch

    @property
    def latent_branches(self) -> tuple[LatentBranch, LatentBranch]:
        """``(c_branch, s_branch)``: the collider infers c_t first (Eq. 2)."""
        return self.c_branch, self.s_branch

    def initial(self, batch_size: int) -> State:
        state = self.s_branch.initial(batch_size)
        state.update({C_PREFIX + k: v for k, v in self.c_branch.initial(batch_size).items()})
        return state

    # ------------------------------------------------------------------ inference (Eq. 3)

    def _filter(
        self,
        prev: State,
        prev_action: Tensor,
        c_projection: Tensor,
        s_projection: Tensor,
        is_first: Tensor | None,
        initial: State,
        c_noise: Tensor | None = None,
        s_noise: Tensor | None = None,
    ) -> tuple[State, tuple[Tensor]]:
        """One collider-structure filtering step; returns the posterior and, as its one extra, the
        c-posterior's hidden features (the input of q_xi, D.2). ``prev_action`` is clipped already;
        ``is_first=None`` means no environment starts an episode here; ``c_noise``/``s_noise``:
        the two samples' :meth:`LatentBranch.latent_noise` (drawn here if None, c first)."""
        if is_first is not None:
            prev, prev_action = reset_where_first(prev, initial, prev_action, is_first)
        h_c = self.c_branch.history(prev["c_stoch"], prev["c_deter"])  # no action (Eq. 3)
        h_s = self.s_branch.history(prev["stoch"], prev["deter"], prev_action)
        if self.collider:
            histories = torch.cat([h_c, h_s], -1)
            c_logit, c, c_hidden = self.c_branch.posterior(histories, c_projection, c_noise)  # q(c_t | h^c, h^s, e_t)
            s_inputs = torch.cat([histories, c.flatten(-2)], -1)  # q(s_t | h^c, h^s, c_t, e_t)
        else:
            c_logit, c, c_hidden = self.c_branch.posterior(h_c, c_projection, c_noise)  # q(c_t | h^c, e_t)
            s_inputs = h_s  # q(s_t | h^s, e_t)
        s_logit, s, _ = self.s_branch.posterior(s_inputs, s_projection, s_noise)
        post = {
            "deter": h_s,
            "stoch": s,
            "logit": s_logit,
            "c_deter": h_c,
            "c_stoch": c,
            "c_logit": c_logit,
        }
        return post, (c_hidden,)

    def _priors(self, post: State) -> State:
        """``p(s_t | h^s_t)`` and ``p(c_t | h^c_t)`` (Eq. 3)."""
        return {
            "deter": post["deter"],
            "logit": self.s_branch.prior_logits(post["deter"]),  # p(s_t | h^s_t)
            "c_deter": post["c_deter"],
            "c_logit": self.c_branch.prior_logits(post["c_deter"]),  # p(c_t | h^c_t)
        }

    def observe_with_hidden(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None = None
    ) -> tuple[State, State, Tensor]:
        """:meth:`observe` plus the c-posterior hidden features ``[B, T, c_hidden]`` of
        ``(h^c_t, h^s_t, e_t)`` that q_xi reads (D.2)."""
        post, prior, (hidden,) = self.observe_sequence(embed, action, is_first, state)
        return post, prior, hidden

    # ------------------------------------------------------------------ features

    def task_irrelevant_features(self, state: State) -> Tensor:
        """``[h^c, flatten(c)]``."""
        return to_compute_dtype(torch.cat([state["c_deter"], state["c_stoch"].flatten(-2)], -1))

    def decoder_features(self, state: State, zero_s: bool = False, zero_c: bool = False) -> Tensor:
        """``[h^s, s, h^c, c]`` for ``p(o_t | h^s, s, h^c, c)`` (Eq. 3); ``zero_s``/``zero_c``
        zero one part (paper Sec. 5.4, ``p(o | 0, 0, h^c, c)`` and ``p(o | h^s, s, 0, 0)``).
        With ``zero_c`` the c-keys are not read, so an imagination state (which has none) decodes too."""
        s_features = self.policy_features(state)
        if zero_c:
            c_features = s_features.new_zeros(*s_features.shape[:-1], self.c_branch.feature_size)
        else:
            c_features = self.task_irrelevant_features(state)
        if zero_s:
            s_features = torch.zeros_like(s_features)
        return torch.cat([s_features, c_features], -1)

    # ------------------------------------------------------------------ losses

    def variational_input(self, post: State, c_hidden: Tensor, embed: Tensor) -> Tensor:
        """What q_xi reads (``mi_estimator``): the c-posterior hidden features of ``(h^c_t, h^s_t,
        e_t)`` (``c_hidden``), or ``(h^c_t, h^s_t, e_t)`` themselves (``own_trunk``); detached in
        :meth:`variational_logits`."""
        if self.config.mi_estimator == "c_hidden":
            return c_hidden
        return torch.cat([post["c_deter"], post["deter"], to_compute_dtype(embed)], -1)

    def variational_logits(self, q_input: Tensor) -> Tensor:
        """q_xi(s_t | sg(h^c_t, h^s_t, e_t)) logits (Eq. 5, D.2): :meth:`variational_input`, detached,
        through q_xi (a linear layer, or its own hidden layer and a linear layer), unimixed."""
        assert self.variational_estimator is not None, "q_xi exists only for csdreamer with lambda_mi > 0"
        logit = self.variational_estimator(q_input.detach())
        return unimix_logits(
            logit.reshape(*q_input.shape[:-1], self.config.s_stoch, self.config.s_classes), self.config.unimix
        )

    def mi_upper_bound(self, s_logit: Tensor, q_input: Tensor) -> Tensor:
        """L_MI per time step, ``KL[q_phi(s_t | c_t, h^c, h^s, o_t) || q_xi(s_t | sg(h^c, h^s, e_t))]``
        summed over the latents (Eq. 5).

        How xi is trained (Algorithm 1: "update phi and xi" with Eq. 6): both sides of the KL get
        gradients from ``lambda * L_MI``, so the one loss trains q_xi toward q_phi (xi learns the
        c-free approximation of the s-posterior, the variational distribution of Eq. 8) and
        pushes q_phi toward q_xi (the decoupling regularisation). q_xi's inputs are detached
        (D.2), so through q_xi the loss reaches xi only -- never the encoder, the GRUs or the
        c-posterior; it reaches phi only through q_phi(s | ...). xi is optimised by the world
        model's optimiser.
        """
        return categorical_kl(s_logit, self.variational_logits(q_input))

    def latent_losses(self, embed: Tensor, batch: Batch) -> tuple[State, LossTerms, dict[str, Tensor]]:
        """Both branches' KL terms of Eq. 4 balanced as Eq. 9-10, plus ``lambda L_MI`` (Eq. 5-6)."""
        post, prior, c_hidden = self.observe_with_hidden(embed, batch["action"], batch["is_first"])
        terms, metrics = collider_kl_terms(self.config, post, prior)
        if self.variational_estimator is not None:
            q_input = self.variational_input(post, c_hidden, embed)
            terms["wm/mi_upper_bound"] = (self.mi_weight, self.mi_upper_bound(post["logit"], q_input))
        return post, terms, metrics


def collider_kl_terms(cfg: CsRSSMConfig, post: State, prior: State) -> tuple[LossTerms, dict[str, Tensor]]:
    """The s- and c-branch KL terms of Eq. 4, each balanced as Eq. 9-10 (``beta_dyn``/``beta_rep``
    per branch, free bits ``kl_free``), and the entropies that watch them (no gradient); shared
    by CsRSSM and CsTSSM (App. E.7), whose states carry ``logit`` (s) and ``c_logit`` (c)."""
    dyn_s, rep_s = kl_balance(post["logit"], prior["logit"], cfg.kl_free)
    dyn_c, rep_c = kl_balance(post["c_logit"], prior["c_logit"], cfg.kl_free)
    terms = {
        "wm/kl_dyn_s": (cfg.beta_dyn_s, dyn_s),
        "wm/kl_rep_s": (cfg.beta_rep_s, rep_s),
        "wm/kl_dyn_c": (cfg.beta_dyn_c, dyn_c),
        "wm/kl_rep_c": (cfg.beta_rep_c, rep_c),
    }
    with torch.no_grad():
        metrics = {
            "wm/prior_entropy": categorical_entropy(prior["logit"]).mean(),
            "wm/c_post_entropy": categorical_entropy(post["c_logit"]).mean(),
            "wm/c_prior_entropy": categorical_entropy(prior["c_logit"]).mean(),
        }
    return terms, metrics


#: Build the CsRSSM world model: ``factory(params, *, obs_shape, action_space)``.
factory = CsRSSMWorldModel.factory
