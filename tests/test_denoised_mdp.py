"""Denoised MDP (Wang et al. 2022) as the ``denoised_mdp`` backend, read as the paper's claims:
x (controllable, reward-relevant) follows the action, y (uncontrollable) never reads it, z
(reward-irrelevant) reads x, y, its past and the action; the reward is ``r_x(x) + r_y(y)``; the
policy lives on x alone; the KL terms are weighted ``alpha * beta_g``; with y = z = 0 it is Dreamer.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from agent_checks import QUICK, assert_compiled_steps_train_like_eager, csdream, set_args, train_step_tensors_without_host_sync
from test_agent import AGENT, B, T, make_batch, same, snapshot
from tiny_models import BOX, OBS, TINY, tiny_world_model

from csdream_cli.agent import Agent, AgentConfig
from csdream_cli.errors import ConfigError
from csdream_cli.world_models import denoised_mdp
from csdream_cli.world_models.base import TERMINAL_KEY
from csdream_cli.world_models.branch import clip_action
from csdream_cli.world_models.distributions import symexp, symlog_bins

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: tiny sizes of each group (the x sizes are those of tiny_models.RSSM_SIZES)
SIZES = {f"{g}_{k}": v for g in ("x", "y", "z") for k, v in {"stoch": 4, "classes": 4, "deter": 16, "hidden": 16}.items()}
TINY_PRESET = str(Path(__file__).parent / "fixtures" / "tiny_reach2d.yaml")
NO_Y_NO_Z = {"y_stoch": 0, "y_deter": 0, "z_stoch": 0, "z_deter": 0}


def tiny_dmdp(**overrides) -> denoised_mdp.DenoisedMDPWorldModel:
    """A Denoised MDP with x, y and z at tiny sizes, built after ``torch.manual_seed(0)``."""
    torch.manual_seed(0)
    config = denoised_mdp.DenoisedMDPConfig(**{**SIZES, **TINY, **overrides})
    return denoised_mdp.factory(config, obs_shape=OBS, action_space=BOX)


def one_step(wm, prev_action: torch.Tensor, seed: int = 0, noise_of: dict[str, torch.Tensor] | None = None):
    """One filtering step from a fixed previous posterior, with fixed noises (``noise_of`` replaces some)."""
    torch.manual_seed(seed)
    prev = {k: v[:, 3].detach() for k, v in wm.loss(make_batch())[2].items()}
    embed = wm.encode(make_batch(seed=1)["image"][:, 4])
    projections = [branch.obs_out.project_embed(embed) for branch in wm.latent_branches]
    noises = {g: branch.latent_noise(B, "cpu") for g, branch in wm.branches.items()}
    noises.update(noise_of or {})
    post, _ = wm._filter(prev, clip_action(prev_action), *projections, None, wm.initial(1), *noises.values())
    return post


# --------------------------------------------------------------------------- Dreamer as a special case


def test_with_y_and_z_of_size_zero_denoised_mdp_is_dreamer():
    """README "Reproducing Dreamer": empty y and z make the model Dreamer -- here bit for bit."""
    rssm, dmdp = tiny_world_model("rssm"), tiny_dmdp(**NO_Y_NO_Z)
    assert [p.shape for p in rssm.parameters()] == [p.shape for p in dmdp.parameters()]
    assert same(snapshot(rssm), snapshot(dmdp))  # the same parameters, created in the same order
    batch = make_batch()
    results = []
    for wm in (rssm, dmdp):
        torch.manual_seed(1)
        loss, metrics, post = wm.loss(batch)
        loss.backward()
        results.append((loss, metrics, post, [p.grad for p in wm.parameters()]))
    (loss_r, metrics_r, post_r, grads_r), (loss_d, metrics_d, post_d, grads_d) = results
    assert torch.equal(loss_r, loss_d) and all(torch.equal(a, b) for a, b in zip(grads_r, grads_d))
    assert torch.equal(metrics_r["wm/kl_dyn"], metrics_d["wm/kl_dyn_x"]) and set(post_r) == set(post_d)
    assert all(torch.equal(post_r[k], post_d[k]) for k in post_r)
    assert dmdp.task_irrelevant_features(post_d) is None and list(dmdp.reconstructions(post_d)) == ["joint"]


# --------------------------------------------------------------------------- transition structure


def test_the_uncontrollable_latents_prior_never_reads_the_action():
    wm = tiny_dmdp()
    assert wm.y_branch is not None and wm.y_branch.action_size == 0
    assert wm.y_branch.img_in.linear.in_features == 4 * 4  # y_{t-1} alone
    action = (torch.rand(B, 2) * 2 - 1).requires_grad_()
    post = one_step(wm, action)
    y_prior = wm.y_branch.prior_logits(post["y_deter"])
    grads = torch.autograd.grad([post["y_deter"].sum(), y_prior.sum()], action, allow_unused=True)
    assert grads[0] is None  # p(y_t | y_{t-1}): no path from a_{t-1} at all
    other = one_step(wm, -action.detach())
    assert torch.equal(post["y_deter"], other["y_deter"]) and not torch.equal(post["deter"], other["deter"])
    # the controllable ones read it: h^x_t = f(h^x_{t-1}, x_{t-1}, a_{t-1}), and z's prior reads a_{t-1}
    for key in ("deter", "z_deter"):
        (grad,) = torch.autograd.grad(post[key].sum(), action, retain_graph=True)
        assert grad.abs().sum() > 0, key


@pytest.mark.parametrize("z_prior_uses_y", [True, False])
def test_the_z_prior_reads_the_current_x_and_y_samples(z_prior_uses_y):
    """z_state_action_x_pre_rnn reads [h^x_t, x_t, z_{t-1}, a_{t-1}] and, with z_prior_uses_y, [h^y_t, y_t]."""
    wm = tiny_dmdp(z_prior_uses_y=z_prior_uses_y)
    action = torch.rand(B, 2) * 2 - 1
    base = one_step(wm, action)
    other_x = one_step(wm, action, noise_of={"x": torch.rand(B, 4, 1)})
    other_y = one_step(wm, action, noise_of={"y": torch.rand(B, 4, 1)})
    assert torch.equal(base["deter"], other_x["deter"]) and not torch.equal(base["stoch"], other_x["stoch"])
    assert not torch.equal(base["z_deter"], other_x["z_deter"])  # h^z_t reads x_t
    assert not torch.equal(base["y_stoch"], other_y["y_stoch"])
    assert torch.equal(base["z_deter"], other_y["z_deter"]) != z_prior_uses_y


def test_x_and_y_are_inferred_from_the_same_inputs_and_z_after_them():
    """q(x_t, y_t | h^x_t, h^y_t, h^z_{t-1}, z_{t-1}, o_t), q(z_t | h^x_t, x_t, h^y_t, y_t, h^z_t, o_t)."""
    wm = tiny_dmdp()
    xy_inputs = 16 + 16 + 16 + 4 * 4
    assert wm.x_branch.obs_out.step_weight.shape[1] == wm.y_branch.obs_out.step_weight.shape[1] == xy_inputs
    assert wm.z_branch.obs_out.step_weight.shape[1] == (16 + 16) * 2 + 16
    assert wm.latent_branches == (wm.x_branch, wm.y_branch, wm.z_branch)  # x and y sampled first


# --------------------------------------------------------------------------- the policy on x


def test_the_policy_reads_x_only():
    wm = tiny_dmdp()
    batch = make_batch()
    with torch.no_grad():
        _, _, post = wm.loss(batch)
    features = wm.policy_features(post)
    assert wm.policy_feature_size == features.shape[-1] == 16 + 4 * 4
    scrambled = {k: (v if k in ("deter", "stoch") else torch.rand_like(v)) for k, v in post.items()}
    assert torch.equal(wm.policy_features(scrambled), features)
    assert not torch.equal(wm.task_irrelevant_features(scrambled), wm.task_irrelevant_features(post))
    assert wm.task_irrelevant_features(post).shape[-1] == 2 * (16 + 4 * 4)  # [h^y, y, h^z, z]
    start = wm.imagination_start(post, batch)
    assert set(start) == {"deter", "stoch", TERMINAL_KEY}  # imagination rolls out x alone
    assert set(wm.imagine_step({k: start[k] for k in ("deter", "stoch")}, torch.zeros(B * T, 2))) == {
        "deter", "stoch", "logit"}


def test_policy_gradients_never_reach_y_and_z():
    agent = Agent(tiny_dmdp(), AGENT, BOX, "cpu")
    wm = agent.world_model
    _, start = agent.train_world_model(make_batch())
    calls = []
    hooks = [m.register_forward_hook(lambda *_, name=name: calls.append(name))
             for name, m in (("y", wm.y_branch), ("z", wm.z_branch), ("r_y", wm.y_reward_head))]
    before = snapshot(wm)
    behaviour = agent.train_behavior(start)
    for hook in hooks:
        hook.remove()
    assert calls == [] and behaviour["skipped_update"] == 0.0  # the behaviour update never ran them
    assert all(p.grad is None for p in wm.parameters()) and same(before, snapshot(wm))


# --------------------------------------------------------------------------- reward and KL weighting


def test_the_reward_is_r_x_of_x_plus_r_y_of_y():
    wm = tiny_dmdp()
    with torch.no_grad():
        _, _, post = wm.loss(make_batch())
        bins = symlog_bins(wm.config.reward_bins, torch.device("cpu"))
        peak = int(bins.numel() // 2 + 10)  # r_x: almost surely symexp(bins[peak]) (~3.83)
        wm.reward_head.out.bias.copy_(torch.where(torch.arange(bins.numel()) == peak, 30.0, 0.0))
        wm.y_reward_head.out.bias.fill_(0.5)  # r_y = 0.5 (zero-initialised weights)
        r_x = float(symexp(bins[peak]))
        assert torch.allclose(wm.predicted_reward(post), torch.full((B, T), r_x + 0.5), atol=1e-4)
        likelihood = {r: wm.reward_log_prob(post, torch.full((B, T), r)).mean().item()
                      for r in (r_x + 0.5, r_x, 0.5)}
    assert likelihood[r_x + 0.5] > -1e-3 and likelihood[r_x] < -10 and likelihood[0.5] < -10
    # imagination's reward is r_x alone (imagine_ahead_noiseless: x_only), read from the x features
    assert torch.allclose(wm.reward(wm.policy_features(post)).mean(), torch.full((B, T), r_x), atol=1e-4)
    # r_y reads y alone
    assert torch.equal(wm.reward_y({**post, "deter": torch.rand_like(post["deter"])}), wm.reward_y(post))


def test_the_reward_likelihood_trains_r_y_through_the_slope_of_r_xs_distribution():
    """d/dr_y log TwoHot_x(r - r_y) is the slope of r_x's log-density: none while r_x's distribution is
    uniform (DreamerV3's zero-initialised head), some as soon as one update has shaped it."""
    wm, batch = tiny_dmdp(), make_batch()
    optimizer = torch.optim.Adam(wm.parameters(), lr=1e-3)
    heads = []
    for _ in range(2):
        optimizer.zero_grad()
        wm.loss(batch)[0].backward()
        heads.append((wm.reward_head.out.weight.grad.abs().sum(), wm.y_reward_head.out.bias.grad.abs().sum()))
        optimizer.step()
    (x_first, y_first), (x_second, y_second) = heads
    assert x_first > 0 and y_first == 0 and x_second > 0 and y_second > 0


def test_each_groups_kl_is_weighted_alpha_times_its_beta():
    batch = make_batch()
    runs = {}
    for beta_y, alpha in ((0.25, 1.0), (0.125, 1.0), (0.0, 1.0), (0.25, 2.0)):
        wm = tiny_dmdp(beta_y=beta_y, alpha=alpha)
        torch.manual_seed(1)
        loss, metrics, _ = wm.loss(batch)
        loss.backward()
        runs[beta_y, alpha] = (loss, metrics, wm.y_branch.img_stats.weight.grad.clone())
    for (beta_y, alpha), (loss, m, _) in runs.items():
        kl = sum(alpha * beta * (0.5 * m[f"wm/kl_dyn_{g}"] + 0.1 * m[f"wm/kl_rep_{g}"])
                 for g, beta in (("x", 1.0), ("y", beta_y), ("z", 0.25)))
        assert loss.item() == pytest.approx((kl + m["wm/image"] + m["wm/reward"] + m["wm/cont"]).item(), rel=1e-5)
    # the y prior learns from its own KL only: a smaller beta_y weighs it less, in proportion
    grad = {key: run[2] for key, run in runs.items()}
    assert grad[0.25, 1.0].abs().sum() > 0 and torch.equal(grad[0.0, 1.0], torch.zeros_like(grad[0.0, 1.0]))
    torch.testing.assert_close(grad[0.125, 1.0], 0.5 * grad[0.25, 1.0], rtol=1e-5, atol=1e-9)
    torch.testing.assert_close(grad[0.25, 2.0], 2.0 * grad[0.25, 1.0], rtol=1e-5, atol=1e-9)


# --------------------------------------------------------------------------- config and analysis


def test_a_group_is_absent_only_as_a_whole_and_its_settings_are_then_unused():
    with pytest.raises(ValueError, match="y_stoch .* and y_deter .* must both be 0"):
        denoised_mdp.DenoisedMDPConfig(y_stoch=0)
    config = denoised_mdp.DenoisedMDPConfig()  # the code's default: Figure 2b, no z
    assert not config.has("z") and config.has("y")
    assert {"z_classes", "beta_z", "kl_free_z", "z_prior_uses_y"} <= set(config.unused_settings())
    assert "beta_y" not in config.unused_settings()
    assert (config.alpha, config.beta_x, config.beta_y, config.beta_z) == (1.0, 1.0, 0.25, 0.25)
    plugin = denoised_mdp.PLUGIN
    assert plugin.size_keys["deter"] == "x_deter" and [v.name for v in plugin.variants] == ["denoised_mdp"]


def test_a_preset_switched_to_denoised_mdp_keeps_its_sizes_for_x():
    from csdream_cli.config.loader import load_config

    with pytest.warns(UserWarning, match="dropped"):
        cfg = load_config(TINY_PRESET, ["world_model.name=denoised_mdp"])
    params = cfg.world_model.params
    assert (params.x_stoch, params.x_classes, params.x_deter, params.x_hidden) == (4, 4, 16, 16)
    with pytest.warns(UserWarning, match="dropped"), pytest.raises(ConfigError, match="z_stoch"):
        load_config(TINY_PRESET, ["world_model.name=denoised_mdp", "world_model.z_stoch=4"])


def test_the_reconstruction_rows_are_joint_then_each_group_alone():
    wm = tiny_dmdp()
    with torch.no_grad():
        _, _, post = wm.loss(make_batch())
        rows = wm.reconstructions(post)
        assert list(rows) == ["joint", "x_only", "y_only", "z_only"]
        assert all(r.shape == (B, T, *OBS) for r in rows.values())
        x_part = wm.decoder_input(post, ("x",))
        assert torch.equal(x_part[..., 32:], torch.zeros_like(x_part[..., 32:]))  # y and z zeroed
        assert torch.equal(rows["x_only"], wm.decode(x_part))
        assert torch.equal(wm.imagined_images({"deter": post["deter"], "stoch": post["stoch"]}), rows["x_only"])
    assert list(tiny_dmdp(z_stoch=0, z_deter=0).reconstructions(post)) == ["joint", "x_only", "y_only"]


# --------------------------------------------------------------------------- training


def test_an_agent_train_step_trains_every_group_and_its_metrics_are_finite():
    agent = Agent(tiny_dmdp(), AGENT, BOX, "cpu")
    wm = agent.world_model
    parts = {name: snapshot(getattr(wm, name)) for name in ("x_branch", "y_branch", "z_branch", "y_reward_head",
                                                           "decoder", "reward_head")}
    actor = snapshot(agent.actor)
    agent.train_step(make_batch(seed=1))  # r_y learns from the second update on (a uniform r_x has no slope)
    metrics = agent.train_step(make_batch())
    assert metrics["skipped_update"] == 0.0 and all(math.isfinite(v) for v in metrics.values())
    assert {f"wm/kl_{k}_{g}" for k in ("dyn", "rep") for g in "xyz"} | {"wm/reward_y", "actor/loss"} <= set(metrics)
    assert all(not same(before, snapshot(getattr(wm, name))) for name, before in parts.items())
    assert not same(actor, snapshot(agent.actor))


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_a_train_step_makes_no_host_sync(precision, monkeypatch):
    """The CUDA-graph rule of base.py: loss and imagination read no tensor value on the host."""
    agent = Agent(tiny_dmdp(), AgentConfig(**{**AGENT.model_dump(), "precision": precision}), BOX, "cpu")
    tensors = train_step_tensors_without_host_sync(agent, make_batch(), monkeypatch)
    assert {"wm/kl_dyn_z", "wm/reward_y", "actor/loss"} <= tensors.keys()
    assert all(torch.isfinite(v).all() for v in tensors.values())


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_compiled_steps_train_like_the_eager_agent_on_the_same_random_stream(monkeypatch):
    assert_compiled_steps_train_like_eager(
        lambda mode: Agent(tiny_dmdp(), AgentConfig(**{**AGENT.model_dump(), "compile": mode}), BOX, "cpu"),
        [make_batch()], ("wm/loss", "wm/kl_dyn_y", "wm/kl_dyn_z", "wm/reward", "actor/loss", "critic/loss"), monkeypatch)


# --------------------------------------------------------------------------- the CLI end to end

TINY_GROUPS = [f"world_model.{k}={v}" for k, v in SIZES.items() if not k.startswith("x_")]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "denoised_mdp"
    sets = ["world_model.name=denoised_mdp", "world_model.variant=denoised_mdp", *TINY_GROUPS, *QUICK]
    csdream("train", "--preset", TINY_PRESET, "--run-dir", str(run), "--steps", "100", "--no-progress",
             *set_args(*sets))
    return run


def test_train_probe_visualize_and_bench_run_on_denoised_mdp(trained_run):
    config = yaml.safe_load((trained_run / "config.yaml").read_text())
    assert config["world_model"]["name"] == "denoised_mdp" and config["world_model"]["z_deter"] == 16
    rows = [json.loads(line) for line in (trained_run / "metrics.jsonl").read_text().splitlines()]
    assert any("wm/kl_dyn_z" in r for r in rows) and json.loads((trained_run / "run.json").read_text())[
        "status"] == "finished"
    csdream("probe", str(trained_run), "--data", str(trained_run), "--last", "2", "--k", "3")
    probe = json.loads((trained_run / "probe" / "r2_100.json").read_text())["results"][0]
    assert -10 < probe["s_r2"] <= 1 and -10 < probe["c_r2"] <= 1  # c: the y and z features
    csdream("visualize", str(trained_run), "--length", "20", "--timesteps", "0,5,10,15")
    meta = json.loads((trained_run / "visualize" / "100.json").read_text())
    assert meta["rows"][0] == "ground truth" and meta["rows"][2:5] == ["x_only", "y_only", "z_only"]
    assert len(meta["rows"]) == 6 and (trained_run / "visualize" / "100.png").stat().st_size > 0
    bench = csdream("bench", "--preset", TINY_PRESET, "--world-model", "denoised_mdp", "--iters", "1", "--warmup",
                     "0", "--env-steps", "0", "--replay-steps", "0", "--compile", "off", "--json",
                     *[a for s in TINY_GROUPS for a in ("--set", s)])
    measured = json.loads(bench.stdout.strip().splitlines()[-1])
    assert measured["world_model"] == "denoised_mdp" and measured["updates_per_s"] > 0
    assert np.isfinite(measured["train_step"]["median_s"]) and "world_model.z_branch" in measured["parameters"]
