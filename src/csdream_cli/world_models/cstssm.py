"""The Collider-structure Transformer State-Space Model (CsTSSM, paper Appendix E.7): ``cstssm``.

TransDreamer's TSSM (:mod:`.tssm`) with the collider structure of CsRSSM (:mod:`.csrssm`):

* dual transformer dynamics: ``h^s_t = f(s_{<t}, a_{<t})`` and ``h^c_t = f(c_{<t})`` -- two
  :class:`~.transformer.TransformerStream` s, the c-stream's tokens never read an action -- with the
  priors ``p(s_t | h^s_t)`` and ``p(c_t | h^c_t)``;
* parallel collider inference ``q(c_t | o_t)`` then ``q(s_t | c_t, o_t)`` (the c-sample concatenated
  to the s-posterior's input, as CsRSSM, D.2): neither reads a history, so the whole sequence is
  encoded at once before the transformers run over it;
* decoder ``p(o_t | h^s, s, h^c, c)``; reward, continuation, actor and critic on ``(h^s, s)``;
  imagination rolls out the s-stream alone;
* loss ``L_ELBO + lambda L_MI`` (Eq. 6) with each stream's KL balanced as Eq. 9-10 and the
  decoupling term ``L_MI = KL[q_phi(s_t | c_t, o_t) || q_xi(s_t | o_t)]`` (E.7: "the variational
  estimator q_xi(s_t | o_t) ... without conditioning on c_t", Eq. 5 without the histories). q_xi is
  read as CsRSSM reads D.2 (``mi_estimator``): ``c_hidden``, one linear layer on the detached hidden
  features of the c-posterior (here of ``e_t`` alone), or ``own_trunk``, its own hidden layer on
  ``sg(e_t)`` and the linear layer. CsRSSM's q_xi methods are bound to its GRU branches' inputs
  ``(h^c, h^s, e_t)``, so they are restated here for ``e_t``, from the same distribution functions.

Variants, as ``csrssm``'s (D.3): ``csdreamer`` (all of the above; registered as
``cstransdreamer``), ``no_mi`` (no ``L_MI``, no q_xi) and ``no_cd`` (``q(s_t | o_t)``, ELBO only).
Sizes: the config has csrssm's keys (``s_deter`` / ``c_deter``: the two transformers' widths), so a
preset's csrssm sizes carry over; the transformer settings are TSSM's (:mod:`.tssm`).
"""

from __future__ import annotations

import gymnasium
import torch
from torch import Tensor, nn

from .base import TERMINAL_KEY, Batch, Noise, flatten_batch
from .blocks import DenseNormAct, output_linear, to_compute_dtype
from .branch import State
from .csrssm import collider_kl_terms
from .distributions import categorical_kl, one_hot_noise, straight_through, unimix_logits
from .elbo import ElboWorldModel, LossTerms
from .plugins.cstssm import PLUGIN, CsTSSMConfig  # the config and PLUGIN, torch-free
from .transformer import STREAM_KEYS, LatentHead, TransformerStream
from .tssm import step_noises

__all__ = ["C_PREFIX", "PLUGIN", "CsTSSMConfig", "CsTSSMWorldModel", "factory", "stream_state"]

#: State keys of the task-irrelevant stream (its stream keys with this prefix).
C_PREFIX = "c_"


def stream_state(state: State, prefix: str = "") -> State:
    """The keys of one stream of a CsTSSM state, without their prefix."""
    return {key: state[prefix + key] for key in STREAM_KEYS}


class CsTSSMWorldModel(ElboWorldModel):
    """CsTSSM (module docstring; interface in :mod:`.base`, loss parts in :mod:`.elbo`)."""

    config: CsTSSMConfig

    def __init__(self, config: CsTSSMConfig, obs_shape: tuple[int, int, int], action_space: gymnasium.spaces.Space) -> None:
        super().__init__(config, obs_shape, action_space)
        cfg = config
        self.collider = cfg.variant != "no_cd"
        self.c_stream = TransformerStream(  # E.7: h^c from past c only, never an action
            stoch=cfg.c_stoch, classes=cfg.c_classes, deter=cfg.c_deter, hidden=cfg.c_hidden, action_size=0,
            layers=cfg.layers, heads=cfg.heads, context=cfg.context, unimix=cfg.unimix,
        )
        self.s_stream = TransformerStream(
            stoch=cfg.s_stoch, classes=cfg.s_classes, deter=cfg.s_deter, hidden=cfg.s_hidden,
            action_size=self.action_size, layers=cfg.layers, heads=cfg.heads, context=cfg.context, unimix=cfg.unimix,
        )
        c_latent = cfg.c_stoch * cfg.c_classes
        self.c_posterior = LatentHead(self.embed_size, cfg.c_hidden, cfg.c_stoch, cfg.c_classes, cfg.unimix)
        s_inputs = self.embed_size + (c_latent if self.collider else 0)  # q(s | c, o) or, no_cd, q(s | o)
        self.s_posterior = LatentHead(s_inputs, cfg.s_hidden, cfg.s_stoch, cfg.s_classes, cfg.unimix)
        #: lambda of Eq. 6 actually applied (0 for ``no_mi`` and ``no_cd``)
        self.mi_weight = cfg.lambda_mi if cfg.variant == "csdreamer" else 0.0
        #: q_xi(s_t | o_t) (``mi_estimator``); absent at lambda 0
        self.variational_estimator: nn.Module | None = None
        if self.mi_weight > 0:
            head = output_linear(cfg.c_hidden, cfg.s_stoch * cfg.s_classes, 1.0)
            self.variational_estimator = (
                head if cfg.mi_estimator == "c_hidden" else nn.Sequential(DenseNormAct(self.embed_size, cfg.c_hidden), head)
            )
        self._build_heads(self.s_stream.feature_size, self.s_stream.feature_size + self.c_stream.feature_size)

    def initial(self, batch_size: int) -> State:
        state = self.s_stream.initial(batch_size)
        state.update({C_PREFIX + k: v for k, v in self.c_stream.initial(batch_size).items()})
        return state

    # ------------------------------------------------------------------ inference (E.7)

    def _posteriors(
        self, embed: Tensor, c_noise: Tensor | None = None, s_noise: Tensor | None = None
    ) -> tuple[State, Tensor]:
        """The collider inference of embeddings of any leading shape, no history: ``q(c_t | o_t)``,
        then ``q(s_t | c_t, o_t)`` (``no_cd``: ``q(s_t | o_t)``); the samples are drawn c first.
        Returns ``stoch``/``logit``/``c_stoch``/``c_logit`` and the c-posterior's hidden features."""
        c_logit, c_probs, c_hidden = self.c_posterior(embed)
        c = straight_through(c_probs, c_noise)
        s_input = torch.cat([embed, c.flatten(-2).to(embed.dtype)], -1) if self.collider else embed
        s_logit, s_probs, _ = self.s_posterior(s_input)
        s = straight_through(s_probs, s_noise)
        return {"stoch": s, "logit": s_logit, "c_stoch": c, "c_logit": c_logit}, c_hidden

    def obs_step(self, state: State, prev_action: Tensor, embed: Tensor, is_first: Tensor) -> State:
        """Both histories from their caches (the c-stream without the action), then the collider
        inference of ``o_t``."""
        s_step = self.s_stream.step(stream_state(state), prev_action, is_first)
        c_step = self.c_stream.step(stream_state(state, C_PREFIX), None, is_first)
        latents, _ = self._posteriors(embed)
        return {**s_step, **{C_PREFIX + k: v for k, v in c_step.items()}, **latents}

    def observe_with_hidden(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None = None
    ) -> tuple[State, State, Tensor]:
        """:meth:`observe` plus the c-posterior hidden features ``[B, T, c_hidden]`` (q_xi's input)."""
        cfg = self.config
        draws = [(cfg.c_stoch, cfg.c_classes), (cfg.s_stoch, cfg.s_classes)]
        c_noise, s_noise = step_noises(draws, embed.shape[0], embed.shape[1], embed.device)
        post, c_hidden = self._posteriors(embed, c_noise, s_noise)  # the whole sequence at once
        s_before = None if state is None else stream_state(state)
        c_before = None if state is None else stream_state(state, C_PREFIX)
        deter, keys, values = self.s_stream.observe(post["stoch"], action, is_first, s_before)
        c_deter, c_keys, c_values = self.c_stream.observe(post["c_stoch"], None, is_first, c_before)
        post.update(deter=deter, keys=keys, values=values, c_deter=c_deter, c_keys=c_keys, c_values=c_values)
        prior = {
            "deter": deter,
            "logit": self.s_stream.prior(deter)[0],  # p(s_t | h^s_t)
            "c_deter": c_deter,
            "c_logit": self.c_stream.prior(c_deter)[0],  # p(c_t | h^c_t)
        }
        return post, prior, c_hidden

    def observe(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State | None = None
    ) -> tuple[State, State]:
        """Posterior and prior ``[B, T, ...]`` in one pass over time (both streams; the posterior
        holds each step's token ``keys``/``values``, ``c_keys``/``c_values`` as :mod:`.tssm`'s)."""
        post, prior, _ = self.observe_with_hidden(embed, action, is_first, state)
        return post, prior

    # ------------------------------------------------------------------ features

    def policy_features(self, state: State) -> Tensor:
        """``[h^s, flatten(s)]``, in the autocast dtype if any."""
        return to_compute_dtype(torch.cat([state["deter"], state["stoch"].flatten(-2)], -1))

    def task_irrelevant_features(self, state: State) -> Tensor:
        """``[h^c, flatten(c)]``."""
        return to_compute_dtype(torch.cat([state["c_deter"], state["c_stoch"].flatten(-2)], -1))

    def decoder_features(self, state: State, zero_s: bool = False, zero_c: bool = False) -> Tensor:
        """``[h^s, s, h^c, c]``; ``zero_s``/``zero_c`` zero one part (Sec. 5.4); with ``zero_c`` the
        c-keys are not read, so an imagination state decodes too."""
        s_features = self.policy_features(state)
        if zero_c:
            c_features = s_features.new_zeros(*s_features.shape[:-1], self.c_stream.feature_size)
        else:
            c_features = self.task_irrelevant_features(state)
        if zero_s:
            s_features = torch.zeros_like(s_features)
        return torch.cat([s_features, c_features], -1)

    # ------------------------------------------------------------------ imagination (s-stream only)

    def imagination_start(self, post: State, batch: Batch) -> State:
        """Every posterior step's ``h^s_t``, ``s_t`` and s-cache (its own sequence and episode, at
        most ``context - 1`` steps back), ``[B*T, ...]``; nothing of the c-stream."""
        start = {key: flatten_batch(post[key]) for key in ("deter", "stoch", "logit")}
        start.update(self.s_stream.start_cache(post["keys"], post["values"], batch["is_first"]))
        start[TERMINAL_KEY] = flatten_batch(batch["is_terminal"])
        return start

    def imagination_noise(self, batch_size: int, device: torch.device | str) -> Tensor:
        """The uniforms of one s-prior sample ``[N, s_stoch, 1]``."""
        return one_hot_noise((batch_size, self.config.s_stoch, self.config.s_classes), device)

    def imagine_step(self, state: State, action: Tensor, noise: Noise | None = None) -> State:
        """``h^s_t`` from the s-cache and ``[s_{t-1}, a_{t-1}]``, ``s_t ~ p(s_t | h^s_t)``."""
        assert noise is None or isinstance(noise, Tensor), "the s-stream draws one noise tensor"
        step = self.s_stream.step(state, action, None)
        logit, probs = self.s_stream.prior(step["deter"])
        return {**step, "stoch": straight_through(probs, noise), "logit": logit}

    # ------------------------------------------------------------------ losses

    def variational_logits(self, c_hidden: Tensor, embed: Tensor) -> Tensor:
        """q_xi(s_t | o_t) logits (E.7, D.2): the detached c-posterior hidden features (``c_hidden``)
        or the detached embedding (``own_trunk``) through q_xi, unimixed."""
        assert self.variational_estimator is not None, "q_xi exists only for csdreamer with lambda_mi > 0"
        q_input = c_hidden if self.config.mi_estimator == "c_hidden" else to_compute_dtype(embed)
        logit = self.variational_estimator(q_input.detach())
        cfg = self.config
        return unimix_logits(logit.unflatten(-1, (cfg.s_stoch, cfg.s_classes)), cfg.unimix)

    def mi_upper_bound(self, s_logit: Tensor, c_hidden: Tensor, embed: Tensor) -> Tensor:
        """L_MI per step, ``KL[q_phi(s_t | c_t, o_t) || q_xi(s_t | sg(o_t))]`` summed over the latents
        (Eq. 5 as E.7 adapts it); both sides get gradients, q_xi's inputs are detached (as
        :meth:`.csrssm.CsRSSMWorldModel.mi_upper_bound`)."""
        return categorical_kl(s_logit, self.variational_logits(c_hidden, embed))

    def latent_losses(self, embed: Tensor, batch: Batch) -> tuple[State, LossTerms, dict[str, Tensor]]:
        """Both streams' KL terms of Eq. 4 balanced as Eq. 9-10, plus ``lambda L_MI`` (Eq. 5-6)."""
        post, prior, c_hidden = self.observe_with_hidden(embed, batch["action"], batch["is_first"])
        terms, metrics = collider_kl_terms(self.config, post, prior)
        if self.variational_estimator is not None:
            terms["wm/mi_upper_bound"] = (self.mi_weight, self.mi_upper_bound(post["logit"], c_hidden, embed))
        return post, terms, metrics


#: Build the CsTSSM world model: ``factory(params, *, obs_shape, action_space)``.
factory = CsTSSMWorldModel.factory
