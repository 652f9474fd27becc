"""The embedded ``reach2d`` task: a controllable point, a visible target, an independent distractor."""

from __future__ import annotations

import numpy as np
import pytest

from csdream_cli.simulators import build_simulator
from csdream_cli.training.evaluate import random_rollout


def _env(distractor: str = "none", **params):
    return build_simulator("reach2d", {"image_size": 16, **params}, distractor)


def _greedy(env) -> np.ndarray:
    """The action a perfect policy takes: straight at the target, at full speed."""
    agent, target = env.true_state()[:2], env.true_state()[2:]
    delta = (target - agent) / env.params.speed
    return np.clip(delta, -1.0, 1.0).astype(np.float32)


def test_the_reward_is_one_on_the_target_and_falls_with_the_square_root_of_the_distance():
    env = _env(target="center")
    env.reset(seed=0)
    for distance in (0.0, 0.1, 0.3, 0.6):
        env._agent = np.array([0.5 + distance / np.sqrt(2)] * 2)
        assert env.reward() == pytest.approx(1.0 - np.sqrt(distance / np.sqrt(2)), abs=1e-9)
    env._agent = np.array([0.5, 0.5 + 0.3])
    nearer = env.reward()
    env._agent = np.array([0.5, 0.5 + 0.45])  # far away the reward still falls
    assert 0.0 < env.reward() < nearer < 1.0


def test_actions_move_the_agent_by_speed_and_are_clipped_at_the_walls():
    env = _env(speed=0.1, target="center")
    env.reset(seed=1)
    start = env.true_state()[:2].copy()
    _, _, _, _, info = env.step(np.array([0.5, -0.5], np.float32))
    assert np.allclose(info["true_state"][:2], np.clip(start + [0.05, -0.05], 0, 1), atol=1e-6)
    _, _, _, _, info = env.step(np.array([5.0, 0.0], np.float32))  # clipped to 1: one speed, not five
    assert info["true_state"][0] == pytest.approx(min(1.0, start[0] + 0.05 + 0.1), abs=1e-6)
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([1.0, 1.0], np.float32))
    assert np.allclose(info["true_state"][:2], [1.0, 1.0])


def test_a_policy_heading_for_the_target_scores_far_above_the_random_policy():
    env = _env("synthetic", episode_length=100)
    rng = np.random.default_rng(0)
    random_returns = [random_rollout(env, seed=s, rng=rng).total_reward for s in range(5)]
    greedy_returns = []
    for seed in range(5):
        env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(_greedy(env))
            total, done = total + reward, terminated or truncated
        greedy_returns.append(total)
    assert min(greedy_returns) > 90 and np.mean(greedy_returns) > 1.8 * np.mean(random_returns)


def test_the_distractor_moves_while_the_agent_stands_still():
    still = np.zeros(2, np.float32)
    with_background = _env("synthetic")
    first, _ = with_background.reset(seed=2)
    frames = [with_background.step(still)[0] for _ in range(5)]
    assert all(not np.array_equal(first, f) for f in frames)
    clean = _env("none")
    first, _ = clean.reset(seed=2)
    assert all(np.array_equal(first, clean.step(still)[0]) for _ in range(5))


def test_the_agent_is_drawn_where_its_true_state_says():
    env = _env("none", image_size=32, target="center")
    obs, info = env.reset(seed=3)
    white = np.all(obs > 240, axis=-1)
    ys, xs = np.nonzero(white)
    centre = np.array([xs.mean() + 0.5, ys.mean() + 0.5]) / 32
    assert np.allclose(centre, info["true_state"][:2], atol=1.5 / 32)
    assert env.true_state_names == ["agent/x", "agent/y", "target/x", "target/y"]


def test_episodes_are_truncated_at_episode_length_moves_with_action_repeat():
    env = _env(episode_length=7, action_repeat=3)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
