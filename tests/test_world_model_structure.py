"""The CsRSSM's structure as the paper states it (Eq. 3-6, Appendix D.2-D.3), and the RSSM baseline."""

from __future__ import annotations

import gymnasium
import pytest
import torch

from csdream_cli.errors import ConfigError
from csdream_cli.world_models import csrssm, rssm
from csdream_cli.world_models.base import WorldModel
from csdream_cli.world_models.distributions import categorical_kl, kl_balance

ACTIONS = gymnasium.spaces.Box(-1.0, 1.0, (3,))
OBS = (16, 16, 3)
B, T = 2, 8
TINY_SHARED = {"cnn_depth": 4, "mlp_units": 16, "mlp_layers": 1}
TINY_CS = {
    "s_stoch": 4,
    "s_classes": 4,
    "s_deter": 16,
    "s_hidden": 16,
    "c_stoch": 3,
    "c_classes": 5,
    "c_deter": 12,
    "c_hidden": 16,
}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_cs(variant: str = "csdreamer", **kw) -> csrssm.CsRSSMWorldModel:
    torch.manual_seed(0)
    cfg = csrssm.CsRSSMConfig(variant=variant, **TINY_SHARED, **TINY_CS, **kw)
    return csrssm.PLUGIN.factory(cfg, obs_shape=OBS, action_space=ACTIONS)


def make_rssm() -> rssm.RSSMWorldModel:
    torch.manual_seed(0)
    cfg = rssm.RSSMConfig(stoch=4, classes=4, deter=16, hidden=16, **TINY_SHARED)
    return rssm.PLUGIN.factory(cfg, obs_shape=OBS, action_space=ACTIONS)


def make_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    action = torch.rand(B, T, 3, generator=g) * 2 - 1
    action[is_first] = 0
    return {
        "image": torch.randint(0, 256, (B, T, *OBS), dtype=torch.uint8, generator=g),
        "action": action,
        "reward": torch.randn(B, T, generator=g),
        "is_first": is_first,
        "is_terminal": torch.zeros(B, T, dtype=torch.bool),
    }


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# ---------------------------------------------------------------------------------------------


def test_rssm_size_s_matches_the_dreamerv3_parameter_counts():
    """Same architecture as DreamerV3 S (counts identical in NM512 and sheeprl, 6-dim actions)."""
    wm = rssm.factory(rssm.RSSMConfig(), obs_shape=(64, 64, 3), action_space=gymnasium.spaces.Box(-1, 1, (6,)))
    assert count(wm.encoder) == 690_624
    assert count(wm.branch) == 5_778_944
    assert count(wm.decoder) == 6_985_667
    assert count(wm.reward_head) == 1_181_439
    assert count(wm.cont_head) == 1_051_137
    assert count(wm) == 15_687_811


def test_defaults_are_table_1():
    cfg = csrssm.CsRSSMConfig()
    assert (cfg.s_stoch, cfg.s_classes, cfg.s_deter, cfg.s_hidden) == (32, 32, 512, 512)
    assert (cfg.c_stoch, cfg.c_classes, cfg.c_deter, cfg.c_hidden) == (32, 32, 512, 512)
    assert (cfg.beta_dyn_s, cfg.beta_rep_s, cfg.beta_dyn_c, cfg.beta_rep_c) == (0.5, 0.1, 0.5, 0.1)
    assert cfg.lambda_mi == 1.0 and cfg.variant == "csdreamer" and cfg.kl_free == 1.0
    assert csrssm.PLUGIN.name == "csrssm" and rssm.PLUGIN.name == "rssm"
    assert rssm.RSSMConfig().variant == "dreamer"


def test_the_c_branch_never_receives_actions():
    """h^c_t = f(h^c_{t-1}, c_{t-1}): the c GRU's input is the c latent only; h^s gets [s, a]."""
    wm = make_cs()
    assert wm.c_branch.img_in.linear.in_features == 3 * 5
    assert wm.s_branch.img_in.linear.in_features == 4 * 4 + 3
    # one filtering step: h^c_t and p(c_t | h^c_t) do not depend on a_{t-1}; h^s_t does
    state = {k: v.clone() for k, v in wm.initial(B).items()}
    state["stoch"] = torch.softmax(torch.randn(B, 4, 4), -1)
    action = torch.randn(B, 3, requires_grad=True)
    embed = wm.encode(make_batch()["image"][:, 1])
    post = wm.obs_step(state, action, embed, torch.zeros(B, dtype=torch.bool))
    c_prior = wm.c_branch.prior_logits(post["c_deter"])
    grads = torch.autograd.grad([post["c_deter"].sum(), c_prior.sum()], [action], allow_unused=True)[0]
    assert grads is None
    assert torch.autograd.grad(post["deter"].sum(), [action])[0].abs().sum() > 0


@pytest.mark.parametrize("variant", ["no_cd", "csdreamer"])
def test_changing_actions_leaves_the_c_branch_unchanged_without_the_collider(variant):
    """Over a whole sequence, without the collider every c state is action-independent (D.3).
    With the collider, q(c_t | h^c, h^s, o_t) sees h^s (Eq. 3), so actions reach c only there."""
    wm = make_cs(variant)
    batch = make_batch()
    other = batch["action"].flip(0) * -1
    embed = wm.encode(batch["image"])
    torch.manual_seed(1)
    post_a, prior_a = wm.observe(embed, batch["action"], batch["is_first"])
    torch.manual_seed(1)
    post_b, prior_b = wm.observe(embed, other, batch["is_first"])
    c_keys = ["c_deter", "c_stoch", "c_logit"]
    same_c = all(torch.equal(post_a[k], post_b[k]) for k in c_keys) and torch.equal(
        prior_a["c_logit"], prior_b["c_logit"]
    )
    assert not torch.equal(post_a["deter"], post_b["deter"])
    assert same_c == (variant == "no_cd")


@pytest.mark.parametrize("variant", ["csdreamer", "no_cd"])
def test_the_s_posterior_depends_on_c_only_with_the_collider(variant):
    """q(s_t | h^c, h^s, c_t, o_t): a different c_t sample changes the s-posterior; in no_cd
    q(s_t | h^s, o_t) it cannot."""
    wm = make_cs(variant)
    state = wm.initial(B)
    embed = wm.encode(make_batch()["image"][:, 0])
    prev_action = torch.zeros(B, 3)
    not_first = torch.zeros(B, dtype=torch.bool)
    torch.manual_seed(0)
    first = wm.obs_step(state, prev_action, embed, not_first)
    for seed in range(1, 20):
        torch.manual_seed(seed)
        second = wm.obs_step(state, prev_action, embed, not_first)
        if not torch.equal(first["c_stoch"], second["c_stoch"]):
            break
    assert not torch.equal(first["c_stoch"], second["c_stoch"]), "c samples should differ across seeds"
    assert torch.equal(first["c_logit"], second["c_logit"])
    assert torch.equal(first["logit"], second["logit"]) == (variant == "no_cd")


def test_reward_and_continuation_see_only_the_task_relevant_state():
    wm = make_cs()
    batch = make_batch()
    post, _ = wm.observe(wm.encode(batch["image"]), batch["action"], batch["is_first"])
    perturbed = dict(post)
    perturbed["c_deter"] = torch.randn_like(post["c_deter"])
    perturbed["c_stoch"] = torch.roll(post["c_stoch"], 1, -1)
    with torch.no_grad():
        for features in (wm.policy_features(post), wm.policy_features(perturbed)):
            assert features.shape[-1] == 16 + 4 * 4
        r0, r1 = (wm.reward(wm.policy_features(s)).mean() for s in (post, perturbed))
        c0, c1 = (wm.cont(wm.policy_features(s)).mean() for s in (post, perturbed))
        d0, d1 = (wm.decode(wm.decoder_features(s)) for s in (post, perturbed))
    assert torch.equal(r0, r1) and torch.equal(c0, c1)
    assert not torch.equal(d0, d1)  # the decoder p(o | h^s, s, h^c, c) does see c


def test_decoder_features_can_zero_either_branch():
    wm = make_cs()
    state = {k: v.clone() for k, v in wm.initial(B).items()}
    full = wm.decoder_features(state)
    assert full.shape == (B, (16 + 16) + (12 + 15))
    no_s = wm.decoder_features(state, zero_s=True)
    no_c = wm.decoder_features(state, zero_c=True)
    assert torch.equal(no_s[:, :32], torch.zeros(B, 32)) and torch.equal(no_s[:, 32:], full[:, 32:])
    assert torch.equal(no_c[:, 32:], torch.zeros(B, 27)) and torch.equal(no_c[:, :32], full[:, :32])
    assert torch.equal(wm.task_irrelevant_features(state), full[:, 32:])
    assert wm.decode(full).shape == (B, *OBS)


@pytest.mark.parametrize("estimator", ["c_hidden", "own_trunk"])
def test_mi_gradient_through_q_xi_reaches_only_xi(estimator):
    """L_MI = KL[q_phi(s | c, h, o) || q_xi(s | sg(h^c, h^s, e))] (Eq. 5, D.2), for both readings of D.2."""
    wm = make_cs(mi_estimator=estimator)
    batch = make_batch()
    embed = wm.encode(batch["image"])
    post, _, hidden = wm.observe_with_hidden(embed, batch["action"], batch["is_first"])
    q_input = wm.variational_input(post, hidden, embed)
    cfg = wm.config
    assert q_input.shape[-1] == (cfg.c_hidden if estimator == "c_hidden" else cfg.c_deter + cfg.s_deter + wm.embed_size)
    # the q_xi side alone (q_phi held fixed)
    categorical_kl(post["logit"].detach(), wm.variational_logits(q_input)).mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in wm.variational_estimator.parameters())
    reached = [n for n, p in wm.named_parameters() if p.grad is not None and not n.startswith("variational_estimator")]
    assert reached == []
    # the full bound also trains phi through q_phi(s | ...) -- including the encoder and GRUs
    wm.zero_grad(set_to_none=True)
    wm.mi_upper_bound(post["logit"], q_input).mean().backward()
    assert wm.s_branch.obs_stats.weight.grad.abs().sum() > 0
    assert wm.encoder.convs[0].weight.grad.abs().sum() > 0
    assert all(p.grad.abs().sum() > 0 for p in wm.variational_estimator.parameters())


def test_q_xi_with_its_own_trunk_has_its_own_hidden_layer_and_the_default_reads_the_c_posterior():
    shared, own = make_cs(), make_cs(mi_estimator="own_trunk")
    assert isinstance(shared.variational_estimator, torch.nn.Linear)
    cfg = own.config
    extra = count(own) - count(shared)
    assert extra == (cfg.c_deter + cfg.s_deter + own.embed_size) * cfg.c_hidden + 2 * cfg.c_hidden  # Linear + LayerNorm
    loss, metrics, _ = own.loss(make_batch())
    assert metrics["wm/mi_upper_bound"] > 0 and torch.isfinite(loss)


@pytest.mark.parametrize(("variant", "lam"), [("csdreamer", 0.0), ("no_mi", 1.0), ("no_cd", 1.0)])
def test_variants_without_the_bound_have_no_q_xi(variant, lam):
    wm = make_cs(variant, lambda_mi=lam)
    assert wm.variational_estimator is None
    assert not any("variational" in name for name, _ in wm.named_parameters())
    _, metrics, _ = wm.loss(make_batch())
    assert "wm/mi_upper_bound" not in metrics
    assert count(wm) == count(make_cs(variant, lambda_mi=1.0)) - (variant == "csdreamer") * (16 * 16 + 16)


def test_csdreamer_loss_is_elbo_plus_lambda_mi():
    lam = 2.5
    wm = make_cs(lambda_mi=lam)
    loss, metrics, post = wm.loss(make_batch())
    assert metrics["wm/mi_upper_bound"] > 0
    expected = (
        0.5 * metrics["wm/kl_dyn_s"]
        + 0.1 * metrics["wm/kl_rep_s"]
        + 0.5 * metrics["wm/kl_dyn_c"]
        + 0.1 * metrics["wm/kl_rep_c"]
        + lam * metrics["wm/mi_upper_bound"]
        + metrics["wm/image"]
        + metrics["wm/reward"]
        + metrics["wm/cont"]
    )
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    assert all(metrics[k] >= 1.0 for k in ("wm/kl_dyn_s", "wm/kl_rep_s", "wm/kl_dyn_c", "wm/kl_rep_c"))
    assert not any(v.requires_grad for v in post.values())
    assert post["deter"].shape == (B, T, 16) and post["c_stoch"].shape == (B, T, 3, 5)


@pytest.mark.parametrize("make", [make_rssm, make_cs])
def test_is_first_resets_to_the_learned_initial_state(make):
    wm: WorldModel = make()
    batch = make_batch()
    batch["is_first"][:, 3] = True
    embed = wm.encode(batch["image"])
    post, _ = wm.observe(embed, batch["action"], batch["is_first"])
    fresh, _ = wm.observe(embed[:, 3:], batch["action"][:, 3:], batch["is_first"][:, 3:])
    # the first deterministic state after a reset only depends on the initial state
    assert torch.allclose(post["deter"][:, 3], fresh["deter"][:, 0])
    initial = wm.initial(1)
    assert torch.allclose(initial["deter"], torch.tanh(wm.policy_branch.initial_deter)[None])
    assert torch.equal(initial["stoch"].argmax(-1), wm.policy_branch.prior_logits(initial["deter"]).argmax(-1))


@pytest.mark.parametrize("make", [make_rssm, make_cs])
def test_resets_applied_at_every_step_as_on_a_gpu_change_nothing_where_no_episode_starts(make, monkeypatch):
    from csdream_cli.world_models import branch

    wm: WorldModel = make()
    batch = make_batch()
    batch["is_first"][0, 5] = True  # one sequence starts an episode mid-way; the other steps reset nothing
    embed = wm.encode(batch["image"])
    torch.manual_seed(3)
    skipped, skipped_prior = wm.observe(embed, batch["action"], batch["is_first"])
    monkeypatch.setattr(branch, "host_reads_are_free", lambda device: False)  # no host read of the flags
    torch.manual_seed(3)
    applied, applied_prior = wm.observe(embed, batch["action"], batch["is_first"])
    for key in skipped:
        assert torch.equal(skipped[key], applied[key]), key
    assert torch.equal(skipped_prior["logit"], applied_prior["logit"])


@pytest.mark.parametrize("make", [make_rssm, make_cs])
def test_imagination_steps_only_the_task_relevant_branch(make):
    wm: WorldModel = make()
    state = wm.initial(B)
    step = wm.imagine_step(state, torch.zeros(B, 3))
    assert set(step) == {"deter", "stoch", "logit"}
    assert step["deter"].shape == (B, 16) and step["stoch"].shape == (B, 4, 4)
    assert wm.policy_feature_size == 16 + 16


def test_rssm_has_no_task_irrelevant_features():
    wm = make_rssm()
    state = wm.initial(B)
    assert wm.task_irrelevant_features(state) is None
    assert torch.equal(wm.decoder_features(state, zero_c=True), wm.policy_features(state))
    loss, metrics, _ = wm.loss(make_batch())
    assert torch.isfinite(loss) and {"wm/kl_dyn", "wm/kl_rep", "wm/image", "wm/reward", "wm/cont"} <= set(metrics)


@pytest.mark.parametrize("shape", [(48, 48, 3), (8, 8, 3), (32, 16, 3), (64, 64)])
def test_unsupported_image_sizes_are_config_errors(shape):
    with pytest.raises(ConfigError, match="image size|not an image") as info:
        rssm.factory(rssm.RSSMConfig(), obs_shape=shape, action_space=ACTIONS)
    assert "x".join(str(s) for s in shape[:2]) in str(info.value) or str(tuple(shape)) in str(info.value)


def test_supported_image_sizes_and_spaces():
    for side in (16, 32, 128):
        wm = csrssm.factory(
            csrssm.CsRSSMConfig(**TINY_SHARED, **TINY_CS),
            obs_shape=(side, side, 1),
            action_space=gymnasium.spaces.Discrete(4),
        )
        assert wm.encode(torch.zeros(2, side, side, 1, dtype=torch.uint8)).shape == (2, 4 * 4 * 4 * side // 8)
        assert wm.action_size == 4 and wm.discrete_actions
    with pytest.raises(ConfigError, match="action space"):
        rssm.factory(rssm.RSSMConfig(), obs_shape=OBS, action_space=gymnasium.spaces.MultiBinary(3))


@pytest.mark.parametrize("make", [make_cs, make_rssm], ids=["csrssm", "rssm"])
def test_encoder_and_decoder_passes_in_chunks_of_frames_change_no_value_or_gradient(make):
    """``cnn_chunk_frames`` only bounds buffer sizes: the CNNs see each frame independently.
    The decoder's first layer (a matmul, not a convolution) runs over all frames at once."""
    batch = make_batch()
    results = []
    for chunk in (0, 5):  # 16 frames: one pass, or chunks of 5, 5, 5, 1
        model = make()
        model.config.cnn_chunk_frames = chunk
        passes: list[int] = []
        projections: list[int] = []

        def frames_into(seen: list[int]):
            return lambda m, args, out: seen.append(args[0].shape[0])

        model.encoder.register_forward_hook(frames_into(passes))
        model.decoder.convs[0].register_forward_hook(frames_into(passes))
        model.decoder.linear.register_forward_hook(frames_into(projections))
        torch.manual_seed(1)
        loss, metrics, _ = model.loss(batch)
        loss.backward()
        assert passes == ([B * T] * 2 if chunk == 0 else [5, 5, 5, 1] * 2)
        assert projections == [B * T]
        results.append((metrics, {n: p.grad for n, p in model.named_parameters() if p.grad is not None}))
    (m0, g0), (m1, g1) = results
    for name in m0:
        torch.testing.assert_close(m1[name], m0[name], rtol=1e-5, atol=1e-6, msg=name)
    assert g0.keys() == g1.keys()
    for name in g0:
        torch.testing.assert_close(g1[name], g0[name], rtol=1e-5, atol=1e-6, msg=name)


def filtering_objective(wm: WorldModel, post: dict, prior: dict) -> torch.Tensor:
    """A scalar that reaches every branch's history, posterior and prior: both KL terms of each
    branch plus the features the heads read."""
    total = kl_balance(post["logit"], prior["logit"], 1.0)[0].mean() + wm.policy_features(post).square().mean()
    if "c_logit" in post:
        total = total + kl_balance(post["c_logit"], prior["c_logit"], 1.0)[1].mean()
        total = total + wm.task_irrelevant_features(post).square().mean()
    return total


@pytest.mark.parametrize("make", [make_rssm, make_cs, lambda: make_cs("no_cd")], ids=["rssm", "csrssm", "no_cd"])
def test_observe_filters_like_a_loop_of_obs_steps_with_the_same_samples_and_gradients(make):
    batch = make_batch()
    batch["is_first"][1, 4] = True  # a reset mid-sequence
    results = []
    for stepwise in (False, True):
        wm: WorldModel = make()
        embed = wm.encode(batch["image"])
        torch.manual_seed(5)
        if stepwise:
            state, posts = wm.initial(B), []
            for t in range(T):
                state = wm.obs_step(state, batch["action"][:, t], embed[:, t], batch["is_first"][:, t])
                posts.append(state)
            post = {key: torch.stack([p[key] for p in posts], 1) for key in posts[0]}
            prior = {key: post[key] for key in ("deter", "c_deter") if key in post}
            prior["logit"] = wm.policy_branch.prior_logits(post["deter"])
            if "c_deter" in post:
                prior["c_logit"] = wm.c_branch.prior_logits(post["c_deter"])
        else:
            post, prior = wm.observe(embed, batch["action"], batch["is_first"])
        rng = torch.get_rng_state()
        filtering_objective(wm, post, prior).backward()
        grads = {name: p.grad for name, p in wm.named_parameters() if p.grad is not None}
        results.append((post, prior, rng, grads))
    (post, prior, rng, grads), (step_post, step_prior, step_rng, step_grads) = results
    assert torch.equal(rng, step_rng)  # each step drew its noise in the order obs_step draws it
    assert post.keys() == step_post.keys() and prior.keys() == step_prior.keys()
    for key in post:
        torch.testing.assert_close(post[key], step_post[key], rtol=1e-5, atol=1e-6, msg=key)
    for key in ("stoch", "c_stoch"):
        if key in post:
            assert torch.equal(post[key].detach().round(), step_post[key].detach().round()), key  # same samples
    for key in prior:
        torch.testing.assert_close(prior[key], step_prior[key], rtol=1e-5, atol=1e-6, msg=key)
    assert grads.keys() == step_grads.keys() and any(name.startswith("encoder.") for name in grads)
    for name in grads:
        torch.testing.assert_close(grads[name], step_grads[name], rtol=1e-4, atol=1e-6, msg=name)


@pytest.mark.parametrize("variant", ["csdreamer", "no_cd"])
def test_the_hidden_features_observe_returns_are_those_each_c_posterior_was_read_from(variant):
    wm = make_cs(variant)
    batch = make_batch()
    with torch.no_grad():
        embed = wm.encode(batch["image"])
        torch.manual_seed(5)
        post, prior, hidden = wm.observe_with_hidden(embed, batch["action"], batch["is_first"])
        assert hidden.shape == (B, T, TINY_CS["c_hidden"])
        logit, _ = wm.c_branch._distribution(wm.c_branch.obs_stats, hidden)
        torch.manual_seed(5)
        plain_post, plain_prior = wm.observe(embed, batch["action"], batch["is_first"])
    torch.testing.assert_close(logit, post["c_logit"], rtol=1e-5, atol=1e-6)
    for key in post:  # observe is observe_with_hidden without the hidden features
        assert torch.equal(post[key], plain_post[key]), key
    for key in prior:
        assert torch.equal(prior[key], plain_prior[key]), key


def test_a_world_models_factory_builds_it_from_its_config():
    cfg = csrssm.CsRSSMConfig(**TINY_SHARED, **TINY_CS)
    wm = csrssm.CsRSSMWorldModel.factory(cfg, obs_shape=OBS, action_space=ACTIONS)
    assert type(wm) is csrssm.CsRSSMWorldModel and wm.config is cfg
    assert wm.obs_shape == OBS and wm.action_size == 3
    assert csrssm.factory == csrssm.CsRSSMWorldModel.factory and rssm.factory == rssm.RSSMWorldModel.factory
    # the plugins' factories import these (test_torch_free_config.py)
    assert csrssm.PLUGIN.factory.load() is csrssm.factory and rssm.PLUGIN.factory.load() is rssm.factory
