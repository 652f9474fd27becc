"""The world-model interface (v2) as a plugin author relies on it: the agent trains a model's
auxiliary parameter groups with their own optimisers, rolls out whatever imagination state the
model defines, and refuses a model that leaves part of the interface out by naming what is missing.

The two models here are test-only: ``AdversarialHeadRSSM`` has TIA's reward dissociation on its
own latent (a head trained to its optimum in an inner loop, whose loss the model then ascends
through the frozen head); ``DriftingRSSM`` carries a second, action-free part in its imagination
state with noise of its own, as Iso-Dream's action-free branch is imagined.
"""

from __future__ import annotations

import contextlib
import io
import math

import numpy as np
import pytest
import torch
from agent_checks import train_step_tensors_without_host_sync
from test_agent import AGENT, B, T, make_agent, make_batch, same, snapshot
from tiny_models import BOX, OBS, RSSM_SIZES, TINY, tiny_world_model
from torch import Tensor, nn

from csdream_cli.agent import Agent, AgentConfig
from csdream_cli.agent.optimizers import frozen_parameters
from csdream_cli.errors import PluginError
from csdream_cli.world_models import rssm
from csdream_cli.world_models.base import (
    TERMINAL_KEY,
    AuxiliaryUpdate,
    Batch,
    Noise,
    State,
    WorldModel,
    flatten_batch,
    imagination_state,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class AdversarialHeadRSSM(rssm.RSSMWorldModel):
    """The RSSM plus a head that predicts the reward from the policy features. The head is an
    auxiliary group: after each main update its own Adam takes ``iterations`` steps on the
    detached posterior features; the main loss subtracts ``weight`` times the head's error, so
    the model learns features the head cannot read the reward from."""

    iterations = 4
    weight = 0.5
    #: make the head's loss non-finite (to test that its steps are skipped)
    poison = False

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.adversary = nn.Linear(self.policy_feature_size, 1)

    def adversary_error(self, features: Tensor, reward: Tensor) -> Tensor:
        return (self.adversary(features).squeeze(-1) - reward).square()

    def loss_terms(self, batch: Batch):
        post, terms, metrics = super().loss_terms(batch)
        terms["wm/adversary"] = (-self.weight, self.adversary_error(self.policy_features(post), batch["reward"]))
        return post, terms, metrics

    def auxiliary_updates(self) -> tuple[AuxiliaryUpdate, ...]:
        return (AuxiliaryUpdate("adversary", tuple(self.adversary.parameters()), self.adversary_loss, lr=0.05,
                                iterations=self.iterations, when="after"),)

    def adversary_loss(self, batch: Batch, post: State | None) -> tuple[Tensor, dict[str, Tensor]]:
        assert post is not None
        error = self.adversary_error(self.policy_features(post).detach(), batch["reward"]).mean()
        if self.poison:
            error = error * math.nan
        return error, {"bias": self.adversary.bias.detach().reshape(())}


class DriftingRSSM(rssm.RSSMWorldModel):
    """The RSSM whose imagination state also holds ``drift``, a random walk that reads no action,
    with a noise tensor of its own, and ``clock``, the number of imagined steps so far."""

    #: record the keys and the clock of every state imagine_step gets (eager runs only: a host read)
    record = True

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.seen: list[tuple[set[str], float]] = []

    def imagination_start(self, post: State, batch: Batch) -> State:
        start = super().imagination_start(post, batch)
        start["drift"] = torch.zeros_like(start[TERMINAL_KEY], dtype=torch.float32)
        start["clock"] = torch.zeros_like(start["drift"])
        return start

    def imagination_noise(self, batch_size: int, device: torch.device | str) -> Noise:
        return super().imagination_noise(batch_size, device), torch.randn(batch_size, device=device)

    def imagine_step(self, state: State, action: Tensor, noise: Noise | None = None) -> State:
        latent_noise, drift_noise = noise if noise is not None else self.imagination_noise(action.shape[0], action.device)
        if self.record:
            self.seen.append((set(state), float(state["clock"][0])))
        out = super().imagine_step(state, action, latent_noise)
        out.update(drift=state["drift"] + drift_noise, clock=state["clock"] + 1)
        return out


def build(cls: type[rssm.RSSMWorldModel]) -> rssm.RSSMWorldModel:
    torch.manual_seed(0)
    return cls.factory(rssm.RSSMConfig(**{**RSSM_SIZES, **TINY}), obs_shape=OBS, action_space=BOX)


def adversarial_agent(cfg: AgentConfig = AGENT) -> Agent:
    return Agent(build(AdversarialHeadRSSM), cfg, BOX, "cpu")


# --------------------------------------------------------------------------- auxiliary updates


def test_an_auxiliary_group_is_trained_by_its_own_adam_and_never_by_the_main_optimiser():
    agent = adversarial_agent()
    wm = agent.world_model
    head = list(wm.adversary.parameters())
    main = agent.wm_optimizer.param_groups[0]["params"]
    assert not {id(p) for p in head} & {id(p) for p in main}
    assert {id(p) for p in main} | {id(p) for p in head} == {id(p) for p in wm.parameters()}
    (group,) = agent.auxiliary
    assert group.optimizer.param_groups[0]["params"] == head and group.optimizer.param_groups[0]["lr"] == 0.05
    accumulated = []
    for p in head:
        p.register_post_accumulate_grad_hook(lambda p: accumulated.append(p))
    head_before = snapshot(wm.adversary)
    model_before = [p.detach().clone() for p in main]

    metrics = agent.train_step(make_batch())

    # the inner loop's gradients only: none reached the head from the main loss, which passes through it frozen
    assert len(accumulated) == AdversarialHeadRSSM.iterations * len(head)
    assert all(int(group.optimizer.state[p]["step"]) == AdversarialHeadRSSM.iterations for p in head)
    assert not any(p in agent.wm_optimizer.state for p in head)
    assert not same(head_before, snapshot(wm.adversary)) and not same(model_before, [p.detach() for p in main])
    assert all(p.grad is None and p.requires_grad for p in wm.parameters())
    assert {"wm/adversary", "wm_adversary/loss", "wm_adversary/bias", "wm_adversary/grad_norm"} <= metrics.keys()
    assert metrics["skipped_update"] == 0.0 and all(math.isfinite(v) for v in metrics.values())
    assert agent.counters["wm_adversary_updates"] == 1 and agent.counters["wm_adversary_skipped"] == 0


def test_the_inner_loop_takes_the_head_towards_its_optimum_on_the_detached_posterior():
    agent = adversarial_agent()
    wm, (group,) = agent.world_model, agent.auxiliary
    batch = make_batch()
    with torch.no_grad():
        _, _, post = wm.loss(batch)
    before = wm.adversary_loss(batch, post)[0].item()
    metrics = group.run(batch, post, contextlib.nullcontext)
    after = wm.adversary_loss(batch, post)[0].item()
    assert after < metrics["wm_adversary/loss"].item() < before  # the mean over the steps lies between
    assert all(p.grad is None for p in wm.parameters())


def test_the_main_loss_ascends_the_heads_error_through_the_frozen_head():
    batch = make_batch()
    gradients = {}
    for weight in (0.5, 0.0):
        wm = build(AdversarialHeadRSSM)
        wm.weight = weight
        with frozen_parameters(wm.adversary.parameters()):
            loss, metrics, _ = wm.loss(batch)
            loss.backward()
        assert all(p.grad is None for p in wm.adversary.parameters())
        expected = (0.5 * metrics["wm/kl_dyn"] + 0.1 * metrics["wm/kl_rep"] + metrics["wm/image"]
                    + metrics["wm/reward"] + metrics["wm/cont"] - weight * metrics["wm/adversary"])
        assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
        gradients[weight] = wm.branch.obs_out.embed_weight.grad.clone()
    assert not torch.equal(gradients[0.5], gradients[0.0])  # the adversarial term reaches the model


def test_a_nonfinite_auxiliary_loss_skips_its_own_steps_and_is_named():
    agent = adversarial_agent()
    agent.train_step(make_batch(seed=1))
    wm, (group,) = agent.world_model, agent.auxiliary
    head_before = snapshot(wm.adversary)
    adam_before = {k: v.clone() for p in wm.adversary.parameters() for k, v in group.optimizer.state[p].items()}
    model_before = snapshot(wm.branch)
    wm.poison = True
    metrics = agent.train_step(make_batch())
    assert metrics["nonfinite"] == "wm_adversary/loss" and metrics["skipped_update"] == 1.0
    assert same(head_before, snapshot(wm.adversary))
    adam_after = {k: v for p in wm.adversary.parameters() for k, v in group.optimizer.state[p].items()}
    assert all(torch.equal(adam_before[k], adam_after[k]) for k in adam_before)
    assert not same(model_before, snapshot(wm.branch))  # the main update went ahead
    assert agent.counters["wm_adversary_skipped"] == 1 and agent.counters["wm_updates"] == 2


def test_a_checkpoint_carries_the_auxiliary_optimiser_state():
    agent = adversarial_agent()
    agent.train_step(make_batch())
    buffer = io.BytesIO()
    torch.save(agent.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    assert set(state["wm_auxiliary_optimizers"]) == {"adversary"}
    other = adversarial_agent()
    other.load_state_dict(state)
    assert other.counters == agent.counters
    torch.manual_seed(5)
    expected = agent.train_step(make_batch(seed=1))
    torch.manual_seed(5)
    assert other.train_step(make_batch(seed=1)) == expected
    assert "wm_auxiliary_optimizers" not in make_agent().state_dict()  # models without groups save as before


def test_auxiliary_updates_that_cannot_be_trained_are_plugin_errors():
    wm = build(AdversarialHeadRSSM)
    head = tuple(wm.adversary.parameters())
    with pytest.raises(PluginError, match="auxiliary update 'Head' .*lower-case"):
        AuxiliaryUpdate("Head", head, wm.adversary_loss, lr=0.1)
    with pytest.raises(PluginError, match="iterations must be at least 1"):
        AuxiliaryUpdate("head", head, wm.adversary_loss, lr=0.1, iterations=0)
    for updates, message in (
        ((AuxiliaryUpdate("a", head, wm.adversary_loss, lr=0.1), AuxiliaryUpdate("b", head[:1], wm.adversary_loss, lr=0.1)),
         "'a' and 'b' share a parameter"),
        ((AuxiliaryUpdate("a", (nn.Parameter(torch.zeros(1)),), wm.adversary_loss, lr=0.1),),
         "not the world model's"),
    ):
        wm.auxiliary_updates = lambda updates=updates: updates
        with pytest.raises(PluginError, match=message):
            Agent(wm, AGENT, BOX, "cpu")


def test_a_train_step_with_an_auxiliary_group_makes_no_host_sync(monkeypatch):
    assert "wm_adversary/loss" in train_step_tensors_without_host_sync(adversarial_agent(), make_batch(), monkeypatch)


def test_a_captured_train_step_trains_the_auxiliary_group_exactly_like_the_eager_one(monkeypatch, assume_cpu):
    import dataclasses

    from test_cuda_graph import install_emulated_capture

    from csdream_cli import hardware
    from csdream_cli.agent import cuda_graph
    from csdream_cli.world_models import branch

    monkeypatch.setattr(branch, "host_reads_are_free", lambda device: False)
    assume_cpu(dataclasses.replace(hardware.probe(), onednn=False))
    batches = [make_batch(seed=seed) for seed in range(4)]
    eager = adversarial_agent()
    torch.manual_seed(7)
    eager_metrics = [eager.train_step(b) for b in batches]
    install_emulated_capture(monkeypatch)
    graphed = adversarial_agent()
    graphed._graphed_step = cuda_graph.CapturedTrainStep(graphed._train_step_tensors, warmup=1)
    torch.manual_seed(7)
    graphed_metrics = [graphed.train_step(b) for b in batches]
    assert graphed.cuda_graph_captured and graphed.counters == eager.counters
    for got, want in zip(graphed_metrics, eager_metrics):
        assert got == pytest.approx(want, rel=1e-6, abs=1e-7)
    for (name, x), (_, y) in zip(graphed.world_model.state_dict().items(), eager.world_model.state_dict().items()):
        torch.testing.assert_close(x, y, rtol=1e-6, atol=1e-7, msg=name)


# --------------------------------------------------------------------------- imagination


def test_the_agent_rolls_out_the_imagination_state_the_model_defines():
    wm = build(DriftingRSSM)
    agent = Agent(wm, AGENT, BOX, "cpu")
    metrics, start = agent.train_world_model(make_batch())
    assert set(start) == {"deter", "stoch", "drift", "clock", TERMINAL_KEY} and start["clock"].shape == (B * T,)
    behaviour = agent.train_behavior(start)
    assert behaviour["skipped_update"] == 0.0 and math.isfinite(behaviour["actor/loss"])
    # every step got the model's own keys (never is_terminal), the clock counting the steps
    assert [clock for _, clock in wm.seen] == [float(t) for t in range(AGENT.horizon)]
    assert all(keys >= {"deter", "stoch", "drift", "clock"} and TERMINAL_KEY not in keys for keys, _ in wm.seen)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_compiled_steps_roll_out_a_model_defined_state_with_tuple_noise_like_eager(monkeypatch):
    from csdream_cli.agent import compile as compile_module

    monkeypatch.setattr(compile_module, "STEP_BACKEND", "aot_eager")
    results = []
    for mode in ("off", "steps"):
        wm = build(DriftingRSSM)
        wm.record = False
        agent = Agent(wm, AgentConfig(**{**AGENT.model_dump(), "compile": mode}), BOX, "cpu")
        torch.manual_seed(3)
        results.append((agent.train_step(make_batch()), torch.get_rng_state()))
    (eager, eager_rng), (compiled, compiled_rng) = results
    assert torch.equal(eager_rng, compiled_rng)  # the compiled step drew none of its (tuple) noise itself
    for key in ("actor/loss", "critic/loss", "return/mean", "imag/reward"):
        assert compiled[key] == pytest.approx(eager[key], rel=1e-4, abs=1e-5), key


@pytest.mark.parametrize("kind", ["csrssm", "rssm"])
def test_imagination_starts_are_the_posterior_steps_in_batch_then_time_order(kind):
    wm = tiny_world_model(kind)
    batch = make_batch()
    batch["is_terminal"][0, 3] = True
    with torch.no_grad():
        _, _, post = wm.loss(batch)
    start = wm.imagination_start(post, batch)
    assert set(start) == {"deter", "stoch", TERMINAL_KEY}  # the policy branch only
    assert torch.equal(start["deter"][1 * T + 5], post["deter"][1, 5])
    assert start[TERMINAL_KEY].nonzero().flatten().tolist() == [3, 1 * T + T - 1]  # make_batch ends sequence 1
    default = WorldModel.imagination_start(wm, post, batch)  # the interface's default: every key
    assert set(default) == set(post) | {TERMINAL_KEY}
    assert all(torch.equal(default[k], flatten_batch(post[k])) for k in post)
    assert set(imagination_state(default)) == set(post)


# --------------------------------------------------------------------------- analysis and errors


@pytest.mark.parametrize("kind, rows", [("csrssm", ["truth", "joint", "c_only", "s_only", "imagined"]),
                                        ("rssm", ["truth", "joint", "imagined"])])
def test_visualize_reads_its_rows_from_the_interface(kind, rows):
    from csdream_cli.analysis.visualize import reconstruction_rows

    wm = tiny_world_model(kind)
    batch = make_batch(action_size=2)
    image, action = batch["image"][0].numpy(), batch["action"][0].numpy()
    out = reconstruction_rows(wm, image, action, context=3)
    assert list(out) == rows and all(v.shape == (T, *OBS) and v.dtype == np.uint8 for v in out.values())
    # the imagined row starts from the posterior: its first steps decode as the task-relevant reconstruction
    reference = out["s_only"] if kind == "csrssm" else out["joint"]
    assert np.abs(out["imagined"][:3].astype(int) - reference[:3]).max() <= 1


def test_a_model_that_leaves_out_part_of_the_interface_is_a_plugin_error_naming_it():
    class VersionOneModel(WorldModel):
        """A model written for the first interface: img_step and policy_branch, no v2 imagination."""

        def initial(self, batch_size):
            raise NotImplementedError

        def img_step(self, state, action, noise=None):
            raise NotImplementedError

    with pytest.raises(PluginError, match=r"VersionOneModel does not implement .*imagination_noise, imagine_step.*"
                                          r"interface v2 replaced policy_branch and img_step") as info:
        VersionOneModel.factory(rssm.RSSMConfig(), obs_shape=OBS, action_space=BOX)
    assert "\n" not in str(info.value) and "initial" not in str(info.value).split("implement")[1].split("of the")[0]


# --------------------------------------------------------------------------- gradient-clip groups

class TwoGroupRSSM(rssm.RSSMWorldModel):
    """rssm whose encoder is one clip group and everything else another."""

    def gradient_clip_groups(self):
        encoder = set(map(id, self.encoder.parameters()))
        return (("encoder", list(self.encoder.parameters())),
                ("rest", [p for p in self.parameters() if id(p) not in encoder]))


def test_each_clip_group_is_clipped_to_its_own_norm_and_the_report_names_them():
    from csdream_cli.agent.optimizers import optimize

    big, small = nn.Parameter(torch.zeros(3)), nn.Parameter(torch.zeros(2))
    loss = (big * torch.tensor([300.0, 400.0, 0.0])).sum() + (small * torch.tensor([0.3, 0.4])).sum()
    sgd = torch.optim.SGD([big, small], lr=1.0)  # the step is minus the clipped gradient
    metrics = optimize("wm", loss, torch.tensor(True), sgd, [big, small], 1.0, [("big", [big]), ("small", [small])])
    torch.testing.assert_close(big.detach(), torch.tensor([-0.6, -0.8, 0.0]))  # 500 clipped to 1
    torch.testing.assert_close(small.detach(), torch.tensor([-0.3, -0.4]))  # 0.5 < 1: untouched by the big one
    assert metrics["wm/grad_norm_big"].item() == pytest.approx(500.0)
    assert metrics["wm/grad_norm_small"].item() == pytest.approx(0.5)
    assert metrics["wm/grad_norm"].item() == pytest.approx(math.hypot(500.0, 0.5))


def test_a_model_with_clip_groups_trains_and_reports_each_groups_norm():
    agent = Agent(build(TwoGroupRSSM), AGENT, BOX, "cpu")
    metrics = agent.train_step(make_batch())
    assert metrics["skipped_update"] == 0.0
    assert math.hypot(metrics["wm/grad_norm_encoder"], metrics["wm/grad_norm_rest"]) == pytest.approx(
        metrics["wm/grad_norm"], rel=1e-5)


@pytest.mark.parametrize("groups, message", [
    (lambda wm: [("all", list(wm.parameters())[1:])], "leave 1 of its main parameters out"),
    (lambda wm: [("a", list(wm.parameters())), ("b", list(wm.parameters())[:1])], "'a' and 'b' share a parameter"),
    (lambda wm: [("a", list(wm.parameters())), ("a", [])], "unique name"),
    (lambda wm: [("Bad name", list(wm.parameters()))], "unique name"),
    (lambda wm: [("a", [*wm.parameters(), nn.Parameter(torch.zeros(1))])], "outside the world model's main update"),
])
def test_clip_groups_that_do_not_partition_the_main_parameters_are_a_plugin_error(groups, message, monkeypatch):
    wm = build(rssm.RSSMWorldModel)
    monkeypatch.setattr(wm, "gradient_clip_groups", lambda: groups(wm))
    with pytest.raises(PluginError, match=message):
        Agent(wm, AGENT, BOX, "cpu")
