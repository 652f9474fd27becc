"""The agent acts in [-1, 1] (one-hot for discrete spaces); simulators get their own units."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from csdream_cli.training.evaluate import random_action, to_env_action


def test_actions_in_minus_one_one_are_mapped_onto_the_box_bounds():
    box = gym.spaces.Box(np.array([0.0, -2.0], np.float32), np.array([10.0, 2.0], np.float32))
    np.testing.assert_allclose(to_env_action(np.array([-1.0, 0.0], np.float32), box), [0.0, 0.0])
    np.testing.assert_allclose(to_env_action(np.array([1.0, 0.5], np.float32), box), [10.0, 1.0])


def test_unit_boxes_pass_through_and_discrete_actions_are_indices():
    unit = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    np.testing.assert_allclose(to_env_action(np.array([0.25, -0.5], np.float32), unit), [0.25, -0.5])
    assert to_env_action(np.array([0, 0, 1, 0], np.float32), gym.spaces.Discrete(4)) == 2
    onehot = random_action(gym.spaces.Discrete(5), np.random.default_rng(0))
    assert onehot.sum() == 1 and onehot.shape == (5,)
