"""Task Informed Abstractions (TIA; Fu et al. 2021, ICML) on DreamerV3's machinery: ``tia``.

TIA (Sec. 4) learns two world models side by side:

* a task model -- its own CNN encoder and RSSM (``h_t = f(h_{t-1}, z_{t-1}, a_{t-1})``,
  ``q(z_t | h_t, e^+_t)``) -- whose features alone feed the reward and continuation heads, the
  actor and the critic, and in which imagination rolls out (``_imagine_ahead``);
* a distractor model -- its own encoder and RSSM of the same structure; as in TIA's code it
  reads the action too (``self._disen_dynamics.observe(embed_disen, data['action'])`` in
  ``Dreamer/dreamers.py: SeparationDreamer._train``);
* cooperative reconstruction (Sec. 4.2): each stream's decoder emits an image and mask features,
  a 1x1 convolution with a sigmoid mixes them into ``m``, and the image term is on the mixture
  ``m * task + (1 - m) * distractor`` (:mod:`.tia_parts`); plus a distractor-only decoder whose
  reconstruction keeps the distractor model from degenerating (weight ``disen_rec_scale``);
* reward dissociation (Sec. 4.3): a reward head on the distractor features is trained to its
  optimum -- ``num_reward_opt_iters`` Adam steps on the *detached* distractor features -- by its
  own optimiser (an :class:`~.base.AuxiliaryUpdate`), then the distractor model *maximises* that
  head's reward NLL through the frozen head, weight ``disen_neg_rew_scale``.

Backbone (the same for all of csdream's baselines): DreamerV3's machinery where TIA used Dreamer
v1 -- 32x32 categorical latents in :class:`~.branch.LatentBranch` es (unimix 1%, straight-through
samples), symlog two-hot reward heads, a Bernoulli continuation head, KL balancing with free bits
(:func:`~.distributions.kl_balance`) and the agent's return normalisation.

Carried over from TIA's code (``Dreamer/train_configs/tia.yaml`` unless named):

* ``num_reward_opt_iters`` 20; ``disen_neg_rew_scale`` 2e4 (the one DMC setting of
  ``tia.yaml``; TIA's Atari config ``DreamerV2/configs.yaml`` has ``disen_reward_scale`` 2000);
  ``disen_rec_scale`` 1.5 (Atari ``disen_only_scale`` 1.0); ``disen_kl_scale`` 1.0;
* the distractor reward head's Adam: ``disen_reward_lr`` 6e-4, gradient clip 100 (``grad_clip``)
  and epsilon 1e-7 (TF's Adam default, ``Dreamer/tools.py: Adam``); the head itself is the task
  reward head's MLP (``models.DenseDecoder((), 2, num_units)`` for both);
* the distractor sizes equal the task sizes (``disen_deter_size``/``disen_stoch_size``/
  ``disen_cnn_depth`` = ``deter_size``/``stoch_size``/``cnn_depth``): here ``None`` = the task
  branch's; the distractor RSSM reads the action;
* the order of one update: the head's inner loop first, on this batch, then the model's loss
  with the head just trained (``reward_opt_when`` ``before``; ``after`` trains the head on the
  main loss's detached posterior instead, used by the next update: no extra distractor pass);
* the mask (``models.ConvDecoderMask``, ``ConvDecoderMaskEnsemble``): ``C`` image and ``C`` mask
  channels per stream, ``sigmoid(conv1x1([mask_task, mask_distractor]))``, joint = mixture;
* reward, continuation, actor and critic read the task features only.

Changed (DreamerV3 backbone), with the reason:

* Gaussian latents (``stoch`` 30, ``deter`` 200) -> categorical ``stoch`` 32 x ``classes`` 32,
  ``deter`` 512, ``hidden`` 512 (size S) for both streams;
* ``free_nats`` 3 on the batch-mean KL, ``kl_scale`` 1 -> KL balancing ``beta_dyn`` 0.5,
  ``beta_rep`` 0.1, 1 free nat per step; the distractor's two KL terms are these times
  ``disen_kl_scale``;
* Gaussian image likelihood (``0.5 * SSE``) -> DreamerV3's SSE for the joint and the
  distractor-only image (their 1 : 1.5 ratio is TIA's); Gaussian reward NLL -> symlog two-hot for
  both reward heads, so ``disen_neg_rew_scale`` multiplies a cross-entropy, not a squared error:
  2e4 is TIA's number, not a tuned one for this backbone;
* ``pcont`` (off on DMC, scale 10) -> DreamerV3's continuation head, weight ``cont_scale`` 1;
* TIA's three Adams (model, distractor, decoders; lr 6e-4, each clipped at 100) -> the agent's one
  world-model Adam (lr 1e-4, eps 1e-8) over the sum of both models' losses, with TIA's three groups
  each clipped on its own to DreamerV3's 1000 (:meth:`TIAWorldModel.gradient_clip_groups`;
  ``grad_clip_per_model: false`` clips them together): each model's parameters get the gradients
  TIA's optimisers gave them; the decoders get the joint image gradient once where TIA's
  ``decode_loss`` counted it twice (a constant factor Adam removes);
* Dreamer v1 CNNs (ReLU, depth 26, kernels 4/5-6) -> DreamerV3's (LayerNorm + SiLU, depth 32).

Per-task weights: TIA's paper tunes ``disen_neg_rew_scale`` and ``disen_rec_scale`` per task; its
public code has the single DMC setting above (2e4, 1.5), which is the default here. TIA's Atari
code (DreamerV2, ``DreamerV2/configs.yaml`` ``atari``) adds an adversarial continuation head
(:mod:`.tia_dissociation`); its settings: ``--set world_model.disen_neg_rew_scale=2000 --set
world_model.disen_neg_cont_scale=2000 --set world_model.disen_rec_scale=1.0 --set
world_model.disen_cnn_depth=16``. There TIA's two optimisers share the joint decoder (both update
it); here the decoders are one clip group of the one Adam, as on DMC.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium
import torch
from torch import Tensor

from .base import Batch
from .blocks import ConvDecoder, ConvEncoder, to_compute_dtype
from .branch import LatentBranch, State, reset_where_first
from .distributions import Bernoulli, TwoHot, categorical_entropy, kl_balance
from .filtering import FilteringWorldModel
from .heads import BernoulliHead, TwoHotHead
from .imagination import PolicyBranchImagination
from .plugins.tia import PLUGIN, TIAConfig  # the config and PLUGIN, torch-free
from .tia_dissociation import RewardDissociation
from .tia_parts import MaskDecoderEnsemble, OwnEmbeddingTrunk

__all__ = ["D_PREFIX", "PLUGIN", "TIAConfig", "TIAWorldModel", "factory"]

#: State keys of the distractor branch (its branch keys with this prefix).
D_PREFIX = "d_"


class TIAWorldModel(RewardDissociation, FilteringWorldModel, PolicyBranchImagination):
    """TIA (module docstring; interface in :mod:`.base`, observe loop in :mod:`.filtering`,
    imagination in the task branch by :mod:`.imagination`)."""

    config: TIAConfig

    def __init__(self, config: TIAConfig, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space) -> None:
        super().__init__(config, obs_shape, action_space)
        cfg = config
        disen_depth = cfg.disen_cnn_depth or cfg.cnn_depth
        self.task_encoder = ConvEncoder(self.obs_shape, cfg.cnn_depth)
        self.distractor_encoder = ConvEncoder(self.obs_shape, disen_depth)
        task_embed, distractor_embed = self.task_encoder.out_features, self.distractor_encoder.out_features
        self.embed_size = task_embed + distractor_embed
        self.task_branch = self._branch(cfg.stoch, cfg.classes, cfg.deter, cfg.hidden, 0, task_embed)
        self.distractor_branch = self._branch(
            cfg.disen_stoch or cfg.stoch, cfg.disen_classes or cfg.classes, cfg.disen_deter or cfg.deter,
            cfg.disen_hidden or cfg.hidden, task_embed, self.embed_size,
        )
        task_size, distractor_size = self.task_branch.feature_size, self.distractor_branch.feature_size
        self.policy_feature_size = task_size
        self.mask_decoder = MaskDecoderEnsemble(task_size, distractor_size, self.obs_shape, cfg.cnn_depth, disen_depth)
        self.distractor_only_decoder = ConvDecoder(distractor_size, self.obs_shape, disen_depth)
        self.reward_head = TwoHotHead(task_size, cfg.mlp_units, cfg.mlp_layers, cfg.reward_bins, 0.0)
        self.cont_head = BernoulliHead(task_size, cfg.mlp_units, cfg.mlp_layers, 1.0)
        self._build_adversaries(distractor_size)

    def _branch(self, stoch: int, classes: int, deter: int, hidden: int, start: int, stop: int) -> LatentBranch:
        """A DreamerV3 RSSM branch reading the action and embedding columns ``[start, stop)``."""
        branch = LatentBranch(
            stoch=stoch, classes=classes, deter=deter, hidden=hidden, action_size=self.action_size,
            posterior_step_size=deter, embed_size=stop - start, unimix=self.config.unimix,
        )
        branch.obs_out = OwnEmbeddingTrunk(branch.obs_out, start, stop)
        return branch

    @property
    def policy_branch(self) -> LatentBranch:
        return self.task_branch

    @property
    def latent_branches(self) -> tuple[LatentBranch, LatentBranch]:
        """``(task_branch, distractor_branch)``: the order of the projections and noises."""
        return self.task_branch, self.distractor_branch

    # ------------------------------------------------------------------ networks

    def _frame_chunks(self, frames: Tensor) -> tuple[Tensor, ...]:
        """``frames`` in ``cnn_chunk_frames`` pieces (the CNNs treat frames independently)."""
        size = self.config.cnn_chunk_frames
        return frames.split(size) if 0 < size < frames.shape[0] else (frames,)

    def encode(self, image: Tensor) -> Tensor:
        """``[task embedding, distractor embedding]`` of uint8 images ``[..., H, W, C]``: each
        stream's own CNN encoder (TIA ``_encode``, ``_disen_encode``)."""
        lead = image.shape[:-3]
        frames = image.reshape(-1, *image.shape[-3:])
        embeds = [torch.cat([self.task_encoder(chunk), self.distractor_encoder(chunk)], -1)
                  for chunk in self._frame_chunks(frames)]
        return (embeds[0] if len(embeds) == 1 else torch.cat(embeds)).reshape(*lead, -1)

    def initial(self, batch_size: int) -> State:
        state = self.task_branch.initial(batch_size)
        state.update({D_PREFIX + k: v for k, v in self.distractor_branch.initial(batch_size).items()})
        return state

    def _filter(
        self,
        prev: State,
        prev_action: Tensor,
        task_projection: Tensor,
        distractor_projection: Tensor,
        is_first: Tensor | None,
        initial: State,
        task_noise: Tensor | None = None,
        distractor_noise: Tensor | None = None,
    ) -> tuple[State, tuple[()]]:
        """One step of both RSSMs, each on its own encoder's embedding (TIA Sec. 4.1, both
        ``RSSM.obs_step``): ``h_t = f(h_{t-1}, z_{t-1}, a_{t-1})``, ``z_t ~ q(z_t | h_t, e_t)``,
        the distractor's with the action too, as in TIA's code. No extras."""
        if is_first is not None:
            prev, prev_action = reset_where_first(prev, initial, prev_action, is_first)
        deter = self.task_branch.history(prev["stoch"], prev["deter"], prev_action)
        logit, stoch, _ = self.task_branch.posterior(deter, task_projection, task_noise)
        d_deter = self.distractor_branch.history(prev["d_stoch"], prev["d_deter"], prev_action)
        d_logit, d_stoch, _ = self.distractor_branch.posterior(d_deter, distractor_projection, distractor_noise)
        post = {"deter": deter, "stoch": stoch, "logit": logit, "d_deter": d_deter, "d_stoch": d_stoch, "d_logit": d_logit}
        return post, ()

    def _priors(self, post: State) -> State:
        """Each stream's ``p(z_t | h_t)``."""
        return {
            "deter": post["deter"],
            "logit": self.task_branch.prior_logits(post["deter"]),
            "d_deter": post["d_deter"],
            "d_logit": self.distractor_branch.prior_logits(post["d_deter"]),
        }

    def task_irrelevant_features(self, state: State) -> Tensor:
        """The distractor stream ``[h^-, flatten(z^-)]``, which the policy never reads."""
        return to_compute_dtype(torch.cat([state["d_deter"], state["d_stoch"].flatten(-2)], -1))

    def reward(self, features: Tensor) -> TwoHot:
        """The task reward head ``p(r_t | h^+_t, z^+_t)``."""
        return self.reward_head(features)

    def cont(self, features: Tensor) -> Bernoulli:
        """The continuation ``p(x_t | h^+_t, z^+_t)``, from the task features."""
        return self.cont_head(features)

    # ------------------------------------------------------------------ loss

    def _image_errors(self, task: Tensor, distractor: Tensor, image: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Per-frame SSE ``[B, T]`` of the joint (masked) image and of the distractor-only image,
        and the mean of the mask, over :meth:`_frame_chunks` of frames (TIA ``likes.image``,
        ``likes_disen.disen_only``, with DreamerV3's SSE for the Gaussian log-likelihood)."""
        lead = image.shape[:-3]
        task_p, distractor_p = self.mask_decoder.project(task.reshape(-1, task.shape[-1]),
                                                         distractor.reshape(-1, distractor.shape[-1]))
        only_p = self.distractor_only_decoder.project(distractor.reshape(-1, distractor.shape[-1]))
        frames = image.reshape(-1, *image.shape[-3:])
        joint_sse, only_sse, mask_sums = [], [], []
        chunks = zip(*(self._frame_chunks(x) for x in (task_p, distractor_p, only_p, frames)))
        for t_p, d_p, o_p, x in chunks:
            target = x.float().div_(255.0)
            images = self.mask_decoder.upsample(t_p, d_p)
            joint_sse.append((images.joint - target).square().sum((-3, -2, -1)))
            only_sse.append((self.distractor_only_decoder.upsample(o_p) - target).square().sum((-3, -2, -1)))
            mask_sums.append(images.mask.detach().sum())
        mask_mean = torch.stack(mask_sums).sum() / (frames.shape[0] * frames.shape[1] * frames.shape[2])
        return torch.cat(joint_sse).reshape(lead), torch.cat(only_sse).reshape(lead), mask_mean

    def loss(self, batch: Batch) -> tuple[Tensor, dict[str, Tensor], State]:
        """Both models' losses summed (TIA ``model_loss + model_loss_disen``, Sec. 4.4):

        ``L = KL^+ + image(joint) + reward^+ + cont^+ + disen_kl_scale KL^- + disen_rec_scale
        image(distractor only) - disen_neg_rew_scale NLL(r | distractor features)
        [- disen_neg_cont_scale NLL(cont | distractor features), Atari]``, each KL
        balanced as DreamerV3, averaged over batch and time. The distractor reward head is frozen
        here (an auxiliary group), so its NLL is ascended by the distractor model only.

        Returns:
            ``(loss, metrics, post)``: the terms first, then ``wm/loss``, then diagnostics;
            ``post`` detached.
        """
        cfg = self.config
        image, reward = batch["image"], batch["reward"]
        post, prior, _ = self.observe_sequence(self.encode(image), batch["action"], batch["is_first"])
        task, distractor = self.policy_features(post), self.task_irrelevant_features(post)
        dyn, rep = kl_balance(post["logit"], prior["logit"], cfg.kl_free)
        d_dyn, d_rep = kl_balance(post["d_logit"], prior["d_logit"], cfg.kl_free)
        joint_error, only_error, mask_mean = self._image_errors(task, distractor, image)
        cont_target = 1.0 - batch["is_terminal"].float()
        terms = {
            "wm/kl_dyn": (cfg.beta_dyn, dyn),
            "wm/kl_rep": (cfg.beta_rep, rep),
            "wm/image": (cfg.image_scale, joint_error),
            "wm/reward": (cfg.reward_scale, -self.reward(task).log_prob(reward)),
            "wm/cont": (cfg.cont_scale, -self.cont(task).log_prob(cont_target)),
            "wm/disen_kl_dyn": (cfg.disen_kl_scale * cfg.beta_dyn, d_dyn),
            "wm/disen_kl_rep": (cfg.disen_kl_scale * cfg.beta_rep, d_rep),
            "wm/disen_only_image": (cfg.disen_rec_scale, only_error),
            **self.adversarial_terms(distractor, batch),
        }
        means = {name: value.mean() for name, (_, value) in terms.items()}
        total = torch.stack([terms[name][0] * mean for name, mean in means.items()]).sum()
        metrics = {name: mean.detach() for name, mean in means.items()}
        metrics["wm/loss"] = total.detach()
        with torch.no_grad():
            metrics.update({
                "wm/post_entropy": categorical_entropy(post["logit"]).mean(),
                "wm/prior_entropy": categorical_entropy(prior["logit"]).mean(),
                "wm/disen_post_entropy": categorical_entropy(post["d_logit"]).mean(),
                "wm/disen_prior_entropy": categorical_entropy(prior["d_logit"]).mean(),
                "wm/mask_mean": mask_mean,
            })
        return total, metrics, {k: v.detach() for k, v in post.items()}

    # ------------------------------------------------------------------ reward dissociation

    def gradient_clip_groups(self) -> Sequence[tuple[str, Sequence[torch.nn.Parameter]]]:
        """TIA's three optimisers' groups (``SeparationDreamer._build_model``), each clipped on its
        own: ``task`` (encoder, RSSM, reward and continuation heads: ``model_modules``),
        ``distractor`` (encoder, RSSM, distractor-only decoder: ``disen_modules``) and ``decoders``
        (both mask decoders and their mixer: ``_joint_decode``). ``grad_clip_per_model: false``:
        none, one global clip."""
        if not self.config.grad_clip_per_model:
            return ()

        def params(*modules: torch.nn.Module) -> list[torch.nn.Parameter]:
            return [p for m in modules for p in m.parameters()]

        return (("task", params(self.task_encoder, self.task_branch, self.reward_head, self.cont_head)),
                ("distractor", params(self.distractor_encoder, self.distractor_branch, self.distractor_only_decoder)),
                ("decoders", params(self.mask_decoder)))

    # ------------------------------------------------------------------ analysis

    def reconstructions(self, post: State) -> dict[str, Tensor]:
        """``joint`` (the masked mixture), ``task`` and ``distractor`` (each stream's image),
        ``mask`` (``m``, the task stream's share, as a C-channel image) and ``distractor_only``
        (the distractor-only decoder), TIA's ``image_summary_from_data`` rows."""
        distractor = self.task_irrelevant_features(post)
        images = self.mask_decoder(self.policy_features(post), distractor)
        only = self.distractor_only_decoder(distractor.reshape(-1, distractor.shape[-1]))
        return {
            "joint": images.joint,
            "task": images.task,
            "distractor": images.distractor,
            "mask": images.mask.expand(*images.mask.shape[:-1], self.obs_shape[-1]),
            "distractor_only": only.reshape(*distractor.shape[:-1], *self.obs_shape),
        }

    def imagined_images(self, state: State) -> Tensor:
        """The task decoder's image of imagination states (the task stream, the only one imagined)."""
        features = self.policy_features(state)
        projected = self.mask_decoder.task.project(features.reshape(-1, features.shape[-1]))
        image = self.mask_decoder.task.upsample(projected)[..., : self.obs_shape[-1]]
        return image.reshape(*features.shape[:-1], *self.obs_shape)


#: Build the TIA world model: ``factory(params, *, obs_shape, action_space)``.
factory = TIAWorldModel.factory
