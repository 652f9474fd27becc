"""Iso-Dream's imagination and images (Pan et al. 2022; panmt/Iso-Dream ``dmc_carla_iso/models.py``):
:class:`IsoDreamImagination` is that part of :class:`~.iso_dream.IsoDreamWorldModel`.

* imagination (``ImagBehavior._imagine``): both branches rolled out from every posterior step, the
  action-conditioned one under the policy's actions and the action-free one without actions (the
  paper's isolated noncontrollable dynamics);
* CARLA's ``rollout_policy`` (``ImagBehavior._imagine`` with ``self.men``, ``RSSM.get_feat_rollout_policy``,
  ``Dreamer._policy``): the actor and the critic read ``Attention(sg(x_t), sg(f_t .. f_{t+W-1}))``,
  ``x_t = [h_t, s_t]`` the action branch's features and ``f`` the free features of the current state
  and of ``W - 1`` imagined action-free futures (:data:`WINDOW_KEY`). An imagination state carries
  that window and the free state ``W - 1`` steps ahead (:data:`AHEAD_PREFIX`); each imagined step
  rolls that free state one step on (its noise from ``imagination_noise``) and shifts the window
  by one. Acting rolls the free branch ``W - 1`` steps ahead of the posterior (the reference's
  ``_policy`` loop of ``window`` steps, whose last result it never reads). The attention is
  trained by the critic's optimiser on the critic's loss (``_value_opt`` over the value and
  attention parameters, clipped together); the actor reads its output detached.
* images: the three-way mask decoder of features (``TrippleDecoder``), the static background,
  and the reconstruction and imagination rows of ``visualize`` (``WorldModel.video_pred``).

Changed from the reference's ``_imagine``: one rollout of the free branch is both the window and
the state's free part (the reward and continuation read ``f_t``, the window's first entry), where
the reference rolls the state's free part and the window's ``men`` as two samples of the same
futures; and the window's futures are rolled one step per imagined step (kept in the state),
not ``window + horizon`` steps before the rollout starts -- the same futures.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .base import TERMINAL_KEY, Batch, Noise, WorldModel, flatten_batch
from .blocks import to_compute_dtype
from .branch import LatentBranch, State
from .iso_dream_parts import Attention, IsoDreamConfig, MaskDecoder, StaticBackground, compose

#: State keys of the action-free branch (its branch keys with this prefix).
FREE_PREFIX = "free_"
#: The posterior key holding each sequence's static-background context (``[B, T, init_frame * units]``).
STATIC_KEY = "static_context"
#: ``rollout_policy``: the imagination-state key of the window of free features ``[N, W, F_free]``.
WINDOW_KEY = "free_window"
#: ``rollout_policy``: the prefix of the free branch's state ``W - 1`` steps ahead (``deter``, ``stoch``).
AHEAD_PREFIX = "ahead_"


class IsoDreamImagination(WorldModel):
    """Imagination of both Iso-Dream branches and the images of its decoders (module docstring)."""

    config: IsoDreamConfig
    action_branch: LatentBranch
    free_branch: LatentBranch
    action_decoder: MaskDecoder
    free_decoder: MaskDecoder
    background: StaticBackground
    attention: Attention | None

    def action_features(self, state: State) -> Tensor:
        """``[h_t, flatten(s_t)]``: the action branch's features."""
        return to_compute_dtype(torch.cat([state["deter"], state["stoch"].flatten(-2)], -1))

    def free_features(self, state: State) -> Tensor:
        """``[h'_t, flatten(z_t)]``: the action-free branch's features (of a ``rollout_policy``
        imagination state: its window's first entry)."""
        if WINDOW_KEY in state:
            return state[WINDOW_KEY][..., 0, :]
        return to_compute_dtype(torch.cat([state["free_deter"], state["free_stoch"].flatten(-2)], -1))

    def free_window(self, deter: Tensor, stoch: Tensor, noises: list[Tensor] | None = None) -> tuple[Tensor, State]:
        """``rollout_policy``: the free features of the free state ``(deter, stoch)`` and of the
        ``W - 1`` free states rolled out after it without actions, ``[N, W, F_free]``, and the last
        of those states (``deter``/``stoch``). ``noises``: the ``W - 1`` steps' latent noise (drawn
        here if None: acting and the imagination start draw it, never a compiled step)."""
        state = {"deter": deter, "stoch": stoch}
        features = [self.free_features({"free_deter": deter, "free_stoch": stoch})]
        for step in range(self.config.window - 1):
            state = self.free_branch.img_step(state, None, None if noises is None else noises[step])
            features.append(self.free_features({"free_deter": state["deter"], "free_stoch": state["stoch"]}))
        return torch.stack(features, -2), {"deter": state["deter"], "stoch": state["stoch"]}

    @property
    def behaviour_feature_size(self) -> int:
        """The action branch's feature width under ``rollout_policy`` (the attention's output), else
        the policy features'."""
        return self.action_branch.feature_size if self.attention is not None else self.policy_feature_size

    def behaviour_features(self, state: State, features: Tensor) -> Tensor:
        """``rollout_policy`` (reference ``get_feat_rollout_policy``): ``Attention(sg(x_t), sg(window))``
        with the state's window, or for a posterior (acting) a window rolled out here; else ``features``."""
        if self.attention is None:
            return features
        window = state[WINDOW_KEY] if WINDOW_KEY in state else self.free_window(state["free_deter"],
                                                                                 state["free_stoch"])[0]
        return self.attention(self.action_features(state).detach(), window.detach())

    def critic_parameters(self) -> tuple[torch.nn.Parameter, ...]:
        """``rollout_policy``: the attention's parameters (the reference's ``_value_opt``)."""
        return () if self.attention is None else tuple(self.attention.parameters())

    def imagination_start(self, post: State, batch: Batch) -> State:
        """Both branches' ``deter``/``stoch`` of every posterior step, flattened, with ``is_terminal``
        (``autoencoder``: the posterior covers frames ``1..T-1``, the flags are those frames').
        ``rollout_policy``: the free part is the window rolled out from the posterior's free state
        and the free state ``W - 1`` steps ahead."""
        keys = ("deter", "stoch", "free_deter", "free_stoch")
        start = {key: flatten_batch(post[key]) for key in keys}
        if self.attention is not None:
            window, ahead = self.free_window(start.pop("free_deter"), start.pop("free_stoch"))
            start.update({WINDOW_KEY: window, **{AHEAD_PREFIX + k: v for k, v in ahead.items()}})
        terminal = batch["is_terminal"]
        start[TERMINAL_KEY] = flatten_batch(terminal[:, terminal.shape[1] - post["deter"].shape[1] :])
        return start

    def imagination_noise(self, batch_size: int, device: torch.device | str) -> tuple[Tensor, Tensor]:
        """The action branch's latent noise, then the free branch's (the order of an eager step)."""
        return self.action_branch.latent_noise(batch_size, device), self.free_branch.latent_noise(batch_size, device)

    def imagine_step(self, state: State, action: Tensor, noise: Noise | None = None) -> State:
        """One imagined step of both branches: the action branch's prior after ``action``, the free
        branch's prior without it (the paper rolls the noncontrollable states out on their own;
        ``autoencoder``: its GRU reads a zero embedding, see :class:`~.iso_dream_parts.EmbedInputBranch`)."""
        action_noise, free_noise = noise if isinstance(noise, tuple) else (None, None)
        out = self.action_branch.img_step({"deter": state["deter"], "stoch": state["stoch"]}, action, action_noise)
        if WINDOW_KEY in state:  # rollout_policy: the window shifts by one, its newest future rolled on
            ahead = self.free_branch.img_step({"deter": state["ahead_deter"], "stoch": state["ahead_stoch"]}, None,
                                              free_noise)
            newest = self.free_features({"free_deter": ahead["deter"], "free_stoch": ahead["stoch"]})
            out[WINDOW_KEY] = torch.cat([state[WINDOW_KEY][:, 1:], newest.unsqueeze(1)], 1)
            out.update({AHEAD_PREFIX + "deter": ahead["deter"], AHEAD_PREFIX + "stoch": ahead["stoch"]})
            return out
        free = self.free_branch.img_step({"deter": state["free_deter"], "stoch": state["free_stoch"]}, None, free_noise)
        out.update({FREE_PREFIX + k: v for k, v in free.items()})
        return out

    # ------------------------------------------------------------------ images

    def decode(self, action_features: Tensor, free_features: Tensor, static: Tensor) -> dict[str, Tensor]:
        """The three-way mask decoder (reference ``TrippleDecoder``) for features ``[N, F]`` and static images
        ``[N, H, W, C]``: ``joint``, each branch's image and mask (``[N, H, W, C]``/``[N, H, W, 1]``)."""
        action_image, action_mask = self.action_decoder(action_features)
        free_image, free_mask = self.free_decoder(free_features)
        joint = compose(action_image, action_mask, free_image, free_mask, static)
        return {"joint": joint, "action_image": action_image, "action_mask": action_mask,
                "free_image": free_image, "free_mask": free_mask}

    def static_images(self, post: State) -> Tensor:
        """``[B, H, W, C]``: each sequence's static background (from its first ``init_frame`` frames)."""
        return self.background(post[STATIC_KEY][:, 0])

    def _decoded(self, state: State, static: Tensor) -> dict[str, Tensor]:
        """:meth:`decode` of states ``[..., ...]`` with any leading shape."""
        action, free = self.action_features(state), self.free_features(state)
        lead = action.shape[:-1]
        out = self.decode(action.reshape(-1, action.shape[-1]), free.reshape(-1, free.shape[-1]),
                          static.reshape(-1, *static.shape[-3:]))
        return {k: v.reshape(*lead, *v.shape[1:]) for k, v in out.items()}

    def reconstructions(self, post: State) -> dict[str, Tensor]:
        """``joint``; ``action`` ``m1 x_action``, ``free`` ``m2 x_free``, ``static`` ``x_static``
        (the reference's ``video_pred`` rows), and the three masks as grey images (the static
        mask ``1 - m1 - m2`` clamped to ``[0, 1]``)."""
        static = self.static_images(post).unsqueeze(1).expand(-1, post["deter"].shape[1], -1, -1, -1)
        out = self._decoded(post, static)
        channels = self.obs_shape[-1]
        m1, m2 = out["action_mask"], out["free_mask"]
        return {
            "joint": out["joint"].clamp(0.0, 1.0),  # where m1 + m2 > 1 the composite may leave [0, 1]
            "action": m1 * out["action_image"],
            "free": m2 * out["free_image"],
            "static": static,
            "action_mask": m1.expand(*m1.shape[:-1], channels),
            "free_mask": m2.expand(*m2.shape[:-1], channels),
            "static_mask": (1.0 - m1 - m2).clamp(0.0, 1.0).expand(*m1.shape[:-1], channels),
        }

    def imagined_images(self, state: State) -> Tensor:
        """Imagination states composed as ``m1 x_action + m2 x_free`` (the static background zeroed:
        an imagination state carries both branches, not the first frames of its sequence)."""
        zeros = state["deter"].new_zeros(*state["deter"].shape[:-1], *self.obs_shape)
        return self._decoded(state, zeros)["joint"].clamp(0.0, 1.0)


