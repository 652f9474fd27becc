"""rliable's aggregates of final returns (``analysis/rl_statistics.py``) on synthetic score arrays.

The report's files built from them are checked on a fake sweep in ``test_ablate.py``.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from csdream_cli.analysis import rl_statistics as rs

pytest.importorskip("rliable", reason="rliable (csdream[stats]) is not installed")


def group(label: str, values, variant: str = "csdreamer", lambda_mi: float | None = 1.0) -> rs.Group:
    scores = np.asarray(values, dtype=float)
    return rs.Group(label, variant, lambda_mi, scores.reshape(-1, 1) if scores.ndim == 1 else scores)


def by_metric(rows, label: str, metric: str):
    return next(r for r in rows if r["label"] == label and r["metric"] == metric)


def test_a_clearly_better_group_has_probability_of_improvement_near_one():
    rng = np.random.default_rng(1)
    better = group("CsDreamer", rng.normal(10.0, 1.0, 8))
    worse = group("Dreamer", rng.normal(6.0, 1.0, 8), "dreamer", None)
    rows = rs.probabilities_of_improvement([better, worse], reps=500)
    assert len(rows) == 1  # only CsDreamer groups are compared with the others
    row = rows[0]
    assert (row["x"], row["y"], row["runs_x"], row["runs_y"]) == ("CsDreamer", "Dreamer", 8, 8)
    assert row["point"] > 0.95 and row["ci_low"] > 0.5 and row["ci_low"] <= row["point"] <= row["ci_high"]


def test_every_csdreamer_lambda_is_compared_with_every_other_group():
    groups = [group("λ=0.1", [1, 2], lambda_mi=0.1), group("λ=1", [3, 4]), group("w/o MI", [5, 6], "no_mi", 0.0)]
    pairs = [(r["x"], r["y"]) for r in rs.probabilities_of_improvement(groups, reps=50)]
    assert pairs == [("λ=0.1", "λ=1"), ("λ=0.1", "w/o MI"), ("λ=1", "λ=0.1"), ("λ=1", "w/o MI")]
    low_vs_high = rs.probabilities_of_improvement(groups, reps=50)[0]
    assert low_vs_high["point"] == 0.0 and low_vs_high["ci_high"] == 0.0


def test_iqm_of_a_constant_group_is_the_constant_with_a_zero_width_interval():
    rows = rs.interval_estimates([group("flat", [7.0] * 5)], reps=200)
    for metric in ("iqm", "mean"):
        row = by_metric(rows, "flat", metric)
        assert row["point"] == row["ci_low"] == row["ci_high"] == 7.0 and row["runs"] == 5


def test_iqm_discards_the_outer_quartiles_and_the_mean_does_not():
    rows = rs.interval_estimates([group("outlier", [0, 10, 10, 10, 10, 10, 10, 1000])], reps=200)
    assert by_metric(rows, "outlier", "iqm")["point"] == pytest.approx(10.0)
    assert by_metric(rows, "outlier", "mean")["point"] == pytest.approx(132.5)
    mean = by_metric(rows, "outlier", "mean")
    assert mean["ci_low"] < 132.5 < mean["ci_high"]


def test_a_group_with_one_run_gets_a_point_estimate_and_no_interval():
    one, four = group("one", [5.0]), group("four", [1.0, 2.0, 3.0, 4.0], "dreamer", None)
    iqm = by_metric(rs.interval_estimates([one, four], reps=100), "one", "iqm")
    assert iqm["point"] == 5.0 and iqm["ci_low"] is None and iqm["ci_high"] is None and iqm["runs"] == 1
    (poi,) = rs.probabilities_of_improvement([one, four], reps=100)
    assert poi["point"] == 1.0 and poi["ci_low"] is None and poi["ci_high"] is None
    profile = rs.performance_profiles([one], np.array([0.0, 5.0]), reps=100)[0]
    assert profile["fraction"] == [1.0, 0.0] and profile["ci_low"] == [None, None]
    notes = rs.compute([one, four], reps=100)["method"]["small_groups"]
    assert "point estimate only" in notes and "one (1)" in notes and "four" not in notes


def test_results_are_reproducible_and_leave_numpys_global_generator_alone():
    groups = [group("a", [3.0, 1.0, 4.0, 1.0, 5.0]), group("b", [9.0, 2.0, 6.0], "no_mi", 0.0)]
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = rs.compute(groups, reps=300)
    after = np.random.get_state()[1]
    second = rs.compute(groups, reps=300)
    assert first == second
    assert np.array_equal(before, after)


def test_the_per_resample_cache_gives_rliables_own_intervals():
    from rliable import library, metrics

    scores = np.array([[3.0], [1.0], [4.0], [1.0], [5.0]])
    other = np.array([[2.0], [7.0], [1.0]])
    np.random.seed(rs.SEED)  # rliable's bootstrap draws from NumPy's global generator
    _, plain = library.get_interval_estimates({"g": [scores, other]}, metrics.probability_of_improvement, reps=400)
    _, cached = rs._bootstrap([scores, other], metrics.probability_of_improvement, 400, rs.SEED)
    assert np.allclose(plain["g"].ravel(), cached.ravel())


def test_performance_profile_is_rliables_score_distribution_on_a_grid_from_zero_to_the_best_return():
    from rliable import library

    groups = [group("a", [10.0, 20.0, 30.0, 40.0]), group("b", [5.0, 50.0], "dreamer", None)]
    taus = rs.tau_grid(groups, points=11)
    assert taus[0] == 0.0 and taus[-1] == 50.0 and taus.size == 11
    profiles = rs.performance_profiles(groups, taus, reps=300)
    a = profiles[0]
    assert a["fraction"] == pytest.approx(library.score_distributions(groups[0].scores, taus))
    assert a["fraction"][:3] == [1.0, 1.0, 0.75] and a["fraction"][-1] == 0.0
    assert all(lo <= f <= hi for lo, f, hi in zip(a["ci_low"], a["fraction"], a["ci_high"]))
    rows = rs.profile_rows(profiles)
    assert len(rows) == 22 and rows[0] == {"label": "a", "tau": 0.0, "fraction": 1.0, "ci_low": 1.0, "ci_high": 1.0}


def test_scores_may_span_several_tasks():
    x = group("x", np.array([[5.0, 1.0], [6.0, 2.0], [7.0, 3.0]]))
    y = group("y", np.array([[1.0, 5.0], [2.0, 6.0]]), "dreamer", None)
    out = rs.compute([x, y], reps=100)
    (poi,) = out["probability_of_improvement"]
    assert poi["point"] == pytest.approx(0.5)  # P = 1 on task 0, 0 on task 1, averaged
    assert by_metric(out["aggregates"], "x", "mean")["point"] == pytest.approx(4.0)
    with pytest.raises(ValueError, match="different numbers of tasks"):
        rs.compute([x, group("z", [1.0, 2.0], "dreamer", None)], reps=10)


def test_bad_scores_and_a_missing_rliable_are_one_line_errors(monkeypatch):
    with pytest.raises(ValueError, match=r"finite \[runs, tasks\] matrix"):
        group("nan", [1.0, float("nan")])
    for name in ("rliable", "rliable.library", "rliable.metrics"):
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(rs.RliableUnavailable) as caught:
        rs.compute([group("a", [1.0, 2.0])])
    assert str(caught.value) == rs.INSTALL_HINT and "\n" not in rs.INSTALL_HINT
    assert "pip install 'csdream[stats]'" in rs.INSTALL_HINT

