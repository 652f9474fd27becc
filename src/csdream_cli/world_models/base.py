"""The world-model interface every world model implements, and the parts they all share.

The training loop, the agent, the analysis commands (probe, visualize) and the benchmark talk to
a world model only through :class:`WorldModel`. A world model is an ``nn.Module`` built by its
plugin's factory::

    wm = plugin.factory(config, obs_shape=(64, 64, 3), action_space=env.action_space)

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

Every batch starts from the learned initial state (as both torch ports). DreamerV3 v1 instead
carries the last posterior of the previous batch into the next one (``WorldModel.train(data,
state)``); with ``is_first`` resets and 64-step chunks the difference only affects the first
steps of chunks that start mid-episode.

Latent states
-------------
A state is a ``dict[str, Tensor]``. The task-relevant (policy) part always uses the keys
``deter`` (``h`` or ``h^s``, ``[..., deter]``), ``stoch`` (straight-through one-hot sample,
``[..., stoch, classes]``) and ``logit`` (its unimixed log-probs), so the agent's imagination
is the same for every world model. CsRSSM adds ``c_deter``, ``c_stoch``, ``c_logit`` for the
task-irrelevant branch. A *prior* from :meth:`WorldModel.observe` holds ``deter``/``logit``
(and ``c_deter``/``c_logit``) without a sample.

Methods (``...`` = any leading shape)
-------------------------------------
* ``initial(batch_size) -> State``: learned initial state (``deter = tanh(W)``, ``stoch =
  mode(prior(deter))``, DreamerV3 v1).
* ``encode(image uint8 [..., H, W, C]) -> embed [..., E]``: one CNN pass over all frames.
* ``observe(embed [B,T,E], action [B,T,A], is_first [B,T], state=None) -> (post, prior)``,
  states ``[B, T, ...]``; starts from ``state`` (default: :meth:`initial`), resets where
  ``is_first``.
* ``obs_step(state [N], prev_action [N,A], embed [N,E], is_first [N]) -> post [N]``: one
  filtering step, for acting.
* ``img_step(state, action) -> prior_sample``: one imagined step in the task-relevant space only
  (for CsRSSM the c-branch is not used); reads ``deter``/``stoch``, returns
  ``deter``/``stoch``/``logit``.
* ``policy_features(state) -> [..., F]``: ``[h^s, flatten(s)]`` -- what reward, continuation,
  actor and critic see.
* ``task_irrelevant_features(state) -> [..., F_c] | None``: ``[h^c, flatten(c)]``; ``None`` for
  models without a task-irrelevant branch.
* ``decoder_features(state, zero_s=False, zero_c=False) -> [..., F_dec]``: the decoder input,
  optionally with the s- or c-features zeroed (paper Sec. 5.4 visualisation).
* ``decode(features) -> [..., H, W, C]``: mean image in ``[0, 1]`` pixel units.
* ``reward(features) -> TwoHot``, ``cont(features) -> Bernoulli``: heads on policy features.
* ``loss(batch) -> (loss, metrics, post)``: scalar loss to minimise, metrics as detached 0-d
  tensors named ``wm/...``, and the posterior states ``[B, T, ...]`` detached.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

import gymnasium
import torch
from pydantic import Field
from torch import Tensor, nn

from ..config.base import PluginConfig
from ..errors import ConfigError
from .blocks import ConvDecoder, ConvEncoder, check_image_shape, to_compute_dtype
from .branch import LatentBranch, State
from .distributions import Bernoulli, TwoHot, categorical_entropy
from .heads import BernoulliHead, TwoHotHead

Batch = dict[str, Tensor]


class WorldModelConfig(PluginConfig):
    """Fields every world model shares (defaults: DreamerV3 v1 size S, paper Table 1)."""

    cnn_depth: int = Field(32, ge=1, description="CNN channels of the first stage (x1, x2, x4, x8)")
    mlp_units: int = Field(512, ge=1, description="units of the reward and continuation head MLPs")
    mlp_layers: int = Field(2, ge=1, description="hidden layers of the reward and continuation heads")
    unimix: float = Field(0.01, ge=0.0, lt=1.0, description="uniform mixture on latent logits")
    kl_free: float = Field(1.0, ge=0.0, description="free nats of each KL term (summed over latents)")
    image_scale: float = Field(1.0, ge=0.0, description="weight of the image reconstruction loss")
    reward_scale: float = Field(1.0, ge=0.0, description="weight of the reward loss")
    cont_scale: float = Field(1.0, ge=0.0, description="weight of the continuation loss")
    lr: float = Field(1e-4, gt=0.0, description="Adam learning rate of the world model")
    eps: float = Field(1e-8, gt=0.0, description="Adam epsilon of the world model")
    grad_clip: float = Field(1000.0, gt=0.0, description="global gradient-norm clip of the world model")
    reward_bins: int = Field(255, ge=2, description="two-hot bins of the reward head (symlog space, -20..20)")
    cnn_chunk_frames: int = Field(
        256, ge=0,
        description="frames per encoder/decoder pass in the loss (0: all at once); same values, smaller buffers",
    )


def action_spec(action_space: gymnasium.spaces.Space) -> tuple[int, bool]:
    """``(action_size, discrete)`` of a gymnasium space: ``Discrete(n)`` -> one-hot of ``n``,
    1-D ``Box`` -> its length (actions in ``[-1, 1]``)."""
    if isinstance(action_space, gymnasium.spaces.Discrete):
        return int(action_space.n), True
    if isinstance(action_space, gymnasium.spaces.Box) and len(action_space.shape) == 1:
        return int(action_space.shape[0]), False
    raise ConfigError(f"action space {action_space} is not supported; accepted: gymnasium Discrete(n) or a 1-D Box")


class WorldModel(nn.Module, abc.ABC):
    """Base of every world model: the CNN encoder/decoder, reward and continuation heads, the
    shared reconstruction/reward/continuation losses of the ELBO (Eq. 4) and the interface above."""

    config: WorldModelConfig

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
        self.encoder = ConvEncoder(self.obs_shape, config.cnn_depth)
        self.embed_size = self.encoder.out_features
        #: ``agent.compile: steps``: the compiled function one step of the observe loop runs
        #: (:meth:`compile_steps`); None runs it eagerly
        self._observe_step: Any = None

    def _build_heads(self, policy_feature_size: int, decoder_feature_size: int) -> None:
        """Create decoder, reward and continuation heads once the feature sizes are known."""
        cfg = self.config
        self.policy_feature_size = policy_feature_size
        self.decoder_feature_size = decoder_feature_size
        self.decoder = ConvDecoder(decoder_feature_size, self.obs_shape, cfg.cnn_depth)
        self.reward_head = TwoHotHead(policy_feature_size, cfg.mlp_units, cfg.mlp_layers, cfg.reward_bins, 0.0)
        self.cont_head = BernoulliHead(policy_feature_size, cfg.mlp_units, cfg.mlp_layers, 1.0)

    # ----------------------------------------------------------------- interface (abstract)

    @abc.abstractmethod
    def initial(self, batch_size: int) -> State: ...

    @abc.abstractmethod
    def observe(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None = None
    ) -> tuple[State, State]: ...

    @abc.abstractmethod
    def obs_step(self, state: State, prev_action: Tensor, embed: Tensor, is_first: Tensor) -> State: ...

    @property
    @abc.abstractmethod
    def policy_branch(self) -> LatentBranch:
        """The branch whose state is ``deter``/``stoch``/``logit`` (the policy's latent)."""

    @abc.abstractmethod
    def task_irrelevant_features(self, state: State) -> Tensor | None: ...

    @abc.abstractmethod
    def decoder_features(self, state: State, zero_s: bool = False, zero_c: bool = False) -> Tensor: ...

    @abc.abstractmethod
    def latent_losses(
        self, embed: Tensor, batch: Batch
    ) -> tuple[State, dict[str, tuple[float, Tensor]], dict[str, Tensor]]:
        """Infer the posterior over the batch and return its latent loss terms.

        Returns:
            ``(post, terms, extra_metrics)`` where ``terms`` maps a metric name (``wm/...``)
            to ``(weight, per-step loss [B, T])``.
        """

    def compile_steps(self, compile_step: Callable[[Callable], Callable]) -> list[str]:
        """``agent.compile: steps``: have the observe loop run ``compile_step(f)`` (a compiled
        ``f``) for the function ``f`` one of its steps runs (the loop stays Python); returns the
        names of what was compiled.

        The step must draw no random numbers itself: its samples' noise is drawn outside it, in
        the order an eager step would draw it, so compiled and eager runs see the same random
        stream. A world model without such a step compiles nothing (the default)."""
        return []

    # ----------------------------------------------------------------- shared parts

    def policy_features(self, state: State) -> Tensor:
        """``[h^s, flatten(s)]`` (v1 input order ``[deter, stoch]``), in the autocast dtype if any."""
        return to_compute_dtype(torch.cat([state["deter"], state["stoch"].flatten(-2)], -1))

    def encode(self, image: Tensor) -> Tensor:
        """CNN embedding of uint8 images ``[..., H, W, C]`` -> ``[..., E]`` (in chunks of frames)."""
        lead = image.shape[:-3]
        frames = image.reshape(-1, *image.shape[-3:])
        embeds = [self.encoder(chunk) for chunk in self._frame_chunks(frames)]
        return (embeds[0] if len(embeds) == 1 else torch.cat(embeds)).reshape(*lead, -1)

    def _frame_chunks(self, frames: Tensor) -> tuple[Tensor, ...]:
        """``frames`` split along the first axis into ``cnn_chunk_frames`` pieces.

        The CNNs treat frames independently (LayerNorm over channels, no batch statistics), so a
        pass in chunks gives the same values and gradients; only the largest buffers of a step get
        smaller (the README's Performance section has what that saves, and how it was measured).
        """
        size = self.config.cnn_chunk_frames
        return frames.split(size) if 0 < size < frames.shape[0] else (frames,)

    def decode(self, features: Tensor) -> Tensor:
        """Mean image in ``[0, 1]`` pixel units from decoder features ``[..., F_dec]``."""
        lead = features.shape[:-1]
        return self.decoder(features.reshape(-1, features.shape[-1])).reshape(*lead, *self.obs_shape)

    def _image_error(self, features: Tensor, image: Tensor) -> Tensor:
        """``sum over pixels (decode(features) - image / 255)^2`` per frame ``[...]``: the image term of
        Eq. 4 (DreamerV3's MSE reconstruction loss), over :meth:`_frame_chunks` of frames."""
        lead = image.shape[:-3]
        # the decoder's first layer (a matmul) over all frames at once, its convolutions in chunks
        projected = self.decoder.project(features.reshape(-1, features.shape[-1]))
        frames = image.reshape(-1, *image.shape[-3:])
        sums = []
        for p, x in zip(self._frame_chunks(projected), self._frame_chunks(frames)):
            error = self.decoder.upsample(p) - x.float().div_(255.0)
            sums.append(error.square().sum((-3, -2, -1)))
            del error  # the target and the reconstruction are freed here; square() keeps the error
        return (sums[0] if len(sums) == 1 else torch.cat(sums)).reshape(lead)

    def reward(self, features: Tensor) -> TwoHot:
        """``p(r_t | h^s_t, s_t)`` from policy features."""
        return self.reward_head(features)

    def cont(self, features: Tensor) -> Bernoulli:
        """``p(x_t | h^s_t, s_t)`` (continuation) from policy features."""
        return self.cont_head(features)

    def img_step(self, state: State, action: Tensor, noise: Tensor | None = None) -> State:
        """One imagined step of the task-relevant branch only: ``h^s_t = f(h^s_{t-1}, s_{t-1},
        a_{t-1})``, ``s_t ~ p(s_t | h^s_t)`` with a straight-through sample (Eq. 3); ``noise``:
        the sample's ``policy_branch.latent_noise`` (drawn here if None)."""
        return self.policy_branch.img_step(state, action, noise)

    def loss(self, batch: Batch) -> tuple[Tensor, dict[str, Tensor], State]:
        """The world-model loss: ELBO terms (Eq. 4 with Eq. 9-10 KL balancing) plus whatever the
        subclass adds (CsRSSM: lambda * L_MI, Eq. 6). Averaged over batch and time.

        Returns:
            ``(loss, metrics, post)``; metrics are detached 0-d tensors -- the loss terms first in
            a fixed order, then ``wm/loss``, then diagnostics -- and ``post`` is detached.
        """
        cfg = self.config
        image = batch["image"]
        embed = self.encode(image)
        post, terms, metrics = self.latent_losses(embed, batch)
        features = self.policy_features(post)
        terms["wm/image"] = (cfg.image_scale, self._image_error(self.decoder_features(post), image))
        terms["wm/reward"] = (cfg.reward_scale, -self.reward(features).log_prob(batch["reward"]))
        cont_target = 1.0 - batch["is_terminal"].float()
        terms["wm/cont"] = (cfg.cont_scale, -self.cont(features).log_prob(cont_target))
        means = {name: value.mean() for name, (_, value) in terms.items()}
        total = torch.stack([terms[name][0] * mean for name, mean in means.items()]).sum()
        # loss terms first (in order), then the total, then diagnostics
        out = {name: mean.detach() for name, mean in means.items()}
        out["wm/loss"] = total.detach()
        out.update(metrics)
        with torch.no_grad():
            out["wm/post_entropy"] = categorical_entropy(post["logit"]).mean()
        return total, out, {k: v.detach() for k, v in post.items()}

    def extra_repr(self) -> str:
        params = sum(p.numel() for p in self.parameters())
        return f"obs_shape={self.obs_shape}, action_size={self.action_size}, parameters={params:,}"
