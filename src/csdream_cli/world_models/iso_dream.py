"""Iso-Dream (Pan et al. 2022, "Iso-Dream: Isolating and Leveraging Noncontrollable Visual Dynamics
in World Models", NeurIPS): the ``iso_dream`` plugin, the paper's (CsDreamer Sec. 5.1) Iso-Dream baseline.

Two latent branches in one model (Iso-Dream's world model; reference ``dmc_carla_iso/networks.py``
``RSSM``), each a DreamerV3 :class:`~.branch.LatentBranch`:

* action-conditioned ``h_t = f(h_{t-1}, s_{t-1}, a_{t-1})``, ``q(s_t | h_t, e^a_t)``, ``p(s_t | h_t)``;
* action-free, never reading the action, in one of two forms (``free_branch``):

  - ``autoencoder`` (the default; the reference's DMC ``autoencoder: True``, :class:`~.iso_dream_parts.EmbedInputBranch`):
    no posterior. ``h'_t = GRU(h'_{t-1}, x_t)`` where ``x_t`` is ``Linear + LayerNorm + SiLU`` of the
    previous frame's free embedding ``e^f_{t-1}`` for the first ``free_step`` steps of a training
    sequence and of a zero embedding after (reference ``RSSM.img_step``: ``x = last_embed_free``,
    set to ``embed_free`` by ``obs_step`` while its step counter is below ``free_step``, else to the
    prior's zeros); ``z_t`` is a straight-through sample of the prior ``p(z_t | h'_t)``; it has no
    KL term (the reference's is that of a distribution with itself: the constant free nats) and
    is trained by the image loss alone. The loss is computed on frames ``1..T-1`` (reference
    ``observe``: the scan starts at frame 1 from the initial state holding ``e^f_0``; the image,
    reward and discount targets are ``data[:, 1:]``), both branches starting from the initial
    state at frame 1; inverse dynamics and the static background still read frame 0;
  - ``rssm`` (the reference's ``autoencoder: False``, its CARLA setting, and the paper's model):
    ``h'_t = f'(h'_{t-1}, z_{t-1})``, ``q(z_t | h'_t, e^f_t)``, ``p(z_t | h'_t)``, trained on every frame;

* the embedding ``[e^a, e^f, e^b]`` of :class:`~.iso_dream_parts.SplitConvEncoder` (shared stem,
  action, free and background heads); each branch reads its own half only;
* inverse dynamics (what isolates the controllable dynamics): an MLP predicts ``a_{t-1}`` from
  ``e^a_t - e^a_{t-1}`` (reference
  ``models.py`` ``WorldModel._train``: ``embed_action[:, 1:] - embed_action[:, :-1]`` against
  ``action[:, 1:]``, the action that produced frame t), weight ``action_scale``;
* the three-way mask decoder: ``o_t = m1 x_action + m2 x_free + (1 - m1 - m2) x_static``
  with ``x_static`` decoded from the first ``init_frame`` frames' background embeddings;
* the decoder's posterior/prior schedule (reference ``get_feat_for_decoder``): the action branch is
  decoded from its posterior for the first ``action_step`` steps of a training sequence and from a
  sample of its one-step prior ``p(s_t | h_t)`` after, the ``rssm`` free branch likewise with
  ``free_step`` (the ``autoencoder`` one is a prior sample at every step);
* policy, critic, reward and continuation on the action branch only (DMC: ``use_free False``,
  ``rollout_policy False``); imagination rolls the free branch out too, without actions;
* CARLA (``rollout_policy: true``, which makes ``free_branch`` ``rssm`` and ``use_free`` true
  unless set, as the reference's ``carla`` config): the reward and continuation heads read both
  branches ``[h_t, s_t, h'_t, z_t]`` (``use_free``, reference ``get_feat``), and the actor and critic
  read an attention of the action branch's features over a window of ``window`` (5) imagined
  action-free futures (:mod:`.iso_dream_rollout`: the window, its shift per imagined step, acting,
  and the attention trained by the critic's optimiser).

Backbone (issue 23, the same for TIA, Denoised MDP and Iso-Dream): DreamerV3 where the reference
is DreamerV1/V2 -- discrete ``stoch x classes`` latents with 1% unimix and straight-through
samples, LayerNorm GRUs and SiLU blocks, the symlog two-hot reward head, a Bernoulli continuation
head, KL balancing with free bits per branch (``beta_dyn``/``beta_rep``, 1 free nat), the MSE image
loss summed over pixels, and the agent's return normalisation.

Carried over from the reference (``dmc_carla_iso/configs.yaml``, ``dmc`` section unless noted):
``action_scale 1`` (defaults), ``init_frame 10`` (defaults), ``mask 3`` (the three-way decoder),
``inverse_dynamics True``, ``autoencoder True``, ``action_step 50``, ``free_step 40``, ``use_free False``,
``rollout_policy False``; CARLA (``carla`` section): ``rollout_policy True``, ``use_free True``,
``autoencoder False``, ``window 5``, the attention's ``2 x`` width, its residual and its
parameters in the value optimiser (``models.py`` ``ImagBehavior``); both branches of one size
(``dyn_*`` serve both: the ``free_*`` sizes default to the action branch's), the inverse-dynamics
head on the action embedding with the reward head's depth (``reward_layers 2``), sigmoid masks and clamped branch images
(``networks.py`` ``TrippleDecoder``), the split after the encoder's second stage (``ConvEncoder``).

Changed, and why:

* sizes: DreamerV3 size S (``stoch 32 x classes 32``, ``deter 512``, ``hidden 512``, MLPs 2 x 512)
  for both branches instead of the reference's ``dyn_stoch 50`` Gaussian, ``dyn_deter 200``,
  ``units 400`` (the backbone);
* KL: DreamerV3's ``beta_dyn 0.5``, ``beta_rep 0.1``, free bits per time step, for each branch,
  instead of ``kl_balance 0.8``, ``kl_scale 1``, free bits on the batch mean;
* ``reward_scale`` 1 (DreamerV3's two-hot loss) instead of 2 (a Gaussian head); ``model_lr``,
  ``opt_eps``, ``grad_clip`` are DreamerV3's (world-model config), not ``3e-4``, ``1e-5``, ``100``;
* inverse dynamics: ``0.5 * ||a - a_hat||^2`` (the reference's unit Gaussian without its
  constant), with steps where an episode starts (``is_first``: no action, a difference across
  the boundary) masked out -- the reference samples sequences inside one episode;
* the static background: each frame's background embedding is projected to ``background_units``
  (256) before the ``init_frame`` are concatenated (see :class:`~.iso_dream_parts.StaticBackground`);
  csdream's sequences may cross an episode boundary, where the static image stays the first
  episode's;
* ``autoencoder``: the free GRU's input layer reads the 4x4 free head map (``8 * cnn_depth * 16``
  features; the reference's 1024); while acting (``obs_step``, no sequence position) the free GRU
  reads the previous frame's embedding, where the reference's global step counter, past
  ``free_step`` after its first update, gives zeros; in imagination it reads a zero embedding from
  the first step, where the reference's first imagined step reads the start's ``last_embed_free``.
  Neither reaches the policy (it reads the action branch only). ``observe`` (probe, visualize)
  filters every frame it is given, from a zero embedding's input at ``t = 0``. A new episode
  inside a sequence (``is_first``) restarts the free GRU from the initial state and a zero
  embedding's input, without restarting the ``free_step`` count (the reference's sequences
  hold one episode);
* with csdream's ``batch_length`` 64 (the reference's DMC 50, i.e. 49 decoded steps)
  ``action_step 50`` also decodes the last 13 of the 63 steps of the action branch from its prior,
  where in the reference it never bites;
* ``rollout_policy``: the attention's parameters share the critic's Adam (``critic_lr``,
  ``ac_eps``, clip ``ac_grad_clip``, DreamerV3's) where the reference's ``_value_opt`` has
  ``value_lr 8e-5``, ``opt_eps 1e-5``, ``value_grad_clip 100``; the dynamics-backprop actor gets its
  gradient through the rewards only -- as the reference, whose targets read ``imag_feat.detach()``
  -- because the attention reads detached inputs; csdream's actor and critic MLPs and return
  normalisation are DreamerV3's. ``use_free`` without ``rollout_policy`` (a crash in the reference,
  whose actor is one branch wide) has the actor and critic read both branches.
"""

from __future__ import annotations

import gymnasium
import torch
from torch import Tensor, nn

from .base import Batch, flatten_batch
from .blocks import MLP, output_linear, to_compute_dtype
from .branch import LatentBranch, State, reset_where_first
from .distributions import Bernoulli, TwoHot, categorical_entropy, kl_balance, straight_through
from .filtering import FilteringWorldModel
from .heads import BernoulliHead, TwoHotHead
from .iso_dream_parts import (
    Attention,
    EmbedInputBranch,
    EmbedSliceTrunk,
    MaskDecoder,
    SplitConvEncoder,
    StaticBackground,
)
from .iso_dream_rollout import FREE_PREFIX, STATIC_KEY, WINDOW_KEY, IsoDreamImagination
from .plugins.iso_dream import PLUGIN, IsoDreamConfig  # the config and PLUGIN, torch-free

__all__ = ["FREE_PREFIX", "STATIC_KEY", "WINDOW_KEY", "IsoDreamConfig", "IsoDreamWorldModel", "PLUGIN", "factory"]


class IsoDreamWorldModel(IsoDreamImagination, FilteringWorldModel):
    """Iso-Dream (module docstring; interface in :mod:`.base`, observe loop in :mod:`.filtering`)."""

    config: IsoDreamConfig

    def __init__(
        self, config: IsoDreamConfig, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space
    ) -> None:
        super().__init__(config, obs_shape, action_space)
        cfg = config
        self.encoder = SplitConvEncoder(self.obs_shape, cfg.cnn_depth)
        half = self.encoder.head_size
        self.embed_size = 2 * half + cfg.background_units  # [e^a, e^f, e^b]
        self.action_branch = self._branch(cfg.stoch, cfg.classes, cfg.deter, cfg.hidden, self.action_size, 0)
        self.autoencoder = cfg.autoencoder
        free_sizes = (cfg.free_stoch or cfg.stoch, cfg.free_classes or cfg.classes, cfg.free_deter or cfg.deter,
                      cfg.free_hidden or cfg.hidden)
        self.free_branch: LatentBranch
        if self.autoencoder:  # h'_t = GRU(h'_{t-1}, x(e^f_{t-1} or 0)), z_t ~ p(z_t | h'_t): no posterior
            stoch, classes, deter, hidden = free_sizes
            self.free_branch = EmbedInputBranch(stoch=stoch, classes=classes, deter=deter, hidden=hidden,
                                                embed_size=half, start=half, unimix=cfg.unimix)
        else:  # action_size 0: h'_t = f'(h'_{t-1}, z_{t-1}) never reads a_{t-1}
            self.free_branch = self._branch(*free_sizes, 0, half)
        # use_free (CARLA): the reward and continuation heads read both branches
        self.policy_feature_size = self.action_branch.feature_size + (
            self.free_branch.feature_size if cfg.heads_read_free else 0)
        self.attention = (Attention(self.action_branch.feature_size, self.free_branch.feature_size,
                                    cfg.attention_factor) if cfg.rollout_policy else None)
        self.action_decoder = MaskDecoder(self.action_branch.feature_size, self.obs_shape, cfg.cnn_depth)
        self.free_decoder = MaskDecoder(self.free_branch.feature_size, self.obs_shape, cfg.cnn_depth)
        self.background = StaticBackground(half, cfg.background_units, cfg.init_frame, self.obs_shape, cfg.cnn_depth)
        self.reward_head = TwoHotHead(self.policy_feature_size, cfg.mlp_units, cfg.mlp_layers, cfg.reward_bins, 0.0)
        self.cont_head = BernoulliHead(self.policy_feature_size, cfg.mlp_units, cfg.mlp_layers, 1.0)
        self.inverse_head = nn.Sequential(  # reference: DenseHead(embed_size, [num_actions], reward_layers)
            MLP(half, cfg.mlp_units, cfg.mlp_layers), output_linear(cfg.mlp_units, self.action_size, 1.0)
        )
        self.kl_weights = {"": (cfg.beta_dyn, cfg.beta_rep)}  # autoencoder: the free KL is constant, left out
        if not self.autoencoder:
            self.kl_weights["_free"] = (cfg.beta_dyn if cfg.beta_dyn_free is None else cfg.beta_dyn_free,
                                        cfg.beta_rep if cfg.beta_rep_free is None else cfg.beta_rep_free)

    def _branch(self, stoch: int, classes: int, deter: int, hidden: int, action_size: int, start: int) -> LatentBranch:
        """A branch whose posterior reads ``[h, embed[start:start + half]]`` (its own half only)."""
        half = self.encoder.head_size
        branch = LatentBranch(stoch=stoch, classes=classes, deter=deter, hidden=hidden, action_size=action_size,
                              posterior_step_size=deter, embed_size=half, unimix=self.config.unimix)
        branch.obs_out = EmbedSliceTrunk(deter, half, hidden, start)
        return branch

    @property
    def latent_branches(self) -> tuple[LatentBranch, LatentBranch]:
        """``(action_branch, free_branch)``."""
        return self.action_branch, self.free_branch

    # ------------------------------------------------------------------ acting and inference

    def initial(self, batch_size: int) -> State:
        state = self.action_branch.initial(batch_size)
        state.update({FREE_PREFIX + k: v for k, v in self.free_branch.initial(batch_size).items()})
        return state

    def encode(self, image: Tensor) -> Tensor:
        """``[e^a, e^f, e^b]`` ``[..., embed_size]`` of uint8 images, in ``cnn_chunk_frames`` chunks;
        ``e^b`` is the projected background embedding."""
        lead = image.shape[:-3]
        frames = image.reshape(-1, *image.shape[-3:])
        size = self.config.cnn_chunk_frames
        chunks = frames.split(size) if 0 < size < frames.shape[0] else (frames,)
        embeds = []
        for chunk in chunks:
            e_action, e_free, e_back = self.encoder(chunk)
            embeds.append(torch.cat([e_action, e_free, self.background.project(e_back)], -1))
        return (embeds[0] if len(embeds) == 1 else torch.cat(embeds)).reshape(*lead, -1)

    def _filter(
        self,
        prev: State,
        prev_action: Tensor,
        action_projection: Tensor,
        free_projection: Tensor,
        is_first: Tensor | None,
        initial: State,
        action_noise: Tensor | None = None,
        free_noise: Tensor | None = None,
    ) -> tuple[State, tuple[()]]:
        """One step of both branches (Iso-Dream's two transition branches): ``h_t = f(h_{t-1}, s_{t-1}, a_{t-1})``,
        ``s_t ~ q(s_t | h_t, e^a_t)``; ``h'_t = f'(h'_{t-1}, z_{t-1})``, ``z_t ~ q(z_t | h'_t, e^f_t)``
        (``rssm``) or ``h'_t = GRU(h'_{t-1}, x_{t-1})``, ``z_t ~ p(z_t | h'_t)`` (``autoencoder``, ``x`` the
        GRU input of the previous frame's free embedding). Each projection is its branch's part of the
        embedding (autoencoder: ``x_t``); ``prev_action`` is clipped already."""
        if is_first is not None:
            prev, prev_action = reset_where_first(prev, initial, prev_action, is_first)
        deter = self.action_branch.history(prev["stoch"], prev["deter"], prev_action)
        logit, stoch, _ = self.action_branch.posterior(deter, action_projection, action_noise)
        post = {"deter": deter, "stoch": stoch, "logit": logit}
        if isinstance(self.free_branch, EmbedInputBranch):  # autoencoder: the prior, from the last frame's e^f
            free = self.free_branch.prior_step(prev["free_input"], prev["free_deter"], free_noise)
            free["input"] = free_projection  # what the next step's GRU reads: x(e^f_t), gated by observe
        else:
            free_deter = self.free_branch.history(prev["free_stoch"], prev["free_deter"])  # no action
            free_logit, free_stoch, _ = self.free_branch.posterior(free_deter, free_projection, free_noise)
            free = {"deter": free_deter, "stoch": free_stoch, "logit": free_logit}
        post.update({FREE_PREFIX + k: v for k, v in free.items()})
        return post, ()

    def _priors(self, post: State) -> State:
        """``p(s_t | h_t)`` and ``p(z_t | h'_t)``."""
        return {
            "deter": post["deter"],
            "logit": self.action_branch.prior_logits(post["deter"]),
            "free_deter": post["free_deter"],  # autoencoder: the free latent is a prior sample already
            "free_logit": post["free_logit"] if self.autoencoder else self.free_branch.prior_logits(post["free_deter"]),
        }

    def observe(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None = None
    ) -> tuple[State, State]:
        """Both branches' posterior and prior ``[B, T, ...]``; the posterior also holds each
        sequence's static-background context (:data:`STATIC_KEY`, the same at every step).
        ``autoencoder``: the free GRU at step ``t`` reads the free embedding of frame ``t - 1`` for
        ``t < free_step`` (at ``t = 0`` what ``state`` holds: a zero embedding's by default) and a zero
        embedding's from ``t = free_step`` on (:meth:`gate_free_embed`)."""
        return self._observe(embed, action, is_first, state, embed)

    def _observe(self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None,
                 context_embed: Tensor) -> tuple[State, State]:
        """:meth:`observe` with the static context read from the first frames of ``context_embed``."""
        gated = self.gate_free_embed(embed) if self.autoencoder else embed
        post, prior = super().observe(gated, action, is_first, state)
        back = context_embed[..., 2 * self.encoder.head_size :]
        post[STATIC_KEY] = self.background.context(back).unsqueeze(1).expand(-1, embed.shape[1], -1)
        return post, prior

    def gate_free_embed(self, embed: Tensor) -> Tensor:
        """``autoencoder``'s schedule (reference ``obs_step``: ``last_embed_free = embed_free`` while the
        step counter is below ``free_step``, else the prior's zeros): the free part of the embedding
        ``[B, T, E]`` kept at the steps ``t < free_step - 1`` (what the GRU reads one step later) and
        zeroed after."""
        keep, half = max(self.config.free_step - 1, 0), self.encoder.head_size
        if keep >= embed.shape[1]:
            return embed
        free = embed[..., half : 2 * half]
        gated = torch.cat([free[:, :keep], torch.zeros_like(free[:, keep:])], 1)
        return torch.cat([embed[..., :half], gated, embed[..., 2 * half :]], -1)

    def _training_sequence(self, embed: Tensor, batch: Batch) -> tuple[State, State, Batch]:
        """``(post, prior, targets)`` the loss reads. ``rssm``: every frame. ``autoencoder`` (reference
        ``observe``: ``last_embed_free = embed_free[0]``, the scan over frames ``1..T-1``): frames
        ``1..T-1`` filtered from the initial state holding frame 0's free embedding, and the image,
        reward and terminal targets of those frames; the static context still reads frames ``0..``."""
        if not self.autoencoder:
            post, prior = self.observe(embed, batch["action"], batch["is_first"])
            return post, prior, batch
        start = dict(self.initial(embed.shape[0]))
        start["free_input"] = self.free_branch.obs_out.project_embed(embed[:, 0])
        later = {key: batch[key][:, 1:] for key in ("action", "is_first", "image", "reward", "is_terminal")}
        post, prior = self._observe(embed[:, 1:], later["action"], later["is_first"], start, embed)
        return post, prior, later

    # ------------------------------------------------------------------ features and heads

    def policy_features(self, state: State) -> Tensor:
        """What the reward and continuation heads read (and, without ``rollout_policy``, the actor and
        the critic): ``[h_t, flatten(s_t)]``, the action branch only (DMC ``use_free False``), or with
        ``use_free`` ``[h_t, s_t, h'_t, z_t]`` (reference ``RSSM.get_feat``)."""
        if self.config.heads_read_free:
            return torch.cat([self.action_features(state), self.free_features(state)], -1)
        return self.action_features(state)

    def task_irrelevant_features(self, state: State) -> Tensor:
        """``[h'_t, flatten(z_t)]``: the action-free branch, which the policy never reads."""
        return self.free_features(state)

    def reward(self, features: Tensor) -> TwoHot:
        """``p(r_t | h_t, s_t)`` from the action branch."""
        return self.reward_head(features)

    def cont(self, features: Tensor) -> Bernoulli:
        """``p(c_t | h_t, s_t)`` from the action branch."""
        return self.cont_head(features)

    # ------------------------------------------------------------------ loss

    def scheduled_features(self, branch: LatentBranch, deter: Tensor, stoch: Tensor, prior_logit: Tensor,
                           steps: int) -> Tensor:
        """What the decoder reads of a branch (reference ``get_feat_for_decoder``): ``[h_t, s_t]``
        with the posterior sample ``s_t`` for ``t < steps`` and a straight-through sample of the
        one-step prior ``p(s_t | h_t)`` after (``[B, T, F]``). Not an open-loop rollout: ``h_t`` stays
        the posterior's history, as the reference's ``prior`` is ``observe``'s one-step prior."""
        if steps < stoch.shape[1]:
            prior_stoch = straight_through(prior_logit[:, steps:].exp(), None)
            stoch = torch.cat([stoch[:, :steps], prior_stoch.to(stoch.dtype)], 1)
        return to_compute_dtype(torch.cat([deter, stoch.flatten(-2)], -1))

    def image_error(self, post: State, prior: State, image: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """``sum over pixels (o_hat_t - o_t / 255)^2`` per step ``[B, T]`` of the composed image with
        the posterior/prior schedule (DreamerV3's MSE in place of the reference's unit Gaussian),
        over ``cnn_chunk_frames`` chunks; and the masks' mean values (diagnostics)."""
        cfg = self.config
        lead = image.shape[:2]
        action = self.scheduled_features(self.action_branch, post["deter"], post["stoch"], prior["logit"],
                                         cfg.action_step)
        free_steps = lead[1] if self.autoencoder else cfg.free_step  # autoencoder: z_t is a prior sample already
        free = self.scheduled_features(self.free_branch, post["free_deter"], post["free_stoch"],
                                       prior["free_logit"], free_steps)
        static = self.static_images(post).unsqueeze(1).expand(-1, lead[1], -1, -1, -1)
        inputs = [flatten_batch(x) for x in (action, free, static, image)]
        size = cfg.cnn_chunk_frames
        chunks = zip(*(x.split(size) for x in inputs)) if 0 < size < inputs[0].shape[0] else [inputs]
        errors, masks = [], []
        for action_chunk, free_chunk, static_chunk, image_chunk in chunks:
            out = self.decode(action_chunk, free_chunk, static_chunk)
            errors.append((out["joint"] - image_chunk.float() / 255.0).square().sum((-3, -2, -1)))
            masks.append(torch.stack([out["action_mask"].mean((-3, -2, -1)), out["free_mask"].mean((-3, -2, -1))], -1))
        with torch.no_grad():
            mask_means = torch.cat(masks).mean(0)
        metrics = {"wm/action_mask": mask_means[0], "wm/free_mask": mask_means[1],
                   "wm/static_mask": 1.0 - mask_means.sum()}
        return torch.cat(errors).reshape(lead), metrics

    def inverse_dynamics_error(self, embed: Tensor, batch: Batch) -> Tensor:
        """Iso-Dream's inverse dynamics: ``0.5 ||a_{t-1} - g(e^a_t - e^a_{t-1})||^2`` per step ``[B, T - 1]``
        (``batch["action"][:, t]`` produced frame t), zero where frame t starts an episode."""
        e_action = embed[..., : self.encoder.head_size]
        predicted = self.inverse_head(to_compute_dtype(e_action[:, 1:] - e_action[:, :-1])).float()
        error = 0.5 * (predicted - batch["action"][:, 1:].float()).square().sum(-1)
        return error * (~batch["is_first"][:, 1:].bool()).float()

    def loss(self, batch: Batch) -> tuple[Tensor, dict[str, Tensor], State]:
        """Iso-Dream's world-model loss (reference ``WorldModel._train``) on the DreamerV3
        backbone: both branches' balanced KL terms, the three-way-mask image term, reward,
        continuation, and ``action_scale`` times the inverse-dynamics term, each averaged.

        Returns ``(loss, metrics, post)``: the terms, ``wm/loss``, then diagnostics; ``post`` detached."""
        cfg = self.config
        embed = self.encode(batch["image"])
        post, prior, targets = self._training_sequence(embed, batch)
        terms: dict[str, tuple[float, Tensor]] = {}
        for suffix in self.kl_weights:
            key = "logit" if suffix == "" else "free_logit"
            dyn, rep = kl_balance(post[key], prior[key], cfg.kl_free)
            beta_dyn, beta_rep = self.kl_weights[suffix]
            terms[f"wm/kl_dyn{suffix}"] = (beta_dyn, dyn)
            terms[f"wm/kl_rep{suffix}"] = (beta_rep, rep)
        image_error, mask_metrics = self.image_error(post, prior, targets["image"])
        terms["wm/image"] = (cfg.image_scale, image_error)
        features = self.policy_features(post)
        terms["wm/reward"] = (cfg.reward_scale, -self.reward(features).log_prob(targets["reward"]))
        terms["wm/cont"] = (cfg.cont_scale, -self.cont(features).log_prob(1.0 - targets["is_terminal"].float()))
        terms["wm/inverse_dynamics"] = (cfg.action_scale, self.inverse_dynamics_error(embed, batch))
        means = {name: value.mean() for name, (_, value) in terms.items()}
        total = torch.stack([terms[name][0] * mean for name, mean in means.items()]).sum()
        metrics = {name: mean.detach() for name, mean in means.items()}
        metrics["wm/loss"] = total.detach()
        metrics.update(mask_metrics)
        with torch.no_grad():
            metrics["wm/post_entropy"] = categorical_entropy(post["logit"]).mean()
            metrics["wm/prior_entropy"] = categorical_entropy(prior["logit"]).mean()
            if not self.autoencoder:  # autoencoder: no free posterior
                metrics["wm/free_post_entropy"] = categorical_entropy(post["free_logit"]).mean()
            metrics["wm/free_prior_entropy"] = categorical_entropy(prior["free_logit"]).mean()
        return total, metrics, {k: v.detach() for k, v in post.items()}

#: Build the Iso-Dream world model: ``factory(params, *, obs_shape, action_space)``.
factory = IsoDreamWorldModel.factory
