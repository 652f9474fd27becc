"""The probe's KNN R² recovers known answers (Appendix E.6)."""

from __future__ import annotations

import numpy as np
import pytest

from csdream_cli.analysis.probe import ProbeData, knn_r2
from csdream_cli.errors import CsdreamError


def _states(n=10, t=60, d=4, seed=0):
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, (n, 1, d))
    time = np.arange(t)[None, :, None] / 10.0
    return np.sin(time + phase).astype(np.float32) * rng.uniform(0.5, 3.0, (1, 1, d))


def test_features_that_encode_the_state_give_r2_near_one():
    states = _states()
    rng = np.random.default_rng(1)
    mixing = rng.normal(size=(4, 16))
    features = states @ mixing + 0.01 * rng.normal(size=(10, 60, 16))
    assert knn_r2(features, states, k=5) > 0.9


def test_features_unrelated_to_the_state_give_r2_near_zero_or_below():
    states = _states()
    features = np.random.default_rng(2).normal(size=(10, 60, 16))
    assert knn_r2(features, states, k=5) < 0.15


def test_a_partially_informative_feature_lies_in_between():
    states = _states()
    rng = np.random.default_rng(3)
    half = np.concatenate([states[..., :2] * 10, rng.normal(size=(10, 60, 2)) * 0], axis=-1)
    r2 = knn_r2(half, states, k=5)
    assert 0.2 < r2 < 0.8


def test_constant_targets_are_a_clear_error():
    with pytest.raises(CsdreamError, match="constant"):
        knn_r2(np.random.default_rng(0).normal(size=(4, 10, 3)), np.ones((4, 10, 2)))


def test_probe_dataset_round_trips(tmp_path):
    data = ProbeData(np.zeros((2, 5, 8, 8, 3), np.uint8), np.zeros((2, 5, 1), np.float32),
                     np.ones((2, 5, 3), np.float32), ["a", "b", "c"])
    data.save(tmp_path / "d.npz")
    back = ProbeData.load(tmp_path / "d.npz")
    assert back.state_names == ["a", "b", "c"] and back.true_state.shape == (2, 5, 3)


def test_r2_by_dimension_separates_an_encoded_variable_from_one_the_features_ignore():
    from csdream_cli.analysis.probe import knn_r2_by_dimension

    rng = np.random.default_rng(0)
    encoded = rng.normal(size=(20, 30, 1))
    per_episode = np.repeat(rng.normal(size=(20, 1, 1)), 30, axis=1)  # constant within an episode
    by_dim = knn_r2_by_dimension(encoded, np.concatenate([encoded, per_episode], -1), k=3)
    assert by_dim[0] > 0.9 and by_dim[1] < 0.2
    assert knn_r2(encoded, np.concatenate([encoded, per_episode], -1), k=3) == pytest.approx(np.mean(list(by_dim.values())))
