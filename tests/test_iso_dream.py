"""Iso-Dream (Pan et al. 2022) as the ``iso_dream`` backend: its paper's claims as structure.

The action-free branch never reads the action; each branch's posterior sees only its half of the
embedding; the inverse-dynamics loss trains the action branch, not the free branch; the three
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


def test_the_action_free_branch_never_reads_the_action():
    wm, batch = tiny_iso_dream(), make_batch()
    assert wm.free_branch.action_size == 0 and wm.action_branch.action_size == 2
    with torch.no_grad():
        post, prior = observe(wm, batch)
        other_post, other_prior = observe(wm, batch, action=-batch["action"])
    for key in FREE_KEYS:  # its posterior and its prior are the same under other actions
        assert torch.equal(post[key], other_post[key]), key
    assert torch.equal(prior["free_logit"], other_prior["free_logit"])
    assert not torch.equal(post["deter"], other_post["deter"])  # the action branch does read them


def test_each_branch_posterior_sees_only_its_half_of_the_embedding():
    wm, batch = tiny_iso_dream(), make_batch()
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


def test_the_inverse_dynamics_term_enters_the_loss_with_its_weight():
    batch = make_batch()
    totals = {}
    for scale in (1.0, 0.0):
        wm = tiny_iso_dream(action_scale=scale)
        torch.manual_seed(2)
        loss, metrics, _ = wm.loss(batch)
        expected = sum(w * metrics[f"wm/{name}"] for name, w in (
            ("kl_dyn", 0.5), ("kl_rep", 0.1), ("kl_dyn_free", 0.5), ("kl_rep_free", 0.1), ("image", 1.0),
            ("reward", 1.0), ("cont", 1.0), ("inverse_dynamics", scale)))
        assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
        totals[scale] = (loss.item(), metrics["wm/inverse_dynamics"].item())
    assert totals[1.0][0] - totals[0.0][0] == pytest.approx(totals[1.0][1], rel=1e-4)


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


def test_an_agent_train_step_updates_every_part_with_finite_metrics():
    agent = Agent(tiny_iso_dream(), AGENT, BOX, "cpu")
    wm = agent.world_model
    parts = {name: snapshot(getattr(wm, name)) for name in
             ("encoder", "action_branch", "free_branch", "action_decoder", "free_decoder", "background",
              "inverse_head", "reward_head", "cont_head")}
    actor = snapshot(agent.actor)
    metrics = agent.train_step(make_batch())
    assert metrics["skipped_update"] == 0.0 and all(math.isfinite(v) for v in metrics.values() if isinstance(v, float))
    assert {"wm/inverse_dynamics", "wm/kl_dyn_free", "wm/action_mask", "actor/loss"} <= metrics.keys()
    assert [name for name, before in parts.items() if same(before, snapshot(getattr(wm, name)))] == []
    assert not same(actor, snapshot(agent.actor))


def test_a_train_step_reads_no_tensor_on_the_host(monkeypatch):
    """The CUDA-graph rule of the interface: the loss, the decoder schedule and the imagination of
    both branches queue without a sync (checked on the CPU as an accelerator would run it)."""
    tensors = train_step_tensors_without_host_sync(Agent(tiny_iso_dream(), AGENT, BOX, "cpu"), make_batch(), monkeypatch)
    assert "wm/inverse_dynamics" in tensors


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_compiled_steps_train_like_the_eager_agent(monkeypatch):
    assert_compiled_steps_train_like_eager(
        lambda mode: Agent(tiny_iso_dream(), AgentConfig(**{**AGENT.model_dump(), "compile": mode}), BOX, "cpu"),
        [make_batch()], ("wm/loss", "wm/image", "wm/kl_dyn_free", "wm/inverse_dynamics", "actor/loss", "critic/loss"),
        monkeypatch)


def test_carla_rollout_policy_is_a_clear_config_error_and_free_sizes_follow_the_action_branch():
    with pytest.raises(pydantic.ValidationError, match="rollout_policy .* is not implemented"):
        iso_dream.IsoDreamConfig(rollout_policy=True)
    wm = tiny_iso_dream(free_deter=8)
    assert (wm.free_branch.deter, wm.free_branch.stoch, wm.free_branch.classes) == (8, 4, 4)
    plugin = registry.get("world_model", "iso_dream")
    assert [v.name for v in registry.variants_of(plugin)] == ["iso_dream"]
    assert set(registry.size_keys_of(plugin)) == {"stoch", "classes", "deter", "hidden", "beta_dyn", "beta_rep"}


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
