"""TIA (Fu et al. 2021) as the ``tia`` world model: its claims as tests, at tiny sizes.

Task and distractor RSSMs with their own encoders (the distractor reads the action, as TIA's
code), cooperative reconstruction through a learned mask, a distractor-only reconstruction, and
reward dissociation: a distractor reward head trained to its optimum by its own Adam, whose NLL
the distractor model then ascends. Reward, continuation and policy live in the task stream only.
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from agent_checks import QUICK, assert_compiled_steps_train_like_eager, csdream, set_args, train_step_tensors_without_host_sync
from test_agent import AGENT, B, T, make_batch, same, snapshot
from tiny_models import BOX, OBS, TINY

from csdream_cli import registry
from csdream_cli.agent import Agent, AgentConfig
from csdream_cli.agent.optimizers import frozen_parameters
from csdream_cli.world_models import tia
from csdream_cli.world_models.base import TERMINAL_KEY, imagination_state
from csdream_cli.world_models.tia_parts import composite

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SIZES = {"stoch": 4, "classes": 4, "deter": 16, "hidden": 16}
TASK_KEYS = {"deter", "stoch", "logit"}
DISTRACTOR_KEYS = {"d_deter", "d_stoch", "d_logit"}


def tiny_tia(**overrides) -> tia.TIAWorldModel:
    torch.manual_seed(0)
    return tia.factory(tia.TIAConfig(**{**SIZES, **TINY, **overrides}), obs_shape=OBS, action_space=BOX)


def tia_agent(cfg: AgentConfig = AGENT, **overrides) -> Agent:
    return Agent(tiny_tia(**overrides), cfg, BOX, "cpu")


def distractor_modules(wm: tia.TIAWorldModel) -> list[torch.nn.Module]:
    return [wm.distractor_encoder, wm.distractor_branch]


def grads_of(modules: list[torch.nn.Module]) -> list[torch.Tensor | None]:
    return [p.grad for m in modules for p in m.parameters()]


def untouched(modules: list[torch.nn.Module]) -> bool:
    """No gradient reached the modules: none, or exact zeros (the encoders' embeddings are one
    concatenated tensor, so a branch reading its own columns hands the other encoder zeros)."""
    return all(g is None or not g.any() for g in grads_of(modules))


# --------------------------------------------------------------------------- the plugin


def test_tia_is_a_world_model_plugin_with_its_variant_and_the_task_streams_size_keys():
    plugin = registry.get("world_model", "tia")
    assert plugin is tia.PLUGIN and [(v.name, v.display) for v in registry.variants_of(plugin)] == [("tia", "TIA")]
    assert registry.world_model_variants()["tia"][0] == "tia"
    assert set(registry.size_keys_of(plugin)) == {"stoch", "classes", "deter", "hidden", "beta_dyn", "beta_rep"}
    cfg = tia.TIAConfig()  # TIA's own weights (Dreamer/train_configs/tia.yaml)
    assert (cfg.num_reward_opt_iters, cfg.disen_neg_rew_scale, cfg.disen_rec_scale, cfg.disen_kl_scale) == (20, 2e4, 1.5, 1.0)
    assert (cfg.deter, cfg.stoch, cfg.classes, cfg.hidden) == (512, 32, 32, 512)  # DreamerV3 size S


def test_the_distractor_stream_has_the_task_streams_sizes_unless_given_its_own():
    wm = tiny_tia()
    assert (wm.distractor_branch.deter, wm.distractor_branch.stoch, wm.distractor_branch.classes) == (16, 4, 4)
    wm = tiny_tia(disen_deter=8, disen_stoch=3, disen_classes=5, disen_cnn_depth=2)
    assert (wm.distractor_branch.deter, wm.distractor_branch.stoch, wm.distractor_branch.classes) == (8, 3, 5)
    assert 2 * wm.distractor_encoder.out_features == wm.task_encoder.out_features  # depth 2, not 4


# --------------------------------------------------------------------------- two streams


def _step(wm: tia.TIAWorldModel, embed: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
    torch.manual_seed(1)
    with torch.no_grad():
        state = wm.initial(2)
        return wm.obs_step(state, action, embed, torch.zeros(2, dtype=torch.bool))


def test_each_stream_infers_its_posterior_from_its_own_encoder_only():
    wm = tiny_tia()
    image = make_batch()["image"][:, 0]
    embed = wm.encode(image)
    split = wm.task_encoder.out_features
    assert embed.shape[-1] == split + wm.distractor_encoder.out_features
    assert torch.equal(embed[:, :split], wm.task_encoder(image))
    action = torch.zeros(2, 2)
    base = _step(wm, embed, action)
    # moving the task encoder's columns moves the task posterior only, and the distractor's the distractor's
    for columns, unchanged, changed in ((slice(0, split), DISTRACTOR_KEYS, "logit"),
                                        (slice(split, None), TASK_KEYS, "d_logit")):
        other = embed.clone()
        other[:, columns] += 1.0
        moved = _step(wm, other, action)
        assert all(torch.equal(base[k], moved[k]) for k in unchanged)
        assert not torch.equal(base[changed], moved[changed])


def test_the_distractor_branch_reads_the_action_as_in_tias_code():
    wm = tiny_tia()
    assert wm.distractor_branch.action_size == wm.task_branch.action_size == 2
    embed = wm.encode(make_batch()["image"][:, 0])
    still, moving = _step(wm, embed, torch.zeros(2, 2)), _step(wm, embed, torch.ones(2, 2))
    assert not torch.equal(still["d_deter"], moving["d_deter"]) and not torch.equal(still["deter"], moving["deter"])


def test_the_task_reward_head_never_sees_the_distractor_features():
    wm = tiny_tia()
    batch = make_batch()
    post, _ = wm.observe(wm.encode(batch["image"]), batch["action"], batch["is_first"])
    noisy = {**post, **{k: torch.rand_like(post[k]) for k in DISTRACTOR_KEYS}}
    assert torch.equal(wm.policy_features(post), wm.policy_features(noisy))
    assert wm.policy_feature_size == wm.task_branch.feature_size
    nll = -wm.reward(wm.policy_features(post)).log_prob(batch["reward"]).mean()
    nll = nll - wm.cont(wm.policy_features(post)).log_prob(1 - batch["is_terminal"].float()).mean()
    nll.backward()
    assert untouched(distractor_modules(wm))
    assert all(g is not None for g in grads_of([wm.task_encoder, wm.task_branch.obs_out]))


# --------------------------------------------------------------------------- cooperative reconstruction


def test_the_mask_mixes_the_two_images_mask_1_gives_the_task_image():
    task, distractor = torch.rand(3, 4, 4, 3), torch.rand(3, 4, 4, 3)
    assert torch.equal(composite(task, distractor, torch.ones(3, 4, 4, 1)), task)
    assert torch.equal(composite(task, distractor, torch.zeros(3, 4, 4, 1)), distractor)
    wm = tiny_tia()
    with torch.no_grad():
        _, _, post = wm.loss(make_batch())
        wm.mask_decoder.mixer.weight.zero_()
        for bias, expected in ((100.0, "task"), (-100.0, "distractor")):
            wm.mask_decoder.mixer.bias.fill_(bias)
            rows = wm.reconstructions(post)
            assert torch.equal(rows["joint"], rows[expected]) and not torch.equal(rows["task"], rows["distractor"])
            assert torch.equal(rows["mask"], torch.full_like(rows["mask"], float(bias > 0)))


def test_the_image_loss_is_on_the_mixture_and_the_distractor_only_term_on_its_own_decoder():
    wm = tiny_tia(cnn_chunk_frames=5)  # 16 frames in 4 chunks
    batch = make_batch()
    loss, metrics, post = wm.loss(batch)
    with torch.no_grad():
        rows = wm.reconstructions(post)
    target = batch["image"].float() / 255.0
    for row, metric in (("joint", "wm/image"), ("distractor_only", "wm/disen_only_image")):
        sse = (rows[row] - target).square().sum((-3, -2, -1)).mean()
        assert metrics[metric].item() == pytest.approx(sse.item(), rel=1e-5)
    assert metrics["wm/mask_mean"].item() == pytest.approx(rows["mask"].mean().item(), rel=1e-5)
    assert list(rows) == ["joint", "task", "distractor", "mask", "distractor_only"]
    cfg = wm.config
    expected = (cfg.beta_dyn * (metrics["wm/kl_dyn"] + metrics["wm/disen_kl_dyn"])
                + cfg.beta_rep * (metrics["wm/kl_rep"] + metrics["wm/disen_kl_rep"])
                + metrics["wm/image"] + metrics["wm/reward"] + metrics["wm/cont"]
                + 1.5 * metrics["wm/disen_only_image"] - 2e4 * metrics["wm/disen_reward"])
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)


# --------------------------------------------------------------------------- reward dissociation


def test_the_distractor_reward_head_is_trained_only_by_its_own_optimiser():
    agent = tia_agent()
    wm = agent.world_model
    head = list(wm.distractor_reward_head.parameters())
    main = agent.wm_optimizer.param_groups[0]["params"]
    assert not {id(p) for p in head} & {id(p) for p in main}
    (group,) = agent.auxiliary
    assert group.update.when == "before" and group.optimizer.param_groups[0]["lr"] == 6e-4
    accumulated = []
    for p in head:
        p.register_post_accumulate_grad_hook(lambda p: accumulated.append(p))
    head_before, model_before = snapshot(wm.distractor_reward_head), [p.detach().clone() for p in main]
    metrics = agent.train_step(make_batch())
    assert len(accumulated) == 20 * len(head)  # the inner loop's steps only; the main loss passed through it frozen
    assert all(int(group.optimizer.state[p]["step"]) == 20 for p in head)
    assert not any(p in agent.wm_optimizer.state for p in head)
    assert not same(head_before, snapshot(wm.distractor_reward_head)) and not same(model_before, [p.detach() for p in main])
    assert {"wm/disen_reward", "wm_disen_reward/loss", "wm_disen_reward/grad_norm"} <= metrics.keys()


def test_the_inner_loop_lowers_the_heads_nll_on_detached_distractor_features_inferred_once(monkeypatch):
    agent = tia_agent()
    wm, (group,) = agent.world_model, agent.auxiliary
    batch = make_batch()
    calls = []
    infer = wm.distractor_features
    monkeypatch.setattr(wm, "distractor_features", lambda b: calls.append(1) or infer(b))
    features = infer(batch)
    assert not features.requires_grad and features.shape == (B, T, wm.distractor_branch.feature_size)
    before = -wm.distractor_reward(features).log_prob(batch["reward"]).mean().item()
    metrics = group.run(batch, None, contextlib.nullcontext)
    after = -wm.distractor_reward(features).log_prob(batch["reward"]).mean().item()
    assert after < metrics["wm_disen_reward/loss"].item() < before and len(calls) == 1
    assert all(p.grad is None for p in wm.parameters())


def _distractor_gradients(weight: float) -> tuple[tia.TIAWorldModel, torch.Tensor, torch.Tensor]:
    """The main loss's gradient on the distractor model, and the head's NLL's, with the head
    (trained for two inner loops, off its zero-initialised output layer) frozen; same samples."""
    agent = tia_agent(disen_neg_rew_scale=weight)
    wm, batch = agent.world_model, make_batch()
    for _ in range(2):
        agent.auxiliary[0].run(batch, None, contextlib.nullcontext)
    params = [p for m in distractor_modules(wm) for p in m.parameters()]
    with frozen_parameters(wm.distractor_reward_head.parameters()):
        torch.manual_seed(3)
        loss, _, _ = wm.loss(batch)
        main = torch.autograd.grad(loss, params, allow_unused=True)
        torch.manual_seed(3)
        post, _ = wm.observe(wm.encode(batch["image"]), batch["action"], batch["is_first"])
        nll = torch.autograd.grad(-wm.distractor_reward(wm.task_irrelevant_features(post)).log_prob(batch["reward"]).mean(),
                                  params, allow_unused=True)
    flat = [torch.cat([(g if g is not None else torch.zeros_like(p)).flatten() for g, p in zip(grads, params)])
            for grads in (main, nll)]
    return wm, flat[0], flat[1]


def test_tias_distractor_model_ascends_its_reward_loss():
    """The main loss is ``... - disen_neg_rew_scale NLL``: its gradient on the distractor model is
    the rest's minus the weight times the NLL's, so a main update (a step against it) climbs the
    frozen head's NLL; at TIA's weight (2e4) that term is the whole direction."""
    _, main, nll = _distractor_gradients(2e4)
    _, rest, same_nll = _distractor_gradients(0.0)
    assert torch.equal(nll, same_nll) and nll.norm() > 0
    torch.testing.assert_close(main, rest - 2e4 * nll, rtol=1e-4, atol=1e-3)
    cosine = lambda a, b: (a @ b / (a.norm() * b.norm())).item()  # noqa: E731
    assert cosine(-main, nll) > 0.99 and cosine(-rest, nll) < 0.9  # the descent of the main loss ascends the NLL


def test_reward_opt_after_trains_the_head_on_the_main_losss_posterior():
    agent = tia_agent(reward_opt_when="after", num_reward_opt_iters=3)
    wm = agent.world_model
    wm.distractor_features = None  # never needed: the context is the main loss's posterior
    head = snapshot(wm.distractor_reward_head)
    metrics = agent.train_step(make_batch())
    assert agent.auxiliary[0].update.when == "after" and agent.counters["wm_disen_reward_updates"] == 1
    assert not same(head, snapshot(wm.distractor_reward_head)) and math.isfinite(metrics["wm_disen_reward/loss"])


# --------------------------------------------------------------------------- policy on the task stream


def test_policy_gradients_never_reach_the_distractor_branch():
    wm = tiny_tia()
    batch = make_batch()
    with torch.no_grad():
        _, _, post = wm.loss(batch)
    start = wm.imagination_start(post, batch)
    assert set(start) == {"deter", "stoch", TERMINAL_KEY} and start["deter"].shape[0] == B * T
    state = imagination_state(start)
    policy = torch.nn.Linear(wm.policy_feature_size, 2)
    returns = []
    for _ in range(3):
        state = wm.imagine_step(state, torch.tanh(policy(wm.policy_features(state))))
        returns.append(wm.reward(wm.policy_features(state)).mean())
    torch.stack(returns).sum().backward()
    assert set(state) == TASK_KEYS
    assert policy.weight.grad is not None and all(g is not None for g in grads_of([wm.task_branch.gru]))
    assert untouched(distractor_modules(wm) + [wm.distractor_reward_head])
    assert wm.imagined_images(state).shape == (B * T, *OBS)


# --------------------------------------------------------------------------- the agent


@pytest.mark.parametrize("when", ["before", "after"])
def test_an_agent_train_step_is_finite_and_trains_every_part(when):
    agent = tia_agent(reward_opt_when=when)
    wm = agent.world_model
    parts = ["task_encoder", "distractor_encoder", "task_branch", "distractor_branch", "mask_decoder",
             "distractor_only_decoder", "reward_head", "cont_head", "distractor_reward_head"]
    before = {name: snapshot(getattr(wm, name)) for name in parts}
    metrics = agent.train_step(make_batch())
    assert metrics["skipped_update"] == 0.0 and all(math.isfinite(v) for v in metrics.values())
    assert {"wm/disen_kl_dyn", "wm/disen_only_image", "wm/disen_reward", "actor/loss", "critic/loss"} <= metrics.keys()
    assert [name for name in parts if same(before[name], snapshot(getattr(wm, name)))] == []
    assert not same(before["mask_decoder"][-2:], snapshot(wm.mask_decoder.mixer))  # the 1x1 mixer learns too


def test_a_train_step_with_the_inner_loop_first_makes_no_host_sync(monkeypatch):
    tensors = train_step_tensors_without_host_sync(tia_agent(num_reward_opt_iters=2), make_batch(), monkeypatch)
    assert "wm_disen_reward/loss" in tensors


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_compiled_steps_train_like_the_eager_agent_on_the_same_random_stream(monkeypatch):
    assert_compiled_steps_train_like_eager(
        lambda mode: tia_agent(AgentConfig(**{**AGENT.model_dump(), "compile": mode}), num_reward_opt_iters=2),
        [make_batch()], ("wm/loss", "wm/image", "wm/disen_reward", "wm_disen_reward/loss", "actor/loss", "critic/loss"),
        monkeypatch)


def test_visualize_reads_tias_rows_from_the_interface():
    from csdream_cli.analysis.visualize import reconstruction_rows

    wm = tiny_tia()
    batch = make_batch()
    rows = reconstruction_rows(wm, batch["image"][0].numpy(), batch["action"][0].numpy(), context=3)
    assert list(rows) == ["truth", "joint", "task", "distractor", "mask", "distractor_only", "imagined"]
    assert all(v.shape == (T, *OBS) and v.dtype == np.uint8 for v in rows.values())
    # the imagined row starts from the posterior: its first steps are the task stream's image
    assert np.abs(rows["imagined"][:3].astype(int) - rows["task"][:3]).max() <= 1


# --------------------------------------------------------------------------- end to end (subprocesses)

TINY_PRESET = str(Path(__file__).parent / "fixtures" / "tiny_reach2d.yaml")
TIA_SETS = ["world_model.name=tia", "world_model.variant=tia", "world_model.stoch=4", "world_model.classes=4",
            "world_model.deter=16", "world_model.hidden=16"]


@pytest.fixture(scope="module")
def tia_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("tia") / "run"
    sets = set_args(*QUICK, *TIA_SETS)
    csdream("train", "--preset", TINY_PRESET, "--run-dir", str(run), "--steps", "60", "--no-progress", *sets)
    return run


def test_tia_trains_probes_visualizes_and_benches_end_to_end(tia_run):
    import yaml

    config = yaml.safe_load((tia_run / "config.yaml").read_text())["world_model"]
    assert config["name"] == "tia" and config["deter"] == 16 and "s_deter" not in config
    rows = [json.loads(line) for line in (tia_run / "metrics.jsonl").read_text().splitlines()]
    trained = [r for r in rows if "wm_disen_reward/loss" in r]
    assert trained and all(math.isfinite(r["wm/disen_reward"]) for r in trained)
    assert json.loads((tia_run / "run.json").read_text())["status"] == "finished"

    csdream("probe", str(tia_run), "--data", str(tia_run), "--last", "2", "--k", "3")
    probe = json.loads((tia_run / "probe" / "r2_60.json").read_text())["results"][0]
    assert math.isfinite(probe["s_r2"]) and math.isfinite(probe["c_r2"])  # c: the distractor stream

    csdream("visualize", str(tia_run), "--length", "20", "--timesteps", "0,5,10")
    meta = json.loads((tia_run / "visualize" / "60.json").read_text())
    assert meta["rows"][0] == "ground truth" and len(meta["rows"]) == 7
    assert {"task", "distractor", "mask", "distractor_only"} <= set(meta["rows"])

    bench = csdream("bench", "--preset", TINY_PRESET, "--world-model", "tia", "--iters", "1", "--warmup", "0",
                     "--env-steps", "0", "--replay-steps", "0", "--compile", "off", "--json")
    result = json.loads(bench.stdout.strip().splitlines()[-1])
    assert result["world_model"] == "tia" and result["variant"] == "tia" and result["train_step"]["median_s"] > 0
    assert result["parameters"]["world_model.distractor_reward_head"] > 0


# --------------------------------------------------------------------------- gradient clipping per model

def test_tias_three_models_are_clip_groups_covering_every_main_parameter():
    wm = tiny_tia()
    groups = dict(wm.gradient_clip_groups())
    assert list(groups) == ["task", "distractor", "decoders"]
    named = {id(p) for params in groups.values() for p in params}
    head = {id(p) for p in wm.distractor_reward_head.parameters()}
    assert named == {id(p) for p in wm.parameters()} - head  # the head has its own Adam
    assert {id(p) for p in wm.reward_head.parameters()} <= {id(p) for p in groups["task"]}
    assert tiny_tia(grad_clip_per_model=False).gradient_clip_groups() == ()


def _clipped_task_gradients(monkeypatch, **overrides) -> list[torch.Tensor]:
    """The task model's gradients as the world-model Adam step receives them (after clipping)."""
    from csdream_cli.agent import optimizers

    agent = tia_agent(grad_clip=1.0, num_reward_opt_iters=1, **overrides)
    task = [p for p in agent.world_model.parameters() if any(p is q for q in agent.world_model.task_branch.parameters())]
    seen: list[list[torch.Tensor]] = []
    step = optimizers.step_unless_skipped

    def recording_step(optimizer, ok):
        if optimizer is agent.wm_optimizer:
            seen.append([p.grad.clone() for p in task])
        step(optimizer, ok)

    monkeypatch.setattr(optimizers, "step_unless_skipped", recording_step)
    torch.manual_seed(5)
    agent._world_model_update(make_batch())
    return seen[0]


@pytest.mark.parametrize("per_model", [True, False])
def test_the_distractors_ascended_reward_term_shrinks_the_task_models_step_only_under_one_global_clip(
        per_model, monkeypatch):
    """TIA's code gives each model its own optimiser and clip: the task model's step does not depend
    on how strongly the distractor model ascends its reward loss (disen_neg_rew_scale)."""
    strong = _clipped_task_gradients(monkeypatch, grad_clip_per_model=per_model, disen_neg_rew_scale=2e4)
    none = _clipped_task_gradients(monkeypatch, grad_clip_per_model=per_model, disen_neg_rew_scale=0.0)
    same_step = all(torch.allclose(a, b, rtol=1e-5, atol=1e-8) for a, b in zip(strong, none))
    assert same_step is per_model


# --------------------------------------------------------------------------- TIA's Atari continuation adversary

def test_on_dmc_tia_has_no_continuation_adversary():
    agent = tia_agent()
    assert agent.world_model.distractor_cont_head is None and [g.update.name for g in agent.auxiliary] == ["disen_reward"]


def test_the_atari_continuation_adversary_is_trained_by_its_own_optimiser_before_the_model():
    agent = tia_agent(disen_neg_cont_scale=2000.0, num_reward_opt_iters=3)
    wm = agent.world_model
    assert [(g.update.name, g.update.when, g.update.iterations) for g in agent.auxiliary] == [
        ("disen_reward", "before", 3), ("disen_cont", "before", 3)]
    head = snapshot(wm.distractor_cont_head)
    assert not {id(p) for p in wm.distractor_cont_head.parameters()} & {
        id(p) for p in agent.wm_optimizer.param_groups[0]["params"]}
    metrics = agent.train_step(make_batch())
    assert not same(head, snapshot(wm.distractor_cont_head))
    assert {"wm/disen_cont", "wm_disen_cont/loss", "wm_disen_cont/grad_norm"} <= metrics.keys()
    assert agent.counters["wm_disen_cont_updates"] == 1


def test_tias_distractor_model_ascends_the_continuation_heads_loss():
    """``- disen_neg_cont_scale NLL(cont | distractor)`` in the main loss: its gradient on the
    distractor model is the loss without it minus the weight times that NLL's gradient."""
    batch = make_batch()
    grads, nll = {}, None
    flat = lambda gs, ps: torch.cat([(g if g is not None else torch.zeros_like(p)).flatten() for g, p in zip(gs, ps)])  # noqa: E731
    for weight in (2000.0, 0.0):
        wm = tiny_tia(disen_neg_cont_scale=weight)  # the same weights: the head is built after every other part
        params = [p for m in distractor_modules(wm) for p in m.parameters()]
        frozen = list(wm.distractor_reward_head.parameters()) + (
            list(wm.distractor_cont_head.parameters()) if weight else [])
        with frozen_parameters(frozen):
            torch.manual_seed(3)
            loss, _, _ = wm.loss(batch)
            grads[weight] = flat(torch.autograd.grad(loss, params, allow_unused=True), params)
            if weight:
                torch.manual_seed(3)
                post, _ = wm.observe(wm.encode(batch["image"]), batch["action"], batch["is_first"])
                target = 1.0 - batch["is_terminal"].float()
                cont_nll = -wm.distractor_cont(wm.task_irrelevant_features(post)).log_prob(target).mean()
                nll = flat(torch.autograd.grad(cont_nll, params, allow_unused=True), params)
    assert nll is not None and nll.norm() > 0
    torch.testing.assert_close(grads[2000.0], grads[0.0] - 2000.0 * nll, rtol=1e-4, atol=1e-3)
