"""One latent branch of an RSSM: history GRU, transition prior and observation posterior.

DreamerV3's RSSM is one :class:`LatentBranch`; CsRSSM (Eq. 3) is two of them -- the
task-relevant branch (``h^s``, ``s``; the GRU input is ``[s_{t-1}, a_{t-1}]``) and the
task-irrelevant branch (``h^c``, ``c``; the GRU input is ``c_{t-1}`` only, ``action_size=0``).
The world model decides what the posterior sees besides the image embedding
(``posterior_step_size`` features that change every step, e.g. ``[h^c, h^s, c_t]``).

A branch state is a dict with ``deter`` (``h``, ``[N, deter]``), ``stoch`` (straight-through
one-hot sample, ``[N, stoch, classes]``) and ``logit`` (unimixed log-probs of that sample's
distribution, ``[N, stoch, classes]``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..kernels import linear, norm_silu
from .blocks import DenseNormAct, LayerNorm, LayerNormGRUCell, init_normal_fan_avg_, output_linear
from .distributions import mode_one_hot, one_hot_noise, straight_through, unimix_probs

State = dict[str, Tensor]


def clip_action(action: Tensor, limit: float = 1.0) -> Tensor:
    """v1 ``action_clip``: scale so ``|a| <= limit`` with a stop-gradient on the scale."""
    return action * (limit / torch.clamp(action.abs(), min=limit)).detach()


class PosteriorTrunk(nn.Module):
    """``Linear([step_inputs, embed] -> hidden, no bias) + LayerNorm + SiLU`` (v1 ``obs_out``).

    The weight is one fan-avg initialised matrix stored as two column blocks so that the part
    acting on the image embedding is applied to all ``B*T`` frames in one matmul before the
    time loop (:meth:`project_embed`); the result is identical to the concatenated Linear.
    """

    def __init__(self, step_size: int, embed_size: int, hidden: int) -> None:
        super().__init__()
        weight = torch.empty(hidden, step_size + embed_size)
        init_normal_fan_avg_(weight)
        self.step_weight = nn.Parameter(weight[:, :step_size].contiguous())
        self.embed_weight = nn.Parameter(weight[:, step_size:].contiguous())
        self.norm = LayerNorm(hidden)

    def project_embed(self, embed: Tensor) -> Tensor:
        """The embedding's share of the pre-activation, for any leading shape."""
        return F.linear(embed, self.embed_weight)

    def forward(self, step_inputs: Tensor, embed_projection: Tensor) -> Tensor:
        """``[N, step_size]`` and ``[N, hidden]`` -> ``[N, hidden]``."""
        pre = linear(step_inputs, self.step_weight, add=embed_projection)
        return norm_silu(self.norm, pre)


class LatentBranch(nn.Module):
    """A DreamerV3 v1 RSSM branch with discrete latents (``stoch`` x ``classes``).

    Parameters mirror v1 ``nets.RSSM``: ``img_in`` (Linear+LN+SiLU) -> LayerNorm GRU ->
    ``img_out`` -> ``img_stats`` (prior logits); ``obs_out`` -> ``obs_stats`` (posterior logits);
    a learned initial ``deter = tanh(W)`` with ``stoch = mode(prior(deter))``.
    """

    def __init__(
        self,
        *,
        stoch: int,
        classes: int,
        deter: int,
        hidden: int,
        action_size: int,
        posterior_step_size: int,
        embed_size: int,
        unimix: float,
    ) -> None:
        super().__init__()
        self.stoch, self.classes, self.deter = stoch, classes, deter
        self.latent_size = stoch * classes
        self.action_size = action_size
        self.unimix = unimix
        self.img_in = DenseNormAct(self.latent_size + action_size, hidden)
        self.gru = LayerNormGRUCell(hidden, deter)
        self.img_out = DenseNormAct(deter, hidden)
        self.img_stats = output_linear(hidden, self.latent_size, 1.0)
        self.obs_out = PosteriorTrunk(posterior_step_size, embed_size, hidden)
        self.obs_stats = output_linear(hidden, self.latent_size, 1.0)
        self.initial_deter = nn.Parameter(torch.zeros(deter))

    @property
    def feature_size(self) -> int:
        """Width of ``[h, flatten(z)]``."""
        return self.deter + self.latent_size

    def _distribution(self, layer: nn.Linear, hidden: Tensor) -> tuple[Tensor, Tensor]:
        """Unimixed ``(log-probs, probs)`` ``[..., stoch, classes]`` (v1 ``_stats``)."""
        raw = linear(hidden, layer.weight, layer.bias).reshape(*hidden.shape[:-1], self.stoch, self.classes)
        probs = unimix_probs(raw, self.unimix)
        return torch.log(probs), probs

    def initial(self, batch_size: int) -> State:
        """Learned initial state, ``[batch_size, ...]`` (v1 ``initial='learned'``)."""
        deter = torch.tanh(self.initial_deter).unsqueeze(0)
        logit = self.prior_logits(deter)
        return expand_state({"deter": deter, "stoch": mode_one_hot(logit), "logit": logit}, batch_size)

    def prior_logits(self, deter: Tensor) -> Tensor:
        """Transition prior ``p(z_t | h_t)`` logits for any leading shape (Eq. 3, transition)."""
        return self._distribution(self.img_stats, self.img_out(deter))[0]

    def history(self, prev_stoch: Tensor, prev_deter: Tensor, prev_action: Tensor | None = None) -> Tensor:
        """``h_t = f(h_{t-1}, z_{t-1}[, a_{t-1}])`` (Eq. 3, history); ``prev_action`` (already
        passed through :func:`clip_action`) only if the branch was built with ``action_size > 0``."""
        x = prev_stoch.flatten(-2)
        if self.action_size:
            assert prev_action is not None, "this branch's history takes the previous action"
            x = torch.cat([x, prev_action.to(x.dtype)], -1)
        return self.gru(self.img_in(x), prev_deter)

    def latent_noise(self, batch_size: int, device: torch.device | str) -> Tensor:
        """The uniforms one sample of this branch's latent draws (``[batch_size, stoch, 1]``, see
        :func:`~.distributions.one_hot_noise`): what a compiled step is handed instead of drawing."""
        return one_hot_noise((batch_size, self.stoch, self.classes), device)

    def img_step(self, prev: State, prev_action: Tensor | None = None, noise: Tensor | None = None) -> State:
        """One imagined step: new history, prior logits and a straight-through prior sample
        (``noise``: its :meth:`latent_noise`, drawn here if None)."""
        if prev_action is not None:
            prev_action = clip_action(prev_action)
        deter = self.history(prev["stoch"], prev["deter"], prev_action)
        logit, probs = self._distribution(self.img_stats, self.img_out(deter))
        return {"deter": deter, "stoch": straight_through(probs, noise), "logit": logit}

    def posterior(
        self, step_inputs: Tensor, embed_projection: Tensor, noise: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Posterior ``(logit, straight-through sample, hidden features)``.

        Args:
            step_inputs: the per-step inputs besides the image (e.g. ``[h^c, h^s, c_t]``).
            embed_projection: :meth:`PosteriorTrunk.project_embed` of the image embedding.
            noise: the sample's :meth:`latent_noise` (drawn here if None).
        """
        hidden = self.obs_out(step_inputs, embed_projection)
        logit, probs = self._distribution(self.obs_stats, hidden)
        return logit, straight_through(probs, noise), hidden


def reset_where_first(state: State, initial: State, prev_action: Tensor, is_first: Tensor) -> tuple[State, Tensor]:
    """Replace the previous state by ``initial`` and zero the previous action where ``is_first``.

    ``initial`` tensors may have a leading axis of 1 (broadcast).
    """
    first = is_first.bool()
    out = {}
    for key, value in state.items():
        mask = first.view(-1, *([1] * (value.dim() - 1)))
        out[key] = torch.where(mask, initial[key].to(value.dtype), value)
    action = prev_action * (~first).unsqueeze(-1).to(prev_action.dtype)
    return out, action


def time_major(x: Tensor) -> Tensor:
    """``[B, T, ...]`` -> contiguous ``[T, B, ...]`` so that each step reads one dense block."""
    return x.transpose(0, 1).contiguous()


def time_steps(x: Tensor) -> tuple[Tensor, ...]:
    """``[B, T, ...]`` -> the T steps ``[B, ...]`` of :func:`time_major`, as views.

    ``unbind`` rather than indexing ``x[t]`` inside the loop: the backward of T indexings is T
    zero-filled ``[T, B, ...]`` tensors added up (quadratic in T), the backward of one unbind is
    one ``stack``.
    """
    return time_major(x).unbind(0)


def host_reads_are_free(device: torch.device) -> bool:
    """Whether code may branch on a tensor's value read back on the host: on the CPU that read
    costs nothing; on an accelerator it stalls the queue of launched kernels, and a CUDA-graph
    capture (``agent.cuda_graph``) cannot contain it."""
    return device.type == "cpu"


def observe_steps(action: Tensor, is_first: Tensor) -> tuple[tuple[Tensor, ...], list[Tensor | None]]:
    """The observe loop's per-step inputs of a ``[B, T]`` batch: the clipped actions ``[B, A]``
    and the ``is_first`` flags ``[B]``; on the CPU ``None`` at a step where no sequence starts an
    episode (no reset to apply; one host read of the flags for the whole sequence), elsewhere the
    flags of every step (a reset where no flag is set changes nothing)."""
    if not host_reads_are_free(is_first.device):
        return time_steps(clip_action(action)), list(time_steps(is_first))
    resets = is_first.any(0).tolist()
    firsts = [first if reset else None for first, reset in zip(time_steps(is_first), resets)]
    return time_steps(clip_action(action)), firsts


def expand_state(state: State, batch_size: int) -> State:
    """Broadcast a state with a leading axis of 1 to ``batch_size`` (views, no copies)."""
    return {k: v.expand(batch_size, *v.shape[1:]) for k, v in state.items()}


def stack_states(states: list[State], dim: int = 1) -> State:
    """Stack a list of per-step states along ``dim``."""
    return {key: torch.stack([s[key] for s in states], dim) for key in states[0]}
