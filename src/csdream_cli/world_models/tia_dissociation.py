"""TIA's reward dissociation (Fu et al. 2021, Sec. 4.3): heads on the distractor features trained
to their optimum, whose losses the distractor model then ascends.

Each adversarial head -- the reward head always; on Atari (TIA's ``DreamerV2/models.py``
``WorldModel``, ``disen_heads['discount']``) a continuation head too -- is an
:class:`~.base.AuxiliaryUpdate` with its own Adam: ``num_reward_opt_iters`` steps per update on the
*detached* distractor features (TIA ``_disen_reward_opt``, ``_disen_heads_opt``). The world
model's main loss then carries ``- weight * NLL(head | distractor features)`` with the head frozen,
so only the distractor model climbs it (:meth:`RewardDissociation.adversarial_terms`).

Weights (TIA's configs): reward ``disen_neg_rew_scale`` 2e4 on DMC (``Dreamer/train_configs/tia.yaml``),
2000 on Atari (``disen_reward_scale``); continuation ``disen_neg_cont_scale`` 2000 on Atari
(``disen_discount_scale``), 0 on DMC, where TIA has no continuation head (``pcont`` off) and this
head is not built.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

from .base import AuxiliaryUpdate, Batch
from .blocks import to_compute_dtype
from .branch import LatentBranch, State, expand_state, observe_steps, reset_where_first, time_steps
from .distributions import Bernoulli, TwoHot
from .heads import BernoulliHead, TwoHotHead
from .tia_parts import OwnEmbeddingTrunk


class RewardDissociation:
    """The adversarial heads of :class:`~.tia.TIAWorldModel` (module docstring). The host model
    provides ``config`` (TIA's fields), ``distractor_encoder``, ``distractor_branch``,
    ``_frame_chunks`` and ``task_irrelevant_features``."""

    #: the host's :class:`~.tia.TIAConfig` (typed loosely: that module imports this one)
    config: Any
    distractor_branch: LatentBranch
    distractor_encoder: torch.nn.Module
    _frame_chunks: Callable[[Tensor], tuple[Tensor, ...]]
    task_irrelevant_features: Callable[[State], Tensor]

    def _build_adversaries(self, distractor_size: int) -> None:
        """The distractor reward head (always) and continuation head (``disen_neg_cont_scale`` > 0),
        the task heads' MLPs (TIA ``models.DenseDecoder`` for both)."""
        cfg = self.config
        self.distractor_reward_head = TwoHotHead(distractor_size, cfg.mlp_units, cfg.mlp_layers,
                                                 cfg.reward_bins, 0.0)
        self.distractor_cont_head = (BernoulliHead(distractor_size, cfg.mlp_units, cfg.mlp_layers, 1.0)
                                     if cfg.disen_neg_cont_scale > 0 else None)
        #: ``reward_opt_when: before``: per head, its inner loop's calls so far and detached features
        self._inner_calls: dict[str, int] = {}
        self._inner_features: dict[str, Tensor] = {}

    def distractor_reward(self, features: Tensor) -> TwoHot:
        """The adversary's reward ``p(r_t | h^-_t, z^-_t)`` from distractor features (Sec. 4.3)."""
        return self.distractor_reward_head(features)

    def distractor_cont(self, features: Tensor) -> Bernoulli:
        """The adversary's continuation ``p(x_t | h^-_t, z^-_t)`` (TIA's Atari ``disen_heads['discount']``)."""
        assert self.distractor_cont_head is not None, "built only with disen_neg_cont_scale > 0"
        return self.distractor_cont_head(features)

    def adversarial_terms(self, distractor: Tensor, batch: Batch) -> dict[str, tuple[float, Tensor]]:
        """The main loss's ascended terms ``(-weight, NLL)`` per step: ``wm/disen_reward`` (TIA
        ``reward_like_disen * disen_neg_rew_scale``) and, with the head, ``wm/disen_cont``."""
        cfg = self.config
        terms = {"wm/disen_reward": (-cfg.disen_neg_rew_scale,
                                     -self.distractor_reward(distractor).log_prob(batch["reward"]))}
        if self.distractor_cont_head is not None:
            cont_target = 1.0 - batch["is_terminal"].float()
            terms["wm/disen_cont"] = (-cfg.disen_neg_cont_scale,
                                      -self.distractor_cont(distractor).log_prob(cont_target))
        return terms

    def auxiliary_updates(self) -> Sequence[AuxiliaryUpdate]:
        """Each adversarial head trained to its optimum by its own Adam (TIA ``_disen_reward_opt``;
        Atari ``_disen_heads_opt``, one per head), ``num_reward_opt_iters`` steps per update."""
        cfg = self.config
        options = dict(lr=cfg.disen_reward_lr, eps=cfg.disen_reward_eps,
                       grad_clip=cfg.disen_reward_grad_clip, iterations=cfg.num_reward_opt_iters,
                       when=cfg.reward_opt_when)
        updates = [AuxiliaryUpdate("disen_reward", tuple(self.distractor_reward_head.parameters()),
                                   self.distractor_reward_loss, **options)]
        if self.distractor_cont_head is not None:
            updates.append(AuxiliaryUpdate("disen_cont", tuple(self.distractor_cont_head.parameters()),
                                           self.distractor_cont_loss, **options))
        return tuple(updates)

    def distractor_reward_loss(self, batch: Batch, post: State | None) -> tuple[Tensor, dict[str, Tensor]]:
        """The reward head's NLL on detached distractor features (TIA ``reward_loss_disen`` on
        ``stop_gradient(feat_disen)``)."""
        features = self._detached_features("disen_reward", batch, post)
        return -self.distractor_reward(features).log_prob(batch["reward"]).mean(), {}

    def distractor_cont_loss(self, batch: Batch, post: State | None) -> tuple[Tensor, dict[str, Tensor]]:
        """The continuation head's NLL on detached distractor features (TIA Atari ``loss_disen['discount']``)."""
        features = self._detached_features("disen_cont", batch, post)
        return -self.distractor_cont(features).log_prob(1.0 - batch["is_terminal"].float()).mean(), {}

    def _detached_features(self, head: str, batch: Batch, post: State | None) -> Tensor:
        """The distractor features a head's inner loop trains on: of ``post`` (``after``), or of
        this batch's distractor posterior, inferred once per inner loop of each head (``before``)."""
        if post is not None:
            return self.task_irrelevant_features(post).detach()
        calls = self._inner_calls.get(head, 0)
        if calls % self.config.num_reward_opt_iters == 0 or head not in self._inner_features:
            self._inner_features[head] = self.distractor_features(batch)
        self._inner_calls[head] = calls + 1
        return self._inner_features[head]

    @torch.no_grad()
    def distractor_features(self, batch: Batch) -> Tensor:
        """The distractor stream's posterior features ``[B, T, F]`` of a batch (the distractor
        encoder and RSSM alone, no gradient; the same filtering as the model's observe loop)."""
        branch = self.distractor_branch
        image = batch["image"]
        frames = image.reshape(-1, *image.shape[-3:])
        embed = torch.cat([self.distractor_encoder(c) for c in self._frame_chunks(frames)]).reshape(*image.shape[:2], -1)
        assert isinstance(branch.obs_out, OwnEmbeddingTrunk)
        projections = time_steps(branch.obs_out.project_own(embed))
        actions, firsts = observe_steps(batch["action"], batch["is_first"])
        initial = branch.initial(1)
        state = expand_state(initial, image.shape[0])
        features = []
        for action, first, projection in zip(actions, firsts, projections):
            if first is not None:
                state, action = reset_where_first(state, initial, action, first)
            deter = branch.history(state["stoch"], state["deter"], action)
            logit, stoch, _ = branch.posterior(deter, projection)
            state = {"deter": deter, "stoch": stoch, "logit": logit}
            features.append(torch.cat([deter, stoch.flatten(-2)], -1))
        return to_compute_dtype(torch.stack(features, 1))
