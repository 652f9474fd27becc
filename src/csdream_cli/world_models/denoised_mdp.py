"""Denoised MDP (Wang et al. 2022, "Denoised MDPs: Learning World Models Better Than the World
Itself", ICML; code: facebookresearch/denoised_mdp @bc68709) as the ``denoised_mdp`` backend.

What x, y and z mean (the paper's Figure 2 as its code and README implement it; **not** issue 23's
wording, which calls y "controllable, reward-irrelevant" and z "uncontrollable"):

* ``x`` -- controllable and reward-relevant (the signal): ``p(x_t | x_{t-1}, a_{t-1})``;
* ``y`` -- uncontrollable (in Figure 2c: uncontrollable and reward-relevant):
  ``p(y_t | y_{t-1})``, no action (``transition.py``: ``y_state_pre_rnn`` reads ``y`` only);
* ``z`` -- reward-irrelevant, possibly controllable: ``p(z_t | x_t, [y_t], z_{t-1}, a_{t-1})``
  (``z_state_action_x_pre_rnn`` reads ``[h^x_t, x_t, z_{t-1}, a_{t-1}]`` and, with
  ``z_prior_uses_y``, ``[h^y_t, y_t]`` -- the *current* x and y).

Posteriors (``transition.py``, verified): ``q(x_t, y_t | h^x_t, h^y_t, h^z_{t-1}, z_{t-1}, o_t)``
and ``q(z_t | h^x_t, x_t, h^y_t, y_t, h^z_t, o_t)``. One decoder ``p(o_t | x, y, z)``; reward
``r_t = r_x(x_t) + r_y(y_t)`` (``reward.py``); the actor, the critic and imagination use ``x``
only (``actor.py``/``value.py`` read ``x_feature``; ``imagine_ahead_noiseless`` rolls out the x
prior alone and predicts the reward ``r_x``). The loss (``learning/model.py``) is the ELBO with
the KL term of each group weighted ``alpha * beta_g`` (``KLLoss``). With ``y`` and ``z`` of size
0 it is Dreamer. The code's default is the **Figure 2b** variant (``z`` absent, ``y`` holding
everything uncontrollable); ``z_stoch``/``z_deter`` > 0 gives Figure 2c.

Backbone (one for all baselines): DreamerV3's machinery where the paper used Dreamer v1. Each
group is a :class:`~.branch.LatentBranch` (32x32-style discrete latents, unimix 1%,
straight-through samples, LayerNorm GRU, learned initial state), the symlog two-hot reward head,
the Bernoulli continuation head, KL balancing with free bits, the agent's return normalisation.

How the KL weighting meets KL balancing: group ``g``'s two DreamerV3 terms are weighted
``alpha * beta_g * beta_dyn`` (``max(free_g, KL[sg(q_g) || p_g])``) and ``alpha * beta_g *
beta_rep`` (``max(free_g, KL[q_g || sg(p_g)])``): the paper's ``alpha * beta_g * KL_g`` with
DreamerV3's split of each KL into its prior-training and posterior-training halves.

How the reward ``r_x(x) + r_y(y)`` is modelled: ``r_x`` is DreamerV3's two-hot head on the x
features (what imagination reads) and ``r_y`` a scalar head on the y features (the code's
``RewardMeanNetwork``: a mean). The distribution of the sum ``r = r_x + r_y`` with ``r_y``
given is the two-hot distribution of ``r_x`` shifted by ``r_y``, so its log-likelihood is exact:
``log p(r_t | x_t, y_t) = log TwoHot_x(r_t - r_y(y_t))``. Its gradient reaches ``r_y`` through the
two-hot interpolation weights of the shifted target: the slope of ``r_x``'s log-density, which is
zero while that distribution is uniform (the zero-initialised head's first update), not after.
(A two-hot distribution of a sum of two two-hot variables has no closed form on the same symlog
bins; the code itself sums two means under a unit Gaussian.)

Carried over from the paper's code (value, file):

* ``alpha = 1`` (64x64 DMC; README "Hyperparameter choice"), ``beta_x = 1``, ``beta_y = beta_z =
  0.25`` (``learning/model.py`` ``KLLoss.Config``; README: beta in (0, 1), smaller => stronger
  regularisation), ``free_nats_y = free_nats_z = 0`` (same file);
* ``z_prior_uses_y = True`` and the Figure 2b sizes: ``y`` as large as ``x``, ``z`` absent
  (``agents/denoised_mdp.py`` ``TransitionModelConfig``: x 120/20, y 120/20, z 0/0);
* which prior and posterior reads what (``networks/transition.py``), the decoder on ``[x, y, z]``
  (``observation_model_parser``), the reward sum and the x-only reward of imagination
  (``networks/reward.py``, ``imagine_ahead_noiseless``), policy and value on ``x``.

Changed (and why): Gaussian latents (``min_stddev 0.1``) -> DreamerV3 discrete latents; the
sizes -> DreamerV3 size S for ``x`` (``deter 512, stoch 32 x 32``) and the same for ``y``;
``free_nats_x 3`` (Dreamer v1, Gaussian) -> DreamerV3's ``kl_free = 1`` with its ``beta_dyn
0.5``/``beta_rep 0.1`` balance; ELU/ReLU MLPs -> LayerNorm + SiLU; the one shared hidden layer of
the xy posterior -> one hidden layer per group on the same inputs (the same factorisation
``q(x_t | .) q(y_t | .)``: the code's Gaussian is diagonal); the z prior's 2-layer pre-GRU MLP ->
DreamerV3's one ``img_in`` layer; Gaussian reward ``N(r_x + r_y, 1)`` and image likelihoods ->
the two-hot reward above and DreamerV3's MSE image term; zero initial state -> DreamerV3's learned
one; Adam lr 6e-4/clip 100 -> the shared world-model optimiser (1e-4, clip 1000). Not carried
over: ``beta_free_nats_x`` (the B.1.2 alternative free-nats split) and the SAC policy option.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import torch
from torch import Tensor, nn

from .base import Batch
from .blocks import MLP, output_linear, to_compute_dtype
from .branch import LatentBranch, State, reset_where_first
from .distributions import categorical_entropy, kl_balance
from .elbo import ElboWorldModel, LossTerms
from .filtering import FilteringWorldModel
from .imagination import PolicyBranchImagination
from .plugins.denoised_mdp import PLUGIN, DenoisedMDPConfig  # the config and PLUGIN, torch-free

__all__ = ["GROUPS", "PLUGIN", "PREFIX", "DenoisedMDPConfig", "DenoisedMDPWorldModel", "ScalarHead", "factory"]

#: The latent groups in the order the filtering step samples them, and their state-key prefixes
#: (x, the policy's latent, keeps the plain ``deter``/``stoch``/``logit`` keys).
GROUPS = ("x", "y", "z")
PREFIX = {"x": "", "y": "y_", "z": "z_"}


class ScalarHead(nn.Module):
    """MLP -> one unit with a zero-initialised output layer (v1 ``outscale 0``, as the reward
    head): the code's ``RewardMeanNetwork`` of ``r_y``, a mean."""

    def __init__(self, in_features: int, units: int, layers: int) -> None:
        super().__init__()
        self.trunk = MLP(in_features, units, layers)
        self.out = output_linear(self.trunk.out_features, 1, 0.0)

    def forward(self, features: Tensor) -> Tensor:
        return self.out(self.trunk(features)).squeeze(-1).float()


class DenoisedMDPWorldModel(FilteringWorldModel, PolicyBranchImagination, ElboWorldModel):
    """Denoised MDP (module docstring): interface in :mod:`.base`, observe loop in
    :mod:`.filtering`, x-only imagination in :mod:`.imagination`, loss parts in :mod:`.elbo`."""

    config: DenoisedMDPConfig

    def __init__(
        self, config: DenoisedMDPConfig, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space
    ) -> None:
        super().__init__(config, obs_shape, action_space)
        cfg = config
        size = {g: (getattr(cfg, f"{g}_deter"), getattr(cfg, f"{g}_stoch") * getattr(cfg, f"{g}_classes"))
                if cfg.has(g) else (0, 0) for g in GROUPS}
        feature = {g: sum(size[g]) for g in GROUPS}
        # q(x_t, y_t | h^x_t, h^y_t, h^z_{t-1}, z_{t-1}, o_t): both read the same step inputs
        xy_inputs = size["x"][0] + size["y"][0] + feature["z"]
        self.uses_y = cfg.z_prior_uses_y and cfg.has("y")
        # created in the order of rssm's one branch and heads, so that y = z = 0 builds the same parameters
        self.x_branch = self._branch("x", self.action_size, xy_inputs)  # p(x_t | x_{t-1}, a_{t-1})
        self.y_branch = self._branch("y", 0, xy_inputs) if cfg.has("y") else None  # p(y_t | y_{t-1}): no action
        # p(z_t | h^x_t, x_t, [h^y_t, y_t], z_{t-1}, a_{t-1}); q(z_t | h^x_t, x_t, h^y_t, y_t, h^z_t, o_t)
        z_reads = self.action_size + feature["x"] + (feature["y"] if self.uses_y else 0)
        z_posterior = feature["x"] + feature["y"] + size["z"][0]
        self.z_branch = self._branch("z", z_reads, z_posterior) if cfg.has("z") else None
        self.group_feature_size = feature
        self._build_heads(feature["x"], sum(feature.values()))
        self.y_reward_head = ScalarHead(feature["y"], cfg.mlp_units, cfg.mlp_layers) if cfg.has("y") else None

    def _branch(self, group: str, reads: int, posterior_step_size: int) -> LatentBranch:
        """Group ``group``'s branch; its GRU reads its previous latent and ``reads`` more features."""
        cfg = self.config
        return LatentBranch(
            stoch=getattr(cfg, f"{group}_stoch"),
            classes=getattr(cfg, f"{group}_classes"),
            deter=getattr(cfg, f"{group}_deter"),
            hidden=getattr(cfg, f"{group}_hidden"),
            action_size=reads,
            posterior_step_size=posterior_step_size,
            embed_size=self.embed_size,
            unimix=cfg.unimix,
        )

    @property
    def policy_branch(self) -> LatentBranch:
        """The x-branch: the actor and the critic read x only (``actor.py``, ``value.py``)."""
        return self.x_branch

    @property
    def branches(self) -> dict[str, LatentBranch]:
        """The present groups' branches by group name, in sampling order (x, y, z)."""
        found = {"x": self.x_branch, "y": self.y_branch, "z": self.z_branch}
        return {g: branch for g, branch in found.items() if branch is not None}

    @property
    def latent_branches(self) -> tuple[LatentBranch, ...]:
        """``(x, [y], [z])``: x and y are inferred first, z from them (``transition.py``)."""
        return tuple(self.branches.values())

    def initial(self, batch_size: int) -> State:
        state: State = {}
        for group, branch in self.branches.items():
            state.update({PREFIX[group] + k: v for k, v in branch.initial(batch_size).items()})
        return state

    # ------------------------------------------------------------------ inference

    def _filter(self, prev: State, prev_action: Tensor, *args: Any) -> tuple[State, tuple[()]]:
        """One filtering step (``transition.py`` ``forward_generic_one_step`` on discrete latents).

        ``args`` = one embedding projection per present branch, ``is_first`` (None: no episode
        starts here), ``initial``, then optionally one noise per branch (x, y, z order)."""
        y_branch, z_branch = self.y_branch, self.z_branch
        count = len(self.latent_branches)
        projections, (is_first, initial), noises = args[:count], args[count:count + 2], args[count + 2:]
        noise = dict(zip(self.branches, noises or (None,) * count))
        projection = dict(zip(self.branches, projections))
        if is_first is not None:
            prev, prev_action = reset_where_first(prev, initial, prev_action, is_first)
        post: State = {"deter": self.x_branch.history(prev["stoch"], prev["deter"], prev_action)}
        step_inputs = [post["deter"]]
        if y_branch is not None:
            post["y_deter"] = y_branch.history(prev["y_stoch"], prev["y_deter"])  # no action
            step_inputs.append(post["y_deter"])
        if z_branch is not None:
            step_inputs += [prev["z_deter"], prev["z_stoch"].flatten(-2)]  # z_{t-1}
        xy_inputs = step_inputs[0] if len(step_inputs) == 1 else torch.cat(step_inputs, -1)
        post["logit"], post["stoch"], _ = self.x_branch.posterior(xy_inputs, projection["x"], noise["x"])
        if y_branch is not None:
            post["y_logit"], post["y_stoch"], _ = y_branch.posterior(xy_inputs, projection["y"], noise["y"])
        if z_branch is not None:
            x_features = [post["deter"], post["stoch"].flatten(-2)]
            y_features = [post["y_deter"], post["y_stoch"].flatten(-2)] if y_branch is not None else []
            z_reads = torch.cat([prev_action, *x_features, *(y_features if self.uses_y else [])], -1)
            post["z_deter"] = z_branch.history(prev["z_stoch"], prev["z_deter"], z_reads)
            z_inputs = torch.cat([*x_features, *y_features, post["z_deter"]], -1)
            post["z_logit"], post["z_stoch"], _ = z_branch.posterior(z_inputs, projection["z"], noise["z"])
        return post, ()

    def _priors(self, post: State) -> State:
        """Each group's ``p(g_t | h^g_t)`` from the posterior's histories."""
        prior = {}
        for group, branch in self.branches.items():
            deter = post[PREFIX[group] + "deter"]
            prior.update({PREFIX[group] + "deter": deter, PREFIX[group] + "logit": branch.prior_logits(deter)})
        return prior

    # ------------------------------------------------------------------ features

    def group_features(self, state: State, group: str) -> Tensor:
        """``[h^g, flatten(g)]`` of a present group, in the autocast dtype if any."""
        prefix = PREFIX[group]
        return to_compute_dtype(torch.cat([state[prefix + "deter"], state[prefix + "stoch"].flatten(-2)], -1))

    def task_irrelevant_features(self, state: State) -> Tensor | None:
        """``[h^y, y, h^z, z]`` (the present ones): all the policy does not read. y counts as
        task-irrelevant although ``r_y`` reads it: no action changes it, so the paper's signal
        (controllable and reward-relevant) is x alone and the actor, critic and imagined reward
        read x only (``imagine_ahead_noiseless``). None for a model without y and z (Dreamer)."""
        parts = [self.group_features(state, g) for g in self.branches if g != "x"]
        return torch.cat(parts, -1) if parts else None

    def decoder_input(self, state: State, keep: tuple[str, ...] = GROUPS) -> Tensor:
        """``[x, y, z]`` features for ``p(o_t | x, y, z)``, the groups not in ``keep`` zeroed (their
        keys not read, so an imagination state, which has x only, decodes with ``keep=("x",)``)."""
        lead = state["deter"].shape[:-1]
        parts = [
            self.group_features(state, group) if group in keep
            else to_compute_dtype(state["deter"].new_zeros(*lead, self.group_feature_size[group]))
            for group in self.branches
        ]
        return parts[0] if len(parts) == 1 else torch.cat(parts, -1)

    def decoder_features(self, state: State, zero_s: bool = False, zero_c: bool = False) -> Tensor:
        """:meth:`decoder_input` with x zeroed (``zero_s``) or y and z zeroed (``zero_c``)."""
        return self.decoder_input(state, (() if zero_s else ("x",)) + (() if zero_c else ("y", "z")))

    def reconstructions(self, post: State) -> dict[str, Tensor]:
        """``joint`` ``p(o | x, y, z)``, then ``x_only``, ``y_only``, ``z_only`` (the other groups
        zeroed) for each present group; a model with x alone has the joint row only."""
        rows = {"joint": self.decode(self.decoder_input(post))}
        if len(self.branches) > 1:
            rows.update({f"{g}_only": self.decode(self.decoder_input(post, (g,))) for g in self.branches})
        return rows

    def imagined_images(self, state: State) -> Tensor:
        """Imagination states (x only) decoded with y and z zeroed."""
        return self.decode(self.decoder_input(state, ("x",)))

    # ------------------------------------------------------------------ losses

    def reward_y(self, state: State) -> Tensor:
        """``r_y(y_t)`` ``[...]``, zeros without a y group."""
        if self.y_reward_head is None:
            return state["deter"].new_zeros(state["deter"].shape[:-1], dtype=torch.float32)
        return self.y_reward_head(self.group_features(state, "y"))

    def predicted_reward(self, state: State) -> Tensor:
        """The mean predicted reward of a posterior, ``E[r_x(x_t)] + r_y(y_t)`` (``reward.py``)."""
        return self.reward(self.policy_features(state)).mean() + self.reward_y(state)

    def reward_log_prob(self, state: State, reward: Tensor) -> Tensor:
        """``log p(r_t | x_t, y_t) = log TwoHot_x(r_t - r_y(y_t))``: the two-hot distribution of
        ``r_x`` shifted by ``r_y``, i.e. of ``r_x + r_y`` (module docstring)."""
        distribution = self.reward(self.policy_features(state))
        if self.y_reward_head is None:
            return distribution.log_prob(reward)
        return distribution.log_prob(reward - self.reward_y(state))

    def loss_terms(self, batch: Batch) -> tuple[State, LossTerms, dict[str, Tensor]]:
        """The KL terms of :meth:`latent_losses`, then the image term of ``p(o_t | x, y, z)``, the
        reward term of ``r_x(x) + r_y(y)`` and the continuation term on x."""
        cfg = self.config
        image = batch["image"]
        post, terms, metrics = self.latent_losses(self.encode(image), batch)
        terms["wm/image"] = (cfg.image_scale, self._image_error(self.decoder_input(post), image))
        terms["wm/reward"] = (cfg.reward_scale, -self.reward_log_prob(post, batch["reward"]))
        cont_target = 1.0 - batch["is_terminal"].float()
        terms["wm/cont"] = (cfg.cont_scale, -self.cont(self.policy_features(post)).log_prob(cont_target))
        if self.y_reward_head is not None:
            metrics["wm/reward_y"] = self.reward_y(post).detach().mean()
        return post, terms, metrics

    def kl_weight(self, group: str) -> float:
        """``alpha * beta_g`` (``KLLoss``), which multiplies both DreamerV3 halves of ``KL_g``."""
        return self.config.alpha * getattr(self.config, f"beta_{group}")

    def latent_losses(self, embed: Tensor, batch: Batch) -> tuple[State, LossTerms, dict[str, Tensor]]:
        """Per group ``alpha beta_g (beta_dyn max(free_g, KL[sg(q_g)||p_g]) + beta_rep max(free_g,
        KL[q_g||sg(p_g)]))`` (``KLLoss`` with DreamerV3 balancing; ``free_x`` is ``kl_free``)."""
        cfg = self.config
        post, prior = self.observe(embed, batch["action"], batch["is_first"])
        free = {"x": cfg.kl_free, "y": cfg.kl_free_y, "z": cfg.kl_free_z}
        terms: LossTerms = {}
        metrics = {}
        for group in self.branches:
            prefix = PREFIX[group]
            dyn, rep = kl_balance(post[prefix + "logit"], prior[prefix + "logit"], free[group])
            terms[f"wm/kl_dyn_{group}"] = (self.kl_weight(group) * cfg.beta_dyn, dyn)
            terms[f"wm/kl_rep_{group}"] = (self.kl_weight(group) * cfg.beta_rep, rep)
            with torch.no_grad():
                metrics[f"wm/{prefix}prior_entropy"] = categorical_entropy(prior[prefix + "logit"]).mean()
                if group != "x":
                    metrics[f"wm/{prefix}post_entropy"] = categorical_entropy(post[prefix + "logit"]).mean()
        return post, terms, metrics


#: Build the Denoised MDP world model: ``factory(params, *, obs_shape, action_space)``.
factory = DenoisedMDPWorldModel.factory
