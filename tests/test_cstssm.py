"""CsTSSM (``cstssm``) as Appendix E.7 describes it: two causal transformers, the c-transformer never
seeing an action; a parallel collider inference q(c_t | o_t), q(s_t | c_t, o_t) that reads no
history; priors that see only the steps before t; the policy reading (h^s, s) only, its gradients
never reaching the c-side; the decoupling bound of Eq. 5-6 and csrssm's ablations; and a tiny
Atari run through the CLI."""

from __future__ import annotations

import json
import math

import gymnasium
import pytest
import torch
import yaml
from agent_checks import train_step_tensors_without_host_sync
from test_agent import AGENT, B, T, make_batch, same, snapshot
from test_tssm import DISCRETE, csdream, observe, perturbed, reset_batch, sets
from tiny_models import BOX, OBS, TINY

from csdream_cli.agent import Agent
from csdream_cli.world_models import cstssm
from csdream_cli.world_models.base import imagination_state

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SIZES = {"s_stoch": 4, "s_classes": 4, "s_deter": 16, "s_hidden": 16, "c_stoch": 3, "c_classes": 4, "c_deter": 8,
         "c_hidden": 16, "layers": 2, "heads": 2, "context": 5}
C_SIDE = ("c_stream", "c_posterior")


def tiny_cstssm(space: gymnasium.spaces.Space = BOX, **overrides) -> cstssm.CsTSSMWorldModel:
    torch.manual_seed(0)
    return cstssm.factory(cstssm.CsTSSMConfig(**{**SIZES, **TINY, **overrides}), obs_shape=OBS, action_space=space)


def c_parameters(wm: cstssm.CsTSSMWorldModel) -> list[torch.nn.Parameter]:
    return [p for name in C_SIDE for p in getattr(wm, name).parameters()]


# --------------------------------------------------------------------------- the paper's claims (E.7)


def test_the_c_transformer_never_sees_actions():
    wm, batch = tiny_cstssm(), reset_batch()
    assert wm.c_stream.action_size == 0 and wm.c_stream.token.linear.in_features == 3 * 4
    post, prior = observe(wm, batch)
    other_post, other_prior = observe(wm, perturbed(batch, action_steps=range(T), seq=0))
    torch.testing.assert_close(post["c_deter"], other_post["c_deter"])
    torch.testing.assert_close(prior["c_logit"], other_prior["c_logit"])
    assert not torch.allclose(post["deter"][0, 1:], other_post["deter"][0, 1:])  # h^s reads them
    # acting: the c-history of a step is the same whatever the previous action
    state = wm.initial(B)
    embed = wm.encode(batch["image"][:, 0]).detach()
    first = torch.ones(B, dtype=torch.bool)
    with torch.no_grad():
        state = wm.obs_step(state, batch["action"][:, 0], embed, first)
        a = wm.obs_step(state, torch.ones(B, 2), embed, ~first)
        b = wm.obs_step(state, -torch.ones(B, 2), embed, ~first)
    assert torch.equal(a["c_deter"], b["c_deter"]) and not torch.equal(a["deter"], b["deter"])


@pytest.mark.parametrize("variant", ["csdreamer", "no_cd"])
def test_the_posteriors_read_no_history_and_s_reads_c_through_the_collider(variant):
    wm, batch = tiny_cstssm(variant=variant), reset_batch()
    post, _ = observe(wm, batch)
    other, _ = observe(wm, perturbed(batch, image_steps=[0, 1, 2, 4, 5, 6, 7], action_steps=range(T)))
    # q(c_3 | o_3) and, with the same c_3, q(s_3 | c_3, o_3): nothing of the other steps
    assert torch.equal(post["c_logit"][:, 3], other["c_logit"][:, 3])
    assert torch.equal(post["c_stoch"][:, 3], other["c_stoch"][:, 3])
    assert torch.equal(post["logit"][:, 3], other["logit"][:, 3])
    # the whole sequence is inferred at once, and the s-posterior reads the c-sample (no_cd: does not)
    embed = wm.encode(batch["image"]).detach()
    with torch.no_grad():
        latents, _ = wm._posteriors(embed)
        c_noise = torch.rand(B, T, 3, 1)
        moved, _ = wm._posteriors(embed, c_noise)
    assert latents["logit"].shape == (B, T, 4, 4)
    c_changed = (latents["c_stoch"] != moved["c_stoch"]).flatten(2).any(-1)
    assert c_changed.any()
    s_changed = (latents["logit"] != moved["logit"]).flatten(2).any(-1)
    assert torch.equal(s_changed, c_changed) if variant == "csdreamer" else not s_changed.any()


def test_both_priors_at_t_see_only_the_steps_before_t():
    wm, batch = tiny_cstssm(), make_batch()
    _, prior = observe(wm, batch)
    _, later = observe(wm, perturbed(batch, image_steps=range(4, T), action_steps=range(5, T)))
    for key in ("logit", "c_logit"):
        torch.testing.assert_close(prior[key][:, :5], later[key][:, :5])
    assert not torch.allclose(prior["logit"][0, 5:], later["logit"][0, 5:])


def test_the_policy_sees_h_s_and_s_only():
    wm, batch = tiny_cstssm(), make_batch()
    post, _ = observe(wm, batch)
    features = wm.policy_features(post)
    scrambled = {**post, **{k: torch.rand_like(v.float()) for k, v in post.items() if k.startswith("c_")}}
    assert torch.equal(features, wm.policy_features(scrambled))
    assert features.shape[-1] == wm.policy_feature_size == 16 + 16
    assert wm.task_irrelevant_features(post).shape[-1] == 8 + 12
    start = wm.imagination_start(post, batch)
    assert not any(k.startswith("c_") for k in start)


def test_the_policys_gradients_never_reach_the_c_side():
    agent = Agent(tiny_cstssm(), AGENT, BOX, "cpu")
    wm = agent.world_model
    _, start = agent.train_world_model(make_batch())
    c_before, before = snapshot(wm.c_stream), snapshot(wm)
    state = imagination_state(start)
    action = torch.rand(B * T, 2, requires_grad=True)
    for _ in range(3):
        state = wm.imagine_step(state, action)
    (agent.critic(wm.policy_features(state)).mean() + wm.reward(wm.policy_features(state)).mean()).sum().backward()
    assert action.grad is not None and all(p.grad is None for p in c_parameters(wm))
    wm.zero_grad(set_to_none=True)
    agent.train_behavior(start)
    assert all(p.grad is None for p in wm.parameters()) and same(before, snapshot(wm)) and same(c_before, snapshot(wm.c_stream))


def test_the_decoder_reads_both_streams_and_visualize_has_their_rows():
    wm, batch = tiny_cstssm(), make_batch()
    post, _ = observe(wm, batch)
    rows = wm.reconstructions(post)
    assert list(rows) == ["joint", "c_only", "s_only"] and all(v.shape == (B, T, *OBS) for v in rows.values())
    assert not torch.allclose(rows["c_only"], rows["s_only"])
    state = imagination_state(wm.imagination_start(post, batch))
    torch.testing.assert_close(wm.imagined_images(state).unflatten(0, (B, T)), rows["s_only"])


def test_acting_step_by_step_gives_the_parallel_posterior_and_priors():
    wm, batch = tiny_cstssm(), reset_batch()
    post, prior = observe(wm, batch)
    embed = wm.encode(batch["image"]).detach()
    torch.manual_seed(1)
    state = wm.initial(B)
    with torch.no_grad():
        for t in range(T):
            state = wm.obs_step(state, batch["action"][:, t], embed[:, t], batch["is_first"][:, t])
            for key in ("stoch", "c_stoch"):
                assert torch.equal(state[key], post[key][:, t])
            for key in ("deter", "c_deter", "logit", "c_logit"):
                torch.testing.assert_close(state[key], post[key][:, t], rtol=1e-4, atol=1e-5)
            torch.testing.assert_close(wm.c_stream.prior(state["c_deter"])[0], prior["c_logit"][:, t],
                                       rtol=1e-4, atol=1e-4)
    assert set(state) == set(wm.initial(1)) and all(v.shape[0] == B for v in state.values())


# --------------------------------------------------------------------------- Eq. 5-6 and the variants


def test_the_loss_is_the_elbo_plus_lambda_times_the_mi_bound_whose_estimator_reads_detached_inputs():
    wm, batch = tiny_cstssm(lambda_mi=0.5), make_batch()
    loss, metrics, _ = wm.loss(batch)
    expected = (0.5 * (metrics["wm/kl_dyn_s"] + metrics["wm/kl_dyn_c"]) + 0.1 * (metrics["wm/kl_rep_s"] + metrics["wm/kl_rep_c"])
                + metrics["wm/image"] + metrics["wm/reward"] + metrics["wm/cont"] + 0.5 * metrics["wm/mi_upper_bound"])
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    embed = wm.encode(batch["image"])
    latents, c_hidden = wm._posteriors(embed)
    wm.mi_upper_bound(latents["logit"].detach(), c_hidden, embed).mean().backward()
    assert all(p.grad is not None for p in wm.variational_estimator.parameters())
    assert all(p.grad is None for p in [*wm.encoder.parameters(), *c_parameters(wm), *wm.s_posterior.parameters()])


@pytest.mark.parametrize("variant", ["no_mi", "no_cd"])
def test_the_ablations_have_no_mi_term_and_no_estimator(variant):
    wm = tiny_cstssm(variant=variant)
    _, metrics, _ = wm.loss(make_batch())
    assert wm.variational_estimator is None and "wm/mi_upper_bound" not in metrics
    assert (wm.s_posterior.trunk.linear.in_features == wm.embed_size) == (variant == "no_cd")


def test_the_variants_are_registered_under_transdreamer_names_and_keep_the_atari_sizes():
    from csdream_cli import registry
    from csdream_cli.config.loader import load_config
    from csdream_cli.config.variants import apply_variant, find_variant

    variants = registry.world_model_variants()
    for name, label in (("cstransdreamer", "CsTransDreamer"), ("cstransdreamer_no_mi", "CsTransDreamer w/o MI"),
                        ("cstransdreamer_no_cd", "CsTransDreamer w/o CD"), ("transdreamer", "TransDreamer")):
        assert variants[name][1].display == label
    assert find_variant("cstransdreamer")[0] == "cstssm" and variants["csdreamer"][0] == "csrssm"
    data = apply_variant({"world_model": {"name": "csrssm", "s_deter": 24, "c_deter": 8}}, "cstransdreamer_no_mi")
    assert data["world_model"] == {"name": "cstssm", "s_deter": 24, "c_deter": 8, "variant": "no_mi", "lambda_mi": 0.0}
    params = load_config("atari100k_pong", ["world_model.name=cstssm"]).world_model.params
    assert (params.s_deter, params.c_deter, params.c_stoch, params.lambda_mi) == (512, 128, 8, 0.2)


def test_an_atari_sweep_of_the_transdreamer_variants_keeps_the_presets_lambda_and_sizes(tmp_path):
    """``ablate --variants cstransdreamer,...`` on an Atari preset: each run is the model a
    ``--set world_model.name=cstssm`` train would build, λ = Table 1's 0.2 included."""
    from csdream_cli import sweep
    from csdream_cli.config.loader import load_config

    plan = sweep.plan_sweep("atari100k_pong", tmp_path / "sw", seeds=[0], steps=100,
                            variants=["cstransdreamer", "cstransdreamer_no_cd", "transdreamer"])
    by_variant = {run.point.variant: run for run in plan.runs}
    assert set(by_variant) == {"cstransdreamer", "cstransdreamer_no_cd", "transdreamer"}
    assert by_variant["cstransdreamer"].point.lambda_mi == 0.2
    for name, wm_variant, lam in (("cstransdreamer", "csdreamer", 0.2), ("cstransdreamer_no_cd", "no_cd", 0.0)):
        run = by_variant[name]
        world_model = load_config(run.preset, run.config_overrides).world_model
        assert (world_model.name, world_model.params.variant, world_model.params.lambda_mi) == ("cstssm", wm_variant, lam)
        assert (world_model.params.s_deter, world_model.params.c_deter, world_model.params.c_stoch) == (512, 128, 8)
    transdreamer = load_config(by_variant["transdreamer"].preset, by_variant["transdreamer"].config_overrides)
    assert (transdreamer.world_model.name, transdreamer.world_model.params.deter) == ("tssm", 512)


# --------------------------------------------------------------------------- the agent and the CLI


def test_an_agent_train_step_on_atari_like_actions_updates_both_streams():
    agent = Agent(tiny_cstssm(DISCRETE), AGENT, DISCRETE, "cpu")
    s_before, c_before = snapshot(agent.world_model.s_stream), snapshot(agent.world_model.c_stream)
    metrics = agent.train_step(make_batch(action_size=3, discrete=True))
    assert metrics["skipped_update"] == 0.0 and all(math.isfinite(v) for v in metrics.values() if isinstance(v, float))
    assert {"wm/kl_dyn_s", "wm/kl_dyn_c", "wm/mi_upper_bound", "actor/loss", "critic/loss"} <= set(metrics)
    assert not same(s_before, snapshot(agent.world_model.s_stream))
    assert not same(c_before, snapshot(agent.world_model.c_stream))


def test_a_train_step_makes_no_host_sync_where_reads_are_not_free(monkeypatch):
    tensors = train_step_tensors_without_host_sync(Agent(tiny_cstssm(), AGENT, BOX, "cpu"), reset_batch(), monkeypatch)
    assert "wm/mi_upper_bound" in tensors


TINY_CS = ("world_model.s_stoch=4", "world_model.s_classes=4", "world_model.s_deter=16", "world_model.s_hidden=16",
           "world_model.c_stoch=4", "world_model.c_classes=4", "world_model.c_deter=8", "world_model.c_hidden=16")


def test_a_tiny_atari_run_trains_probes_visualizes_and_benches(tmp_path):
    run = tmp_path / "pong"
    csdream("train", "--preset", "atari100k_pong", "--no-progress", "-o", str(run),
            *sets("world_model.name=cstssm", *TINY_CS))
    config = yaml.safe_load((run / "config.yaml").read_text())["world_model"]
    assert (config["name"], config["variant"], config["lambda_mi"], config["c_deter"]) == ("cstssm", "csdreamer", 0.2, 8)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("wm/mi_upper_bound" in r for r in rows) and json.loads((run / "run.json").read_text())["status"] == "finished"
    csdream("probe", str(run), "--k", "2", "--episodes", "2", "--episodes-from", "rollout")
    (probe,) = (run / "probe").glob("r2_*.json")
    result = json.loads(probe.read_text())["results"][0]
    assert math.isfinite(result["s_r2"]) and math.isfinite(result["c_r2"])
    csdream("visualize", str(run), "--length", "12", "--timesteps", "0,5,10")
    (meta,) = (run / "visualize").glob("*.json")
    assert len(json.loads(meta.read_text())["rows"]) == 5  # truth, joint, c_only, s_only, imagined
    bench = csdream("bench", "--preset", "atari100k_pong", "--world-model", "cstssm", "--iters", "1", "--warmup", "0",
                    "--env-steps", "0", "--replay-steps", "0", "--compile", "off", "--json", *sets(*TINY_CS))
    measured = json.loads(bench.stdout.strip().splitlines()[-1])
    assert measured["world_model"] == "cstssm" and measured["variant"] == "csdreamer" and measured["updates_per_s"] > 0
