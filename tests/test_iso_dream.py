"""Iso-Dream (Pan et al. 2022) as the ``iso_dream`` backend: its paper's claims as structure.

The action-free branch never reads the action; each branch's posterior sees only its half of the
embedding; in the reference's DMC ``autoencoder`` mode the free branch has no posterior (its GRU
reads the previous frame's free embedding, then zeros after ``free_step`` steps) and the model
trains on frames ``1..T-1``; the inverse-dynamics loss trains the action branch, not the free branch; the three
masks sum to one and mask 1 on the action branch gives its image; the static background comes
from the first ``init_frame`` frames only; the policy's gradients never reach the free branch;
imagination rolls the free branch out without actions. Then the agent trains it (eager and with
compiled steps alike) and ``train``/``probe``/``visualize``/``bench`` run it from the command line.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pydantic
import pytest
import torch
from agent_checks import QUICK, assert_compiled_steps_train_like_eager, csdream, set_args, train_step_tensors_without_host_sync
from test_agent import AGENT, B, T, make_batch, same, snapshot
from tiny_models import BOX, OBS, TINY

from csdream_cli import registry
from csdream_cli.agent import Agent, AgentConfig
from csdream_cli.world_models import iso_dream
from csdream_cli.world_models.base import TERMINAL_KEY, imagination_state
from csdream_cli.world_models.iso_dream_parts import compose

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SIZES = {"stoch": 4, "classes": 4, "deter": 16, "hidden": 16, "background_units": 8, "init_frame": 3,
         "action_step": 6, "free_step": 5}
FREE_KEYS = ("free_deter", "free_stoch", "free_logit")
ACTION_KEYS = ("deter", "stoch", "logit")
MODES = ("autoencoder", "rssm")


def tiny_iso_dream(**overrides) -> iso_dream.IsoDreamWorldModel:
    torch.manual_seed(0)
    config = iso_dream.IsoDreamConfig(**{**SIZES, **TINY, **overrides})
    return iso_dream.factory(config, obs_shape=OBS, action_space=BOX)


def observe(wm, batch, embed=None, action=None, seed=1):
    torch.manual_seed(seed)  # the same posterior samples for both calls of a comparison
    embed = wm.encode(batch["image"]) if embed is None else embed
    return wm.observe(embed, batch["action"] if action is None else action, batch["is_first"])


def grads(module: torch.nn.Module) -> list[torch.Tensor | None]:
    return [p.grad for p in module.parameters()]


def reached(module: torch.nn.Module) -> bool:
    return any(g is not None and g.abs().sum() > 0 for g in grads(module))


# --------------------------------------------------------------------------- the two branches


@pytest.mark.parametrize("mode", MODES)
def test_the_action_free_branch_never_reads_the_action(mode):
    wm, batch = tiny_iso_dream(free_branch=mode), make_batch()
    assert wm.free_branch.action_size == 0 and wm.action_branch.action_size == 2
    with torch.no_grad():
        post, prior = observe(wm, batch)
        other_post, other_prior = observe(wm, batch, action=-batch["action"])
    for key in FREE_KEYS:  # its posterior and its prior are the same under other actions
        assert torch.equal(post[key], other_post[key]), key
    assert torch.equal(prior["free_logit"], other_prior["free_logit"])
    assert not torch.equal(post["deter"], other_post["deter"])  # the action branch does read them


def test_each_branch_posterior_sees_only_its_half_of_the_embedding():
    wm, batch = tiny_iso_dream(free_branch="rssm"), make_batch()
    half = wm.encoder.head_size
    with torch.no_grad():
        embed = wm.encode(batch["image"])
        post, _ = observe(wm, batch, embed)
        for lo, hi, unchanged, changed in ((0, half, FREE_KEYS, ACTION_KEYS), (half, 2 * half, ACTION_KEYS, FREE_KEYS),
                                           (2 * half, embed.shape[-1], ACTION_KEYS + FREE_KEYS, ())):
            perturbed = embed.clone()
            perturbed[..., lo:hi] += torch.randn_like(perturbed[..., lo:hi])
            other, _ = observe(wm, batch, perturbed)
            assert all(torch.equal(post[k], other[k]) for k in unchanged), (lo, hi)
            assert all(not torch.equal(post[k], other[k]) for k in changed), (lo, hi)


def test_the_inverse_dynamics_loss_trains_the_action_branch_and_not_the_free_branch():
    wm, batch = tiny_iso_dream(), make_batch()
    batch["is_first"][0, 4] = True  # a new episode: no action produced frame 4 of sequence 0
    error = wm.inverse_dynamics_error(wm.encode(batch["image"]), batch)
    assert error.shape == (B, T - 1) and error[0, 3] == 0 and (error[1] > 0).all()
    error.mean().backward()
    assert reached(wm.encoder.action_head) and reached(wm.inverse_head)
    for part in (wm.encoder.free_head, wm.encoder.back_head, wm.free_branch, wm.action_branch, wm.free_decoder):
        assert not reached(part)


@pytest.mark.parametrize("mode", MODES)
def test_the_inverse_dynamics_term_enters_the_loss_with_its_weight(mode):
    batch = make_batch()
    totals = {}
    free_kl = (("kl_dyn_free", 0.5), ("kl_rep_free", 0.1)) if mode == "rssm" else ()  # autoencoder: constant
    for scale in (1.0, 0.0):
        wm = tiny_iso_dream(action_scale=scale, free_branch=mode)
        torch.manual_seed(2)
        loss, metrics, _ = wm.loss(batch)
        expected = sum(w * metrics[f"wm/{name}"] for name, w in (
            ("kl_dyn", 0.5), ("kl_rep", 0.1), *free_kl, ("image", 1.0),
            ("reward", 1.0), ("cont", 1.0), ("inverse_dynamics", scale)))
        assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
        totals[scale] = (loss.item(), metrics["wm/inverse_dynamics"].item())
    assert totals[1.0][0] - totals[0.0][0] == pytest.approx(totals[1.0][1], rel=1e-4)


# --------------------------------------------------------------------------- autoencoder mode (reference DMC)


def test_the_default_free_branch_is_the_reference_dmc_autoencoder_without_a_posterior():
    assert iso_dream.IsoDreamConfig().autoencoder and iso_dream.IsoDreamConfig(free_branch="autoencoder").autoencoder
    assert not iso_dream.IsoDreamConfig(free_branch="rssm").autoencoder
    wm = tiny_iso_dream()
    names = {name for name, _ in wm.free_branch.named_parameters()}
    assert not any(name.startswith(("obs_stats", "img_in")) for name in names)  # no posterior, no z_{t-1} input
    assert wm.free_branch.obs_out.embed_weight.shape == (16, wm.encoder.head_size)  # the GRU reads e^f
    with torch.no_grad():
        post, prior = observe(wm, make_batch())
    # its latent is a sample of its prior p(z_t | h'_t): the "posterior" and prior logits are one
    assert torch.equal(post["free_logit"], prior["free_logit"])
    torch.testing.assert_close(post["free_logit"], wm.free_branch.prior_logits(post["free_deter"]))


def test_in_autoencoder_mode_the_free_state_does_not_depend_on_the_current_frames_free_embedding():
    wm, batch = tiny_iso_dream(), make_batch()
    half, t = wm.encoder.head_size, 2
    with torch.no_grad():
        embed = wm.encode(batch["image"])
        post, _ = observe(wm, batch, embed)
        perturbed = embed.clone()
        perturbed[:, t, half : 2 * half] += 1.0  # frame t's free embedding only
        other, _ = observe(wm, batch, perturbed)
    for key in ("free_deter", "free_stoch", "free_logit"):
        assert torch.equal(post[key][:, : t + 1], other[key][:, : t + 1]), key  # up to frame t: unchanged
    assert not torch.equal(post["free_deter"][:, t + 1], other["free_deter"][:, t + 1])  # the GRU reads it at t + 1
    assert all(torch.equal(post[k], other[k]) for k in ACTION_KEYS)


def test_after_free_step_steps_the_free_gru_reads_zeros():
    wm, batch = tiny_iso_dream(free_step=5), make_batch()
    half = wm.encoder.head_size
    with torch.no_grad():
        embed = wm.encode(batch["image"])
        post, _ = observe(wm, batch, embed)
        perturbed = embed.clone()
        perturbed[:, 4:, half : 2 * half] = torch.randn_like(perturbed[:, 4:, half : 2 * half])
        other, _ = observe(wm, batch, perturbed)
        blank = wm.free_branch.obs_out.blank(embed)
    # the GRU at step t reads frame t - 1 for t < free_step: frames 4.. are read by steps 5.., which read zeros
    assert all(torch.equal(post[k], other[k]) for k in FREE_KEYS)
    assert torch.equal(post["free_input"][:, 4:], blank.expand(B, T - 4, -1))  # the zero embedding's input
    assert not torch.equal(post["free_input"][:, 3], blank[0].expand(B, -1))  # frame 3, read at step 4 < free_step
    early = embed.clone()
    early[:, 3, half : 2 * half] += 1.0
    assert not torch.equal(observe(wm, batch, early)[0]["free_deter"][:, 4], post["free_deter"][:, 4])


def test_in_autoencoder_mode_the_model_trains_on_frames_one_to_t_minus_one():
    wm = tiny_iso_dream()

    def loss(batch):
        torch.manual_seed(2)
        with torch.no_grad():
            return wm.loss(batch)

    batch = make_batch()
    total, _, post = loss(batch)
    assert post["deter"].shape[:2] == (B, T - 1)
    start = wm.imagination_start(post, batch)
    assert start["deter"].shape[0] == B * (T - 1)
    assert torch.equal(start[TERMINAL_KEY], batch["is_terminal"][:, 1:].reshape(-1))
    for key, change in (("reward", 5.0), ("is_terminal", True)):  # frame 0's targets are never read
        other = {k: v.clone() for k, v in batch.items()}
        other[key][:, 0] = change
        assert torch.equal(loss(other)[0], total), key
    later = {k: v.clone() for k, v in batch.items()}
    later["is_terminal"][:, 1] = True  # frame 1's are (the zero-initialised reward head reads any reward alike)
    assert not torch.equal(loss(later)[0], total)
    # frame 0 is read as the free GRU's first input (and by inverse dynamics and the static image):
    # with the loss's other readers of it fixed, frame 1's free state moves with e^f_0 alone
    embed = wm.encode(batch["image"])
    for scale in (1.0, 2.0):
        start_state = dict(wm.initial(B))
        start_state["free_input"] = wm.free_branch.obs_out.project_embed(embed[:, 0] * scale)
        torch.manual_seed(2)
        first, _ = wm.observe(embed[:, 1:], batch["action"][:, 1:], batch["is_first"][:, 1:], start_state)
        if scale == 1.0:
            torch.testing.assert_close(first["free_deter"], post["free_deter"])  # what the loss filtered
        else:
            assert not torch.equal(first["free_deter"][:, 0], post["free_deter"][:, 0])


# --------------------------------------------------------------------------- the mask decoder


def test_the_masks_sum_to_one_and_mask_one_on_the_action_branch_gives_its_image():
    action, free, static = (torch.rand(5, *OBS) for _ in range(3))
    ones, zeros = torch.ones(5, *OBS[:2], 1), torch.zeros(5, *OBS[:2], 1)
    assert torch.equal(compose(action, ones, free, zeros, static), action)
    assert torch.equal(compose(action, zeros, free, ones, static), free)
    assert torch.equal(compose(action, zeros, free, zeros, static), static)
    m1, m2 = torch.rand(5, *OBS[:2], 1) / 2, torch.rand(5, *OBS[:2], 1) / 2
    white = torch.ones(5, *OBS)  # the three weights m1, m2 and 1 - m1 - m2 of one pixel add up to one
    torch.testing.assert_close(compose(white, m1, white, m2, white), white)
    wm, batch = tiny_iso_dream(), make_batch()
    with torch.no_grad():
        post, _ = observe(wm, batch)
        rows = wm.reconstructions(post)
    assert list(rows) == ["joint", "action", "free", "static", "action_mask", "free_mask", "static_mask"]
    assert all(v.shape == (B, T, *OBS) and v.min() >= 0 and v.max() <= 1 for v in rows.values())
    m1, m2 = rows["action_mask"], rows["free_mask"]  # the joint image is the three masked parts
    composed = rows["action"] + rows["free"] + (1 - m1 - m2) * rows["static"]
    torch.testing.assert_close(rows["joint"], composed.clamp(0, 1))


def test_the_static_background_is_decoded_from_the_first_init_frame_frames_only():
    wm, batch = tiny_iso_dream(init_frame=3), make_batch()

    def static(images):
        with torch.no_grad():
            post, _ = observe(wm, {**batch, "image": images})
            return wm.reconstructions(post)["static"]

    before = static(batch["image"])
    later = batch["image"].clone()
    later[:, 3:] = 255 - later[:, 3:]
    assert torch.equal(static(later), before)
    assert torch.equal(before[:, 0], before[:, -1])  # one image per sequence
    early = batch["image"].clone()
    early[:, 2] = 255 - early[:, 2]
    assert not torch.equal(static(early), before)


# --------------------------------------------------------------------------- policy and imagination


def test_policy_gradients_never_reach_the_free_branch():
    wm, batch = tiny_iso_dream(), make_batch()
    embed = wm.encode(batch["image"])
    post, _ = wm.observe(embed, batch["action"], batch["is_first"])  # with its graph
    state = imagination_state(wm.imagination_start(post, batch))
    features = [wm.policy_features(state)]
    for _ in range(3):
        action = torch.tanh(features[-1][:, :2])  # an action read from the policy features
        state = wm.imagine_step(state, action)
        features.append(wm.policy_features(state))
    torch.stack(features).square().sum().backward()
    assert reached(wm.action_branch) and reached(wm.encoder.action_head)
    for part in (wm.free_branch, wm.encoder.free_head, wm.free_decoder, wm.background):
        assert not reached(part)
    assert wm.policy_feature_size == wm.action_branch.feature_size


def test_imagination_rolls_out_the_free_branch_without_actions():
    wm, batch = tiny_iso_dream(), make_batch()
    with torch.no_grad():
        post, _ = observe(wm, batch)
        start = wm.imagination_start(post, batch)
    assert set(start) == {"deter", "stoch", "free_deter", "free_stoch", TERMINAL_KEY}
    rollouts = []
    for sign in (1.0, -1.0):
        torch.manual_seed(4)
        state = imagination_state(start)
        states = []
        with torch.no_grad():
            for _ in range(3):
                noise = wm.imagination_noise(B * T, "cpu")
                state = wm.imagine_step(state, sign * torch.ones(B * T, 2), noise)
                states.append(state)
        rollouts.append(states)
    for a, b in zip(*rollouts):
        assert all(torch.equal(a[k], b[k]) for k in FREE_KEYS) and not torch.equal(a["deter"], b["deter"])
    assert not torch.equal(rollouts[0][0]["free_deter"], rollouts[0][1]["free_deter"])  # it moves on its own
    assert torch.equal(wm.task_irrelevant_features(rollouts[0][0]),
                       torch.cat([rollouts[0][0]["free_deter"], rollouts[0][0]["free_stoch"].flatten(-2)], -1))


# --------------------------------------------------------------------------- the agent


@pytest.mark.parametrize("mode", MODES)
def test_an_agent_train_step_updates_every_part_with_finite_metrics(mode):
    agent = Agent(tiny_iso_dream(free_branch=mode), AGENT, BOX, "cpu")
    wm = agent.world_model
    parts = {name: snapshot(getattr(wm, name)) for name in
             ("encoder", "action_branch", "free_branch", "action_decoder", "free_decoder", "background",
              "inverse_head", "reward_head", "cont_head")}
    actor = snapshot(agent.actor)
    metrics = agent.train_step(make_batch())
    assert metrics["skipped_update"] == 0.0 and all(math.isfinite(v) for v in metrics.values() if isinstance(v, float))
    assert {"wm/inverse_dynamics", "wm/free_prior_entropy", "wm/action_mask", "actor/loss"} <= metrics.keys()
    assert ("wm/kl_dyn_free" in metrics) == (mode == "rssm")
    assert [name for name, before in parts.items() if same(before, snapshot(getattr(wm, name)))] == []
    assert not same(actor, snapshot(agent.actor))


@pytest.mark.parametrize("mode", MODES)
def test_a_train_step_reads_no_tensor_on_the_host(mode, monkeypatch):
    """The CUDA-graph rule of the interface: the loss, the decoder schedule and the imagination of
    both branches queue without a sync (checked on the CPU as an accelerator would run it)."""
    agent = Agent(tiny_iso_dream(free_branch=mode), AGENT, BOX, "cpu")
    tensors = train_step_tensors_without_host_sync(agent, make_batch(), monkeypatch)
    assert "wm/inverse_dynamics" in tensors


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("mode", MODES)
def test_compiled_steps_train_like_the_eager_agent(mode, monkeypatch):
    keys = ("wm/loss", "wm/image", "wm/kl_dyn", "wm/free_prior_entropy", "wm/inverse_dynamics", "actor/loss",
            "critic/loss")
    assert_compiled_steps_train_like_eager(
        lambda compile: Agent(tiny_iso_dream(free_branch=mode), AgentConfig(**{**AGENT.model_dump(), "compile": compile}),
                              BOX, "cpu"),
        [make_batch()], keys + (("wm/kl_dyn_free",) if mode == "rssm" else ()), monkeypatch)


def test_free_sizes_follow_the_action_branch_and_the_plugin_has_one_variant():
    wm = tiny_iso_dream(free_deter=8)
    assert (wm.free_branch.deter, wm.free_branch.stoch, wm.free_branch.classes) == (8, 4, 4)
    plugin = registry.get("world_model", "iso_dream")
    assert [v.name for v in registry.variants_of(plugin)] == ["iso_dream"]
    assert set(registry.size_keys_of(plugin)) == {"stoch", "classes", "deter", "hidden", "beta_dyn", "beta_rep"}


# --------------------------------------------------------------------------- CARLA's rollout policy


def carla(**overrides) -> iso_dream.IsoDreamWorldModel:
    return tiny_iso_dream(rollout_policy=True, window=3, **overrides)


def rollout(wm, start, actions, seed=4):
    """Imagination states from ``start`` under ``actions`` (one per step), the same noise per seed."""
    torch.manual_seed(seed)
    states = [imagination_state(start)]
    with torch.no_grad():
        for action in actions:
            states.append(wm.imagine_step(states[-1], action, wm.imagination_noise(action.shape[0], "cpu")))
    return states


def test_rollout_policy_is_the_reference_carla_setting():
    config = iso_dream.IsoDreamConfig(rollout_policy=True)
    assert (config.window, config.attention_factor) == (5, 2)
    assert not config.autoencoder and config.heads_read_free  # CARLA: autoencoder False, use_free True
    with pytest.raises(pydantic.ValidationError, match="rollout_policy .* needs free_branch: rssm"):
        iso_dream.IsoDreamConfig(rollout_policy=True, free_branch="autoencoder")
    wm = carla()
    action_size, free_size = wm.action_branch.feature_size, wm.free_branch.feature_size
    # the actor and critic read the attention's output (the action branch's width); the heads both branches
    assert (wm.behaviour_feature_size, wm.policy_feature_size) == (action_size, action_size + free_size)
    assert wm.attention.query.out_features == 2 * action_size
    assert [id(p) for p in wm.critic_parameters()] == [id(p) for p in wm.attention.parameters()]
    agent = Agent(wm, AGENT, BOX, "cpu")
    assert agent.actor.trunk[0].linear.in_features == action_size
    critic_ids = {id(p) for group in agent.critic_optimizer.param_groups for p in group["params"]}
    wm_ids = {id(p) for group in agent.wm_optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in wm.attention.parameters()} <= critic_ids - wm_ids


def test_the_policy_attends_only_over_imagined_action_free_futures_never_the_action_branchs_future():
    wm, batch = carla(), make_batch()
    with torch.no_grad():
        post, _ = observe(wm, batch)
        torch.manual_seed(3)
        start = wm.imagination_start(post, batch)
        other_post = {**post, "deter": post["deter"] + 1.0}  # another action branch, the same free branch
        torch.manual_seed(3)
        other_start = wm.imagination_start(other_post, batch)
    window = start[iso_dream.WINDOW_KEY]
    assert window.shape == (B * T, 3, wm.free_branch.feature_size)
    assert torch.equal(window, other_start[iso_dream.WINDOW_KEY])  # the futures never read the action branch
    free_now = wm.free_features({k: v.flatten(0, 1) for k, v in post.items() if k.startswith("free_")})
    assert torch.equal(window[:, 0], free_now)  # the current free state first, then its imagined futures
    steps = [torch.ones(B * T, 2)] * 3
    for a, b in zip(rollout(wm, start, steps), rollout(wm, start, [-x for x in steps])):
        assert torch.equal(a[iso_dream.WINDOW_KEY], b[iso_dream.WINDOW_KEY])  # nor the actions
    assert not torch.equal(rollout(wm, start, steps)[2]["deter"], rollout(wm, start, [-x for x in steps])[2]["deter"])
    state = imagination_state(start)
    with torch.no_grad():
        features = wm.policy_features(state)
        attended = wm.behaviour_features(state, features)
        torch.testing.assert_close(attended, wm.attention(wm.action_features(state), window))  # k, v: the window
        shuffled = wm.behaviour_features({**state, iso_dream.WINDOW_KEY: window.flip(0)}, features)
    assert not torch.equal(attended, shuffled)


def test_the_window_shifts_by_one_per_imagination_step():
    wm, batch = carla(), make_batch()
    with torch.no_grad():
        post, _ = observe(wm, batch)
        start = wm.imagination_start(post, batch)
    states = rollout(wm, start, [torch.zeros(B * T, 2)] * 3)
    torch.manual_seed(4)
    for before, after in zip(states[:-1], states[1:]):
        _, free_noise = wm.imagination_noise(B * T, "cpu")
        assert torch.equal(after[iso_dream.WINDOW_KEY][:, :-1], before[iso_dream.WINDOW_KEY][:, 1:])
        with torch.no_grad():  # the newest future: the free state ahead rolled one step on, without actions
            ahead = wm.free_branch.img_step({"deter": before["ahead_deter"], "stoch": before["ahead_stoch"]}, None,
                                            free_noise)
        torch.testing.assert_close(after[iso_dream.WINDOW_KEY][:, -1],
                                   wm.free_features({"free_deter": ahead["deter"], "free_stoch": ahead["stoch"]}))


def test_acting_rolls_the_free_branch_window_steps_ahead_of_the_posterior():
    agent = Agent(carla(), AGENT, BOX, "cpu")
    wm = agent.world_model
    obs, first = torch.randint(0, 256, (3, *OBS), dtype=torch.uint8), torch.ones(3, dtype=torch.bool)
    windows = []
    original = wm.free_window
    wm.free_window = lambda *args, **kw: windows.append(original(*args, **kw)) or windows[-1]
    action, state = agent.act(obs, agent.initial_policy_state(3), first, explore=False)
    (window, _), = windows
    assert action.shape == (3, 2) and window.shape == (3, 3, wm.free_branch.feature_size)
    assert torch.equal(window[:, 0], wm.free_features(state))  # from the posterior just filtered


def test_the_actors_gradient_never_reaches_the_attention_and_the_critic_loss_trains_it(monkeypatch):
    from csdream_cli.agent import agent as agent_module

    agent = Agent(carla(), AGENT, BOX, "cpu")
    agent.train_step(make_batch())  # the zero-initialised critic output gets weights: a gradient to pass on
    attention = list(agent.world_model.attention.parameters())
    reached_by: dict[str, bool] = {}
    real = agent_module.optimize

    def recording(name, loss, *args, **kwargs):
        grads = torch.autograd.grad(loss, attention, allow_unused=True, retain_graph=True)
        reached_by[name] = any(g is not None and g.abs().sum() > 0 for g in grads)
        return real(name, loss, *args, **kwargs)

    monkeypatch.setattr(agent_module, "optimize", recording)
    before = snapshot(agent.world_model.attention)
    metrics = agent.train_step(make_batch(seed=1))
    assert reached_by == {"wm": False, "actor": False, "critic": True}
    assert not same(before, snapshot(agent.world_model.attention)) and metrics["skipped_update"] == 0.0


def test_a_rollout_policy_agent_trains_finite_without_host_sync(monkeypatch):
    agent = Agent(carla(), AGENT, BOX, "cpu")
    parts = {name: snapshot(getattr(agent.world_model, name)) for name in ("free_branch", "reward_head", "attention")}
    tensors = train_step_tensors_without_host_sync(agent, make_batch(), monkeypatch)
    assert all(torch.isfinite(v).all() for v in tensors.values())
    metrics = agent.train_step(make_batch(seed=1))
    assert metrics["skipped_update"] == 0.0 and all(math.isfinite(v) for v in metrics.values() if isinstance(v, float))
    assert [name for name, before in parts.items() if same(before, snapshot(getattr(agent.world_model, name)))] == []


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_compiled_steps_train_a_rollout_policy_agent_like_the_eager_one(monkeypatch):
    assert_compiled_steps_train_like_eager(
        lambda compile: Agent(carla(), AgentConfig(**{**AGENT.model_dump(), "compile": compile}), BOX, "cpu"),
        [make_batch(), make_batch(seed=1)], ("wm/loss", "wm/reward", "actor/loss", "critic/loss", "critic/grad_norm"),
        monkeypatch)


def test_with_rollout_policy_off_the_actor_and_critic_read_the_policy_features_as_before():
    wm, batch = tiny_iso_dream(), make_batch()
    with torch.no_grad():
        post, _ = observe(wm, batch)
        state = imagination_state(wm.imagination_start(post, batch))
    features = wm.policy_features(state)
    assert wm.behaviour_features(state, features) is features and tuple(wm.critic_parameters()) == ()
    assert wm.attention is None and wm.behaviour_feature_size == wm.policy_feature_size == wm.action_branch.feature_size
    assert set(state) == {"deter", "stoch", "free_deter", "free_stoch"}
    agent = Agent(wm, AGENT, BOX, "cpu")
    assert [id(p) for g in agent.critic_optimizer.param_groups for p in g["params"]] == [
        id(p) for p in agent.critic.parameters()]


# --------------------------------------------------------------------------- the command line

FIXTURE = str(Path(__file__).parent / "fixtures" / "tiny_reach2d.yaml")
ISO_SETS = ["world_model.name=iso_dream", "world_model.variant=iso_dream", "world_model.init_frame=4",
         "world_model.background_units=8", "world_model.action_step=6", "world_model.free_step=5"]


@pytest.fixture(scope="module")
def iso_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "iso"
    sets = set_args(*QUICK, *ISO_SETS)
    csdream("train", "--preset", FIXTURE, "--run-dir", str(run), "--steps", "100", "--no-progress", *sets)
    return run


def test_train_probe_visualize_and_bench_run_iso_dream(iso_run):
    import yaml

    config = yaml.safe_load((iso_run / "config.yaml").read_text())["world_model"]
    assert config["name"] == "iso_dream" and (config["stoch"], config["deter"]) == (4, 16)  # the preset's sizes
    rows = [json.loads(line) for line in (iso_run / "metrics.jsonl").read_text().splitlines()]
    assert any("wm/inverse_dynamics" in r for r in rows)
    assert json.loads((iso_run / "run.json").read_text())["status"] == "finished"
    csdream("probe", str(iso_run), "--k", "2", "--last", "2", "--episodes-from", "replay")
    (probe,) = (iso_run / "probe").glob("r2_*.json")
    result = json.loads(probe.read_text())["results"][0]
    assert math.isfinite(result["s_r2"]) and math.isfinite(result["c_r2"])  # c: the action-free branch
    csdream("visualize", str(iso_run), "--length", "12", "--timesteps", "0,5,10")
    (meta,) = (iso_run / "visualize").glob("*.json")
    from csdream_cli.analysis.visualize import ROW_NAMES

    assert json.loads(meta.read_text())["rows"][1:] == [ROW_NAMES["joint"], "action", "free", "static", "action_mask",
                                                        "free_mask", "static_mask", ROW_NAMES["imagined"]]
    bench = csdream("bench", "--preset", FIXTURE, "--world-model", "iso_dream", "--iters", "1", "--warmup", "0",
                    "--env-steps", "0", "--replay-steps", "0", "--compile", "off", "--json")
    measured = json.loads(bench.stdout.strip().splitlines()[-1])
    assert measured["world_model"] == "iso_dream" and measured["updates_per_s"] > 0
