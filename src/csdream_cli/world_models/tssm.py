"""TransDreamer's Transformer State-Space Model (TSSM; Chen et al. 2022): the ``tssm`` world model.

* myopic posterior ``q(z_t | o_t)``: reads the image embedding only, never the history, so the
  whole sequence is encoded in parallel (TransDreamer ``infer_post_stoch``, ``q_trans: False``);
* history ``h_t = f(z_{<t}, a_{<t})``: a causal transformer over the tokens ``[z_{t-1}, a_{t-1}]``
  (:class:`~.transformer.TransformerStream`: positional encoding, context, KV cache), run over a
  training sequence once;
* prior ``p(z_t | h_t)``; decoder, reward and continuation on ``[h_t, z_t]``, as are the actor and
  the critic (TransDreamer ``get_feature``: ``[stoch, deter]``).

Carried over from TransDreamer (``config_files/configs_atari.py``): 32 x 32 discrete latents
(``stoch_size``, ``stoch_discrete``) with straight-through samples (``ST: True``), 6 layers of 8
heads of 64 units, pre-LayerNorm, the myopic posterior, imagination from the posterior's own
context (``imagine_ahead``). Changed: width 512 (``d_model: 600``; DreamerV3 size S, as every
csdream model), ``hidden`` 512 (``hidden_size: 600``), context 64, rotary positions and no dropout
(see :mod:`.transformer`); DreamerV3's machinery instead of TransDreamer's -- unimix 1%, symlog
two-hot reward (TransDreamer: a Normal on ``tanh(r)``), the CNN encoder and decoder with an MSE
image loss (TransDreamer: a Normal of sigma 0.3), continuation weight 1 (``pcont_scale: 5``), KL
balancing ``beta_dyn 0.5, beta_rep 0.1`` with 1 free nat per step (TransDreamer: ``kl_scale 0.1,
kl_balance 0.8, free_nats 0``) over every step, an episode's first included (its token is the
learned initial latent's; TransDreamer has no prior at step 0 and drops it), the agent's actor,
critic and return normalisation (TransDreamer's actor/critic sizes, learning rates and AdamW are
not carried over: the agent's are DreamerV3's). Imagination starts from every posterior step
(DreamerV3), each with the cached tokens of its own sequence up to that step and since the
episode's start (TransDreamer: one random start index per batch, imagined to the sequence's end,
``imagine_ahead``).
"""

from __future__ import annotations

import gymnasium
import torch
from torch import Tensor

from .base import TERMINAL_KEY, Batch, Noise, flatten_batch
from .blocks import to_compute_dtype
from .branch import State
from .distributions import categorical_entropy, kl_balance, one_hot_noise, straight_through
from .elbo import ElboWorldModel, LossTerms
from .plugins.transformer_fields import TransformerFields
from .plugins.tssm import PLUGIN, TSSMConfig  # the config and PLUGIN, torch-free
from .transformer import STREAM_KEYS, LatentHead, TransformerStream

__all__ = ["PLUGIN", "TSSMConfig", "TSSMWorldModel", "TransformerFields", "factory", "step_noises"]


def step_noises(draw: list[tuple[int, int]], batch: int, steps: int, device: torch.device) -> list[Tensor]:
    """The posterior noise of ``steps`` steps ``[batch, steps, stoch, 1]`` for each ``(stoch, classes)``
    of ``draw``: drawn step by step, in ``draw``'s order within a step, as ``steps`` calls of
    ``obs_step`` draw them (so that a parallel observe and a step loop see the same samples)."""
    per_step = [[one_hot_noise((batch, s, c), device) for s, c in draw] for _ in range(steps)]
    return [torch.stack(noises, 1) for noises in zip(*per_step)]


class TSSMWorldModel(ElboWorldModel):
    """TransDreamer's TSSM (module docstring; interface in :mod:`.base`, loss parts in :mod:`.elbo`)."""

    config: TSSMConfig

    def __init__(self, config: TSSMConfig, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space) -> None:
        super().__init__(config, obs_shape, action_space)
        cfg = config
        self.stream = TransformerStream(
            stoch=cfg.stoch, classes=cfg.classes, deter=cfg.deter, hidden=cfg.hidden, action_size=self.action_size,
            layers=cfg.layers, heads=cfg.heads, context=cfg.context, unimix=cfg.unimix,
        )
        #: q(z_t | o_t): the myopic posterior (TransDreamer ``post_stoch_mlp`` on the embedding)
        self.posterior = LatentHead(self.embed_size, cfg.hidden, cfg.stoch, cfg.classes, cfg.unimix)
        self._build_heads(self.stream.feature_size, self.stream.feature_size)

    def initial(self, batch_size: int) -> State:
        return self.stream.initial(batch_size)

    def _posterior(self, embed: Tensor, noise: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``q(z_t | o_t)`` of embeddings of any leading shape: ``(logit, straight-through sample)``."""
        logit, probs, _ = self.posterior(embed)
        return logit, straight_through(probs, noise)

    def obs_step(self, state: State, prev_action: Tensor, embed: Tensor, is_first: Tensor) -> State:
        """``h_t`` from the cached context and ``[z_{t-1}, a_{t-1}]`` (reset where ``is_first``), then
        ``z_t ~ q(z_t | o_t)``."""
        step = self.stream.step({k: state[k] for k in STREAM_KEYS}, prev_action, is_first)
        logit, stoch = self._posterior(embed)
        return {**step, "stoch": stoch, "logit": logit}

    def observe(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None = None
    ) -> tuple[State, State]:
        """Posterior and prior ``[B, T, ...]`` in one pass over time: ``q(z_t | o_t)`` of every step,
        then the transformer over the sequence of samples. The posterior holds ``deter``, ``stoch``,
        ``logit`` and each step's token ``keys``/``values`` ``[B, T, layers, width]`` (what
        :meth:`imagination_start` builds the caches of); ``state`` (an :meth:`obs_step` state, default
        :meth:`initial`) gives the context before the first step."""
        batch, steps = embed.shape[:2]
        (noise,) = step_noises([(self.config.stoch, self.config.classes)], batch, steps, embed.device)
        logit, stoch = self._posterior(embed, noise)
        deter, keys, values = self.stream.observe(stoch, action, is_first, state)
        post = {"deter": deter, "stoch": stoch, "logit": logit, "keys": keys, "values": values}
        return post, {"deter": deter, "logit": self.stream.prior(deter)[0]}

    def policy_features(self, state: State) -> Tensor:
        """``[h_t, flatten(z_t)]``, in the autocast dtype if any."""
        return to_compute_dtype(torch.cat([state["deter"], state["stoch"].flatten(-2)], -1))

    # ----------------------------------------------------------------- imagination

    def imagination_start(self, post: State, batch: Batch) -> State:
        """Every posterior step ``[B*T, ...]``: its ``h_t``, ``z_t`` and the KV cache of the steps
        before it in its own sequence and episode (at most ``context - 1``)."""
        start = {key: flatten_batch(post[key]) for key in ("deter", "stoch", "logit")}
        start.update(self.stream.start_cache(post["keys"], post["values"], batch["is_first"]))
        start[TERMINAL_KEY] = flatten_batch(batch["is_terminal"])
        return start

    def imagination_noise(self, batch_size: int, device: torch.device | str) -> Tensor:
        """The uniforms of one prior sample ``[N, stoch, 1]``."""
        return one_hot_noise((batch_size, self.config.stoch, self.config.classes), device)

    def imagine_step(self, state: State, action: Tensor, noise: Noise | None = None) -> State:
        """``h_t`` from the cache and ``[z_{t-1}, a_{t-1}]``, ``z_t ~ p(z_t | h_t)`` (straight-through)."""
        assert noise is None or isinstance(noise, Tensor), "the TSSM draws one noise tensor"
        step = self.stream.step(state, action, None)
        logit, probs = self.stream.prior(step["deter"])
        return {**step, "stoch": straight_through(probs, noise), "logit": logit}

    # ----------------------------------------------------------------- loss and analysis

    def latent_losses(self, embed: Tensor, batch: Batch) -> tuple[State, LossTerms, dict[str, Tensor]]:
        """KL balancing with free bits per step (DreamerV3; TransDreamer's own weights in the docstring)."""
        cfg = self.config
        post, prior = self.observe(embed, batch["action"], batch["is_first"])
        dyn, rep = kl_balance(post["logit"], prior["logit"], cfg.kl_free)
        terms = {"wm/kl_dyn": (cfg.beta_dyn, dyn), "wm/kl_rep": (cfg.beta_rep, rep)}
        metrics = {"wm/prior_entropy": categorical_entropy(prior["logit"].detach()).mean()}
        return post, terms, metrics

    def decoder_features(self, state: State, zero_s: bool = False, zero_c: bool = False) -> Tensor:
        """``[h_t, flatten(z_t)]``; ``zero_s`` zeroes them, ``zero_c`` is a no-op (no c-stream)."""
        features = self.policy_features(state)
        return torch.zeros_like(features) if zero_s else features

    def task_irrelevant_features(self, state: State) -> None:
        """The TSSM has no task-irrelevant latent: always ``None``."""


#: Build the TSSM world model: ``factory(params, *, obs_shape, action_space)``.
factory = TSSMWorldModel.factory
