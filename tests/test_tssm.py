"""TransDreamer's TSSM (``tssm``) as its paper describes it: a myopic posterior q(z_t | o_t) that reads
no history, a causal transformer whose prior at t sees only the steps before t (of its own episode
and context), trained in one pass over the sequence; acting step by step and imagining from a
posterior step give what the parallel pass gives; and a tiny Atari run trains, probes, visualizes
and benches through the CLI."""

from __future__ import annotations

import json
import math

import gymnasium
import pytest
import torch
import yaml
from agent_checks import assert_compiled_steps_train_like_eager, csdream, set_args
from test_agent import AGENT, B, T, make_batch, same, snapshot
from tiny_models import BOX, OBS, TINY

from csdream_cli.agent import Agent
from csdream_cli.world_models import tssm
from csdream_cli.world_models.base import imagination_state
from csdream_cli.world_models.transformer import STREAM_KEYS

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: context 5 < T = 8: the window of the prior is exercised
SIZES = {"stoch": 4, "classes": 4, "deter": 16, "hidden": 16, "layers": 2, "heads": 2, "context": 5}
DISCRETE = gymnasium.spaces.Discrete(3)


def tiny_tssm(space: gymnasium.spaces.Space = BOX, **overrides) -> tssm.TSSMWorldModel:
    torch.manual_seed(0)
    return tssm.factory(tssm.TSSMConfig(**{**SIZES, **TINY, **overrides}), obs_shape=OBS, action_space=space)


def reset_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    """``make_batch`` with a second episode starting at step 4 of sequence 1."""
    batch = make_batch(seed=seed)
    batch["is_first"][1, 4] = True
    batch["action"][1, 4] = 0
    return batch


def observe(wm, batch, seed: int = 1):
    torch.manual_seed(seed)  # the same posterior noise for every call
    with torch.no_grad():
        return wm.observe(wm.encode(batch["image"]), batch["action"], batch["is_first"])


def perturbed(batch, image_steps=(), action_steps=(), seq: int = 0, seed: int = 9):
    out = {k: v.clone() for k, v in batch.items()}
    g = torch.Generator().manual_seed(seed)
    for t in image_steps:
        out["image"][seq, t] = torch.randint(0, 256, OBS, dtype=torch.uint8, generator=g)
    for t in action_steps:
        out["action"][seq, t] = torch.rand(2, generator=g) * 2 - 1
    return out


# --------------------------------------------------------------------------- the paper's claims


def test_the_myopic_posterior_reads_only_its_own_observation():
    wm, batch = tiny_tssm(), reset_batch()
    post, _ = observe(wm, batch)
    other, _ = observe(wm, perturbed(batch, image_steps=[0, 1, 2, 4, 5, 6, 7], action_steps=range(T)))
    assert torch.equal(post["logit"][:, 3], other["logit"][:, 3])  # q(z_3 | o_3)
    assert not torch.allclose(post["logit"][0, 2], other["logit"][0, 2])


def test_the_prior_at_t_sees_only_the_steps_before_t():
    wm, batch = tiny_tssm(), make_batch()
    _, prior = observe(wm, batch)
    # o_4.. and a_4.. (batch["action"][t] is a_{t-1}, read at t) change nothing up to step 4
    _, later = observe(wm, perturbed(batch, image_steps=range(4, T), action_steps=range(5, T)))
    torch.testing.assert_close(prior["logit"][:, :5], later["logit"][:, :5])
    assert not torch.allclose(prior["logit"][0, 5:], later["logit"][0, 5:])
    _, earlier = observe(wm, perturbed(batch, image_steps=[3]))
    assert not torch.allclose(prior["logit"][0, 4], earlier["logit"][0, 4])


def test_the_prior_reads_its_own_episode_and_the_last_context_steps_only():
    wm, batch = tiny_tssm(), reset_batch()
    _, prior = observe(wm, batch)
    # sequence 1 starts an episode at step 4: its steps 0..3 do not reach steps 4..7
    _, other = observe(wm, perturbed(batch, image_steps=range(4), action_steps=range(4), seq=1))
    torch.testing.assert_close(prior["logit"][1, 4:], other["logit"][1, 4:])
    assert not torch.allclose(prior["logit"][1, 1:4], other["logit"][1, 1:4])
    # each layer attends to the last `context` tokens: z_0 (the token of step 1) reaches h_1 .. h_{1 +
    # layers (context - 1)} and no further (sliding-window attention through the cached keys and values)
    for layers, context, reach in ((1, 5, 5), (2, 3, 5), (2, 5, 7)):
        wm = tiny_tssm(layers=layers, context=context)
        post, _ = observe(wm, batch)
        stoch = post["stoch"].clone()
        stoch[0, 0] = stoch[0, 0].roll(1, -1)  # another latent at step 0
        with torch.no_grad():
            deter = wm.stream.observe(post["stoch"], batch["action"], batch["is_first"])[0]
            changed = wm.stream.observe(stoch, batch["action"], batch["is_first"])[0]
        torch.testing.assert_close(deter[0, reach + 1:], changed[0, reach + 1:])
        assert torch.equal(deter[0, 0], changed[0, 0])
        assert all(not torch.allclose(deter[0, t], changed[0, t]) for t in range(1, reach + 1))


def test_acting_step_by_step_gives_the_parallel_posterior_and_prior():
    wm, batch = tiny_tssm(), reset_batch()
    post, prior = observe(wm, batch)
    embed = wm.encode(batch["image"]).detach()
    torch.manual_seed(1)
    state, shapes = wm.initial(B), None
    with torch.no_grad():
        for t in range(T):
            state = wm.obs_step(state, batch["action"][:, t], embed[:, t], batch["is_first"][:, t])
            assert shapes in (None, {k: v.shape for k, v in state.items()})  # opaque: same keys, same shapes
            shapes = {k: v.shape for k, v in state.items()}
            assert all(v.shape[0] == B for v in state.values())
            assert torch.equal(state["stoch"], post["stoch"][:, t])
            torch.testing.assert_close(state["logit"], post["logit"][:, t])
            torch.testing.assert_close(state["deter"], post["deter"][:, t], rtol=1e-4, atol=1e-5)
            torch.testing.assert_close(wm.stream.prior(state["deter"])[0], prior["logit"][:, t], rtol=1e-4, atol=1e-4)
    assert set(state) == set(STREAM_KEYS) and state["keys"].shape == (B, SIZES["context"] - 1, SIZES["layers"], 16)


def test_imagination_from_a_posterior_step_continues_its_own_history():
    wm, batch = tiny_tssm(), reset_batch()
    post, _ = observe(wm, batch)
    start = wm.imagination_start(post, batch)
    assert all(v.shape[0] == B * T for v in start.values())
    with torch.no_grad():
        # the recorded next action: imagining one step from step t is the observed h_{t+1} (same episode)
        following = torch.cat([batch["action"][:, 1:], batch["action"][:, :1]], 1).flatten(0, 1)
        step = wm.imagine_step(imagination_state(start), following)
    deter = step["deter"].unflatten(0, (B, T))
    torch.testing.assert_close(deter[:, :-1][~batch["is_first"][:, 1:]], post["deter"][:, 1:][~batch["is_first"][:, 1:]],
                               rtol=1e-4, atol=1e-5)
    assert set(step) == set(imagination_state(start))
    assert all(step[k].shape == v.shape for k, v in imagination_state(start).items())


def test_an_imagined_step_given_its_noise_draws_no_random_numbers():
    wm, batch = tiny_tssm(), make_batch()
    post, _ = observe(wm, batch)
    state = imagination_state(wm.imagination_start(post, batch))
    noise = wm.imagination_noise(B * T, "cpu")
    rng = torch.get_rng_state()
    with torch.no_grad():
        first = wm.imagine_step(state, batch["action"].flatten(0, 1), noise)
        again = wm.imagine_step(state, batch["action"].flatten(0, 1), noise)
    assert torch.equal(rng, torch.get_rng_state()) and torch.equal(first["stoch"], again["stoch"])


def test_imagination_gradients_reach_the_transformer_through_the_actions():
    wm, batch = tiny_tssm(), make_batch()
    post, _ = observe(wm, batch)
    state = imagination_state(wm.imagination_start(post, batch))
    action = batch["action"].flatten(0, 1).requires_grad_()
    for _ in range(3):
        state = wm.imagine_step(state, action)
    wm.policy_features(state).sum().backward()
    assert action.grad is not None and action.grad.abs().sum() > 0
    assert all(p.grad is None for p in wm.posterior.parameters())  # imagination never runs the posterior


# --------------------------------------------------------------------------- the agent and the config


@pytest.mark.parametrize("space", [BOX, DISCRETE], ids=["continuous", "discrete"])
def test_an_agent_train_step_updates_the_model_with_finite_metrics(space):
    agent = Agent(tiny_tssm(space), AGENT, space, "cpu")
    before = snapshot(agent.world_model)
    metrics = agent.train_step(make_batch(action_size=space.shape[0] if space is BOX else 3, discrete=space is DISCRETE))
    assert metrics["skipped_update"] == 0.0 and all(math.isfinite(v) for v in metrics.values() if isinstance(v, float))
    assert {"wm/kl_dyn", "wm/kl_rep", "wm/image", "wm/reward", "wm/cont", "actor/loss"} <= set(metrics)
    assert not same(before, snapshot(agent.world_model))
    assert not same(before[:1], snapshot(agent.world_model.stream.transformer)[:1])  # the transformer learns


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_compiled_imagination_steps_train_exactly_like_eager_ones(monkeypatch):
    from csdream_cli.agent import AgentConfig

    _, compiled = assert_compiled_steps_train_like_eager(
        lambda mode: Agent(tiny_tssm(), AgentConfig(**{**AGENT.model_dump(), "compile": mode}), BOX, "cpu"),
        [make_batch()], ("actor/loss", "critic/loss", "return/mean", "imag/reward"), monkeypatch, compiled_names=None)
    assert "imagine_step" in compiled.compiled


def test_heads_that_do_not_divide_the_width_are_refused():
    with pytest.raises(ValueError, match="deter .* multiple of 2 x heads"):
        tssm.TSSMConfig(deter=20, heads=8)


def test_switching_an_atari_preset_to_tssm_keeps_its_sizes():
    from csdream_cli.config.loader import load_config

    with pytest.warns(UserWarning, match="dropped"):  # csrssm's c-branch and lambda_mi
        cfg = load_config("atari100k_pong", ["world_model.name=tssm"])
    params = cfg.world_model.params
    assert (params.stoch, params.classes, params.deter, params.hidden) == (32, 32, 512, 512)
    assert params.variant == "transdreamer"


# --------------------------------------------------------------------------- the CLI on Atari

#: a CPU-sized Atari 100K Pong run: 16x16 frames, 50-step episodes, a few updates
ATARI_QUICK = [
    "device=cpu", "agent.compile=off", "agent.mlp_units=16", "agent.horizon=5", "simulator.image_size=16",
    "simulator.episode_length=200", "world_model.cnn_depth=4", "world_model.mlp_units=16", "world_model.mlp_layers=1",
    "world_model.layers=1", "world_model.heads=2", "world_model.context=6", "train.steps=240", "train.batch_size=2",
    "train.batch_length=8", "train.train_ratio=8", "train.prefill=80", "train.eval_every=240",
    "train.eval_episodes=1", "train.random_baseline_episodes=1", "train.checkpoint_every=240", "train.log_every=80",
    "train.threads=1",
]


def sets(*overrides: str) -> list[str]:
    return set_args(*ATARI_QUICK, *overrides)


TINY_TSSM = ("world_model.name=tssm", "world_model.stoch=4", "world_model.classes=4", "world_model.deter=16",
             "world_model.hidden=16")
#: bench switches the preset's csrssm section itself: its sizes under csrssm's names
TINY_S = ("world_model.s_stoch=4", "world_model.s_classes=4", "world_model.s_deter=16", "world_model.s_hidden=16")


def test_a_tiny_atari_run_trains_probes_visualizes_and_benches(tmp_path):
    run = tmp_path / "pong"
    csdream("train", "--preset", "atari100k_pong", "--no-progress", "-o", str(run), *sets(*TINY_TSSM))
    config = yaml.safe_load((run / "config.yaml").read_text())["world_model"]
    assert config["name"] == "tssm" and (config["deter"], config["context"]) == (16, 6)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("wm/kl_dyn" in r for r in rows) and json.loads((run / "run.json").read_text())["status"] == "finished"
    csdream("probe", str(run), "--k", "2", "--episodes", "2", "--episodes-from", "rollout")
    (probe,) = (run / "probe").glob("r2_*.json")
    result = json.loads(probe.read_text())["results"][0]
    assert math.isfinite(result["s_r2"]) and result.get("c_r2") is None  # no task-irrelevant latent
    csdream("visualize", str(run), "--length", "12", "--timesteps", "0,5,10")
    (meta,) = (run / "visualize").glob("*.json")
    assert len(json.loads(meta.read_text())["rows"]) == 3  # truth, joint, imagined: no decomposition
    bench = csdream("bench", "--preset", "atari100k_pong", "--world-model", "tssm", "--iters", "1", "--warmup", "0",
                    "--env-steps", "0", "--replay-steps", "0", "--compile", "off", "--json", *sets(*TINY_S))
    measured = json.loads(bench.stdout.strip().splitlines()[-1])
    assert measured["world_model"] == "tssm" and measured["updates_per_s"] > 0
