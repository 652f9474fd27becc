"""DreamerV3's distributions: symlog, two-hot, discrete latents, and the KL balancing of Eq. (10)."""

from __future__ import annotations

import math

import pytest
import torch

from csdream_cli.world_models.distributions import (
    Bernoulli,
    TwoHot,
    categorical_kl,
    kl_balance,
    mode_one_hot,
    sample_one_hot,
    straight_through,
    symexp,
    symlog,
    symlog_bins,
    two_hot,
    unimix_logits,
)


def test_symexp_inverts_symlog():
    x = torch.tensor([-1e6, -1234.5, -3.0, -1e-4, 0.0, 1e-4, 0.5, 7.0, 1e5], dtype=torch.float64)
    assert torch.allclose(symexp(symlog(x)), x, rtol=1e-12, atol=0)
    assert symlog(torch.tensor(math.e - 1)).item() == pytest.approx(1.0)


def test_two_hot_encode_then_mean_decode_recovers_the_value():
    bins = symlog_bins(255, torch.device("cpu"))
    assert bins[0].item() == -20.0 and bins[-1].item() == 20.0 and bins.numel() == 255
    values = torch.tensor([-5000.0, -12.3, -1.0, 0.0, 0.37, 1.0, 3.14159, 250.0, 1e6])
    target = two_hot(symlog(values), bins)
    assert torch.allclose(target.sum(-1), torch.ones(len(values)))
    assert ((target > 0).sum(-1) <= 2).all()
    decoded = symexp((target * bins).sum(-1))
    assert torch.allclose(decoded, values, rtol=1e-4, atol=1e-6)
    # the same through the distribution object: logits = log(two-hot target)
    assert torch.allclose(TwoHot(torch.log(target)).mean(), values, rtol=1e-4, atol=1e-6)


def test_two_hot_log_prob_is_cross_entropy_against_the_two_hot_target():
    torch.manual_seed(0)
    logits = torch.randn(6, 255)
    values = torch.tensor([-30.0, -0.2, 0.0, 0.7, 11.0, 4e9])  # 4e9 is beyond symexp(20): edge bin
    dist = TwoHot(logits)
    target = two_hot(symlog(values), dist.bins)
    expected = (target * torch.log_softmax(logits, -1)).sum(-1)
    assert torch.allclose(dist.log_prob(values), expected, atol=1e-5)
    assert target[-1, -1].item() == 1.0


def test_zero_logits_predict_zero():
    assert TwoHot(torch.zeros(3, 255)).mean().abs().max().item() < 1e-5


def test_unimix_puts_one_percent_uniform_mass_into_every_class():
    logits = torch.tensor([[50.0, 0.0, -50.0, 0.0]])
    mixed = unimix_logits(logits, 0.01)
    probs = mixed.exp()
    assert torch.allclose(probs.sum(-1), torch.ones(1))
    assert probs.min().item() >= 0.01 / 4 - 1e-7
    assert probs[0, 0].item() == pytest.approx(0.99 + 0.0025, abs=1e-6)


def test_straight_through_sample_is_one_hot_with_the_gradient_of_the_probabilities():
    torch.manual_seed(0)
    logits = torch.randn(5, 3, 4, requires_grad=True)
    sample = straight_through(torch.softmax(logits, -1))
    assert torch.allclose(sample.detach().sum(-1), torch.ones(5, 3))
    assert torch.allclose(sample.detach(), sample.detach().round())  # one-hot up to float rounding
    weights = torch.randn(5, 3, 4)
    (sample * weights).sum().backward()
    probs_logits = logits.detach().clone().requires_grad_(True)
    (torch.softmax(probs_logits, -1) * weights).sum().backward()
    assert torch.allclose(logits.grad, probs_logits.grad)


def test_samples_follow_the_categorical_probabilities():
    torch.manual_seed(0)
    probs = torch.tensor([0.1, 0.6, 0.3])
    logits = probs.log().expand(20000, 3)
    freq = sample_one_hot(logits.exp()).mean(0)
    assert torch.allclose(freq, probs, atol=0.015)
    assert mode_one_hot(probs.log()).tolist() == [0.0, 1.0, 0.0]


def _hand_kl(p: list[float], q: list[float]) -> float:
    return sum(pi * math.log(pi / qi) for pi, qi in zip(p, q))


def test_categorical_kl_sums_over_latents_on_hand_computed_numbers():
    p = [[0.7, 0.2, 0.1], [0.25, 0.25, 0.5]]
    q = [[0.2, 0.5, 0.3], [0.6, 0.3, 0.1]]
    expected = _hand_kl(p[0], q[0]) + _hand_kl(p[1], q[1])
    # unnormalised logits (log p + constant) must give the same value
    kl = categorical_kl(torch.tensor(p).log() + 3.0, torch.tensor(q).log() - 1.0)
    assert kl.item() == pytest.approx(expected, rel=1e-5)


def test_kl_balance_matches_eq10_free_bits_and_stop_gradients():
    # two time steps: the first has KL above the free nat, the second below it
    post = torch.tensor([[[0.7, 0.2, 0.1], [0.25, 0.25, 0.5]], [[0.3, 0.4, 0.3], [0.35, 0.3, 0.35]]])
    prior = torch.tensor([[[0.2, 0.5, 0.3], [0.6, 0.3, 0.1]], [[0.35, 0.35, 0.3], [0.3, 0.35, 0.35]]])
    kl_hand = [sum(_hand_kl(post[t, i].tolist(), prior[t, i].tolist()) for i in range(2)) for t in range(2)]
    assert kl_hand[0] > 1.0 > kl_hand[1]
    post_logits = post.log().requires_grad_(True)
    prior_logits = prior.log().requires_grad_(True)
    dyn, rep = kl_balance(post_logits, prior_logits, free=1.0)
    expected = torch.tensor([max(1.0, k) for k in kl_hand])
    assert torch.allclose(dyn, expected, atol=1e-5) and torch.allclose(rep, expected, atol=1e-5)

    # L_dyn = max(1, KL[sg(q) || p]): gradient reaches the prior only, and only above the free nat
    (g_post, g_prior) = torch.autograd.grad(dyn.sum(), [post_logits, prior_logits], allow_unused=True)
    assert g_post is None
    assert g_prior[0].abs().sum() > 0 and g_prior[1].abs().sum() == 0
    # L_rep = max(1, KL[q || sg(p)]): gradient reaches the posterior only
    (g_post, g_prior) = torch.autograd.grad(rep.sum(), [post_logits, prior_logits], allow_unused=True)
    assert g_prior is None
    assert g_post[0].abs().sum() > 0 and g_post[1].abs().sum() == 0


def test_bernoulli_continue_head_distribution():
    dist = Bernoulli(torch.tensor([-2.0, 0.5]))
    assert dist.mode().tolist() == [0.0, 1.0]
    p = torch.sigmoid(torch.tensor(0.5)).item()
    assert dist.log_prob(torch.tensor([0.0, 1.0]))[1].item() == pytest.approx(math.log(p))
    assert dist.log_prob(torch.tensor([0.0, 1.0]))[0].item() == pytest.approx(math.log(1 - 1 / (1 + math.exp(2.0))))
