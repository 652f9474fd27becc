"""The RL community's aggregate metrics of a sweep's final returns, computed with ``rliable``.

Agarwal et al. (2021, "Deep RL at the edge of the statistical precipice") recommend, for few
runs, interval estimates from a stratified bootstrap rather than Student-t intervals (which, over
2-4 seeds, reach far below returns that cannot be negative). This module serves the claims of
paper Sec. 5.3 / App. E.5 (Fig. 3, 6, 7: CsDreamer against its ablations and Dreamer) with:

* :func:`interval_estimates`: the **IQM** (25% trimmed mean) and the **mean** of the final
  returns per group, each with a 95% percentile stratified-bootstrap CI
  (``rliable.library.get_interval_estimates`` over ``rliable.metrics.aggregate_iqm`` /
  ``aggregate_mean``);
* :func:`performance_profiles`: **score distributions**, the fraction of runs whose final return
  exceeds τ, on a τ grid from 0 to the highest observed return (:func:`tau_grid`), with pointwise
  bootstrap CIs;
* :func:`probabilities_of_improvement`: **P(X > Y)** of each CsDreamer group (every λ) over each
  other group (``rliable.metrics.probability_of_improvement``, the Mann-Whitney U statistic
  averaged over tasks) with an independent stratified-bootstrap CI.

Scores are ``[runs, tasks]`` matrices. A sweep covers one task, so today ``tasks == 1``; nothing
here assumes it. Every bootstrap starts from its own ``np.random.RandomState(SEED)``: the report
is reproducible, and one group's interval does not change when another group is added. (rliable
1.2.0 accepts ``random_state`` but its stratified bootstraps draw their indices with
``np.random.choice``, from NumPy's global generator; so each bootstrap also seeds that generator
with ``SEED`` and restores its previous state afterwards.) A group
with fewer than :data:`MIN_RUNS_FOR_CI` runs gets a point estimate and no CI (``None``).

``rliable`` is an optional dependency (``pip install 'csdream[stats]'``): :func:`load_rliable`
raises :class:`RliableUnavailable` with one line saying so.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

#: Bootstrap replications of every interval.
REPS = 2000
#: Seed of the ``np.random.RandomState`` each bootstrap starts from.
SEED = 0
CONFIDENCE = 0.95
#: Points of the performance profile's τ grid.
TAU_POINTS = 101
#: Fewer runs than this: a point estimate only (a bootstrap of one run has zero width).
MIN_RUNS_FOR_CI = 2
#: The variant whose groups are compared with every other group.
CANDIDATE = "csdreamer"
METRICS = ("iqm", "mean")
INSTALL_HINT = ("rliable is not installed: pip install 'csdream[stats]' "
                "for IQM, performance profiles and probability of improvement")


class RliableUnavailable(RuntimeError):
    """rliable (or one of its dependencies) cannot be imported; the message is one line."""


def load_rliable() -> tuple[ModuleType, ModuleType]:
    """``(rliable.library, rliable.metrics)``, or :class:`RliableUnavailable` saying why not."""
    try:
        from rliable import library, metrics
    except ImportError as exc:
        if (exc.name or "").split(".")[0] == "rliable":
            raise RliableUnavailable(INSTALL_HINT) from None
        raise RliableUnavailable(_broken(exc)) from None
    except Exception as exc:  # e.g. arch 7.2 under pandas 3 fails at import time
        raise RliableUnavailable(_broken(exc)) from None
    return library, metrics


def _broken(exc: BaseException) -> str:
    reason = " ".join(str(exc).split()) or type(exc).__name__
    return (f"rliable cannot be imported ({type(exc).__name__}: {reason}): pip install 'csdream[stats]' "
            "(it keeps pandas<3, which rliable's dependency arch needs)")


@dataclass(frozen=True)
class Group:
    """One compared group (a variant at one λ): its legend label and its ``[runs, tasks]`` scores."""

    label: str
    variant: str
    lambda_mi: float | None
    scores: np.ndarray

    def __post_init__(self) -> None:
        scores = np.asarray(self.scores, dtype=float)
        if scores.ndim != 2 or not np.isfinite(scores).all():
            raise ValueError(f"group {self.label!r}: scores must be a finite [runs, tasks] matrix, "
                             f"got shape {scores.shape}")
        object.__setattr__(self, "scores", scores)

    @property
    def runs(self) -> int:
        return int(self.scores.shape[0])

    @property
    def has_ci(self) -> bool:
        return self.runs >= MIN_RUNS_FOR_CI

    def key(self) -> dict[str, Any]:
        return {"label": self.label, "variant": self.variant, "lambda_mi": self.lambda_mi}


@contextmanager
def _seeded(seed: int) -> Iterator[np.random.RandomState]:
    """A ``RandomState(seed)`` for rliable, NumPy's global generator seeded likewise (rliable's
    bootstraps draw from it) and restored on exit, and arch's warning that rliable's
    ``random_state=`` keyword is deprecated silenced."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
            yield np.random.RandomState(seed)
    finally:
        np.random.set_state(saved)


def _per_resample(func: Callable[..., Any]) -> Callable[..., Any]:
    """``func`` evaluated once per distinct resample. Every statistic here (IQM, mean, score
    distribution, Mann-Whitney P(X > Y)) is invariant to the order of the runs within a task, so
    a resample is identified by each array's runs sorted per task; with 2-4 seeds most of the
    bootstrap's replications repeat one (4 runs have 35 distinct resamples), and the result is
    exactly rliable's, only faster."""
    seen: dict[tuple[Any, ...], Any] = {}

    def cached(*arrays: np.ndarray) -> Any:
        key = tuple((a.shape, np.sort(a, axis=0).tobytes()) for a in arrays)
        if key not in seen:
            seen[key] = func(*arrays)
        value = seen[key]
        return value.copy() if isinstance(value, np.ndarray) else value

    return cached


def _bootstrap(scores: np.ndarray | list[np.ndarray], func: Callable[..., Any], reps: int,
               seed: int) -> tuple[np.ndarray, np.ndarray]:
    """rliable's stratified bootstrap of ``func`` (one array, or a list of independent arrays):
    the point estimates ``[k]`` and the CI bounds ``[2, k]``."""
    library, _ = load_rliable()
    with _seeded(seed) as random_state:
        points, intervals = library.get_interval_estimates(
            {"group": scores}, _per_resample(func), reps=reps, confidence_interval_size=CONFIDENCE,
            random_state=random_state)
    point = np.atleast_1d(np.asarray(points["group"], dtype=float))
    return point, np.asarray(intervals["group"], dtype=float).reshape(2, -1)


def _num(value: Any) -> float | None:
    value = float(value)
    return value if np.isfinite(value) else None


def interval_estimates(groups: Sequence[Group], *, reps: int = REPS, seed: int = SEED) -> list[dict[str, Any]]:
    """IQM and mean of each group's scores with 95% stratified-bootstrap CIs: one row per
    (group, metric) with ``point``, ``ci_low``, ``ci_high`` and ``runs`` (paper Fig. 3/6/7 claims)."""
    _, metrics = load_rliable()

    def both(scores: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)])

    rows = []
    for group in groups:
        if group.has_ci:
            points, bounds = _bootstrap(group.scores, both, reps, seed)
        else:
            points, bounds = both(group.scores), np.full((2, len(METRICS)), np.nan)
        for k, metric in enumerate(METRICS):
            rows.append({**group.key(), "metric": metric, "point": _num(points[k]), "ci_low": _num(bounds[0, k]),
                         "ci_high": _num(bounds[1, k]), "runs": group.runs})
    return rows


def tau_grid(groups: Sequence[Group], points: int = TAU_POINTS) -> np.ndarray:
    """``points`` thresholds from 0 (or the lowest return, if one is negative) to the highest
    observed return; a one-point range is widened by 1 so the grid is never degenerate."""
    values = np.concatenate([g.scores.ravel() for g in groups]) if groups else np.zeros(0)
    if not values.size:
        return np.zeros(0)
    low, high = min(0.0, float(values.min())), float(values.max())
    return np.linspace(low, high if high > low else low + 1.0, max(2, points))


def performance_profiles(groups: Sequence[Group], taus: np.ndarray, *, reps: int = REPS,
                         seed: int = SEED) -> list[dict[str, Any]]:
    """Each group's score distribution over ``taus`` (fraction of its runs and tasks scoring
    above τ) with pointwise 95% bootstrap CIs, as ``create_performance_profile`` computes it."""
    library, _ = load_rliable()
    taus = np.asarray(taus, dtype=float)

    def profile(scores: np.ndarray) -> np.ndarray:
        return np.asarray(library.score_distributions(scores, taus), dtype=float)

    out = []
    for group in groups:
        if group.has_ci:
            fraction, bounds = _bootstrap(group.scores, profile, reps, seed)
        else:
            fraction, bounds = profile(group.scores), np.full((2, taus.size), np.nan)
        out.append({**group.key(), "runs": group.runs, "tau": taus.tolist(), "fraction": fraction.tolist(),
                    "ci_low": [_num(v) for v in bounds[0]], "ci_high": [_num(v) for v in bounds[1]]})
    return out


def profile_rows(profiles: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The profiles in long format: one row per (group, τ)."""
    return [{"label": p["label"], "tau": tau, "fraction": p["fraction"][j], "ci_low": p["ci_low"][j],
             "ci_high": p["ci_high"][j]} for p in profiles for j, tau in enumerate(p["tau"])]


def improvement_pairs(groups: Sequence[Group], candidate: str = CANDIDATE) -> list[tuple[Group, Group]]:
    """(X, Y): every ``candidate`` group (each λ) against every other group."""
    return [(x, y) for x in groups if x.variant == candidate for y in groups if y is not x]


def probabilities_of_improvement(groups: Sequence[Group], *, reps: int = REPS, seed: int = SEED,
                                 candidate: str = CANDIDATE) -> list[dict[str, Any]]:
    """P(X > Y) of each CsDreamer group X over each other group Y, with a 95% CI from resampling
    the runs of X and of Y independently (no CI when either has fewer than 2 runs)."""
    _, metrics = load_rliable()
    rows = []
    for x, y in improvement_pairs(groups, candidate):
        if x.scores.shape[1] != y.scores.shape[1]:
            raise ValueError(f"{x.label!r} and {y.label!r} have scores on different numbers of tasks")
        if x.has_ci and y.has_ci:
            point, bounds = _bootstrap([x.scores, y.scores], metrics.probability_of_improvement, reps, seed)
            low, high = bounds[0, 0], bounds[1, 0]
            value = point[0]
        else:
            value, low, high = metrics.probability_of_improvement(x.scores, y.scores), np.nan, np.nan
        rows.append({"x": x.label, "y": y.label, "point": _num(value), "ci_low": _num(low), "ci_high": _num(high),
                     "runs_x": x.runs, "runs_y": y.runs})
    return rows


def method_notes(groups: Sequence[Group], *, reps: int = REPS, seed: int = SEED,
                 tau_points: int = TAU_POINTS) -> dict[str, str]:
    """How the rliable numbers were computed, in words (``summary.json``'s ``method``)."""
    small = [f"{g.label} ({g.runs})" for g in groups if not g.has_ci]
    notes = {
        "aggregates": f"IQM (rliable.metrics.aggregate_iqm, 25% trimmed mean) and mean (aggregate_mean) of the "
                      f"final returns per group; {CONFIDENCE:.0%} percentile stratified-bootstrap CI "
                      f"(rliable.library.get_interval_estimates, {reps} reps; each interval seeded with {seed}: "
                      "np.random.RandomState and NumPy's global generator, which rliable's resampling draws from)",
        "performance_profile": f"score distribution (rliable.library.score_distributions: fraction of runs with "
                               f"final return > τ) on {tau_points} τ from 0 to the highest final return, with "
                               f"pointwise bootstrap CIs ({reps} reps, seeded as above; this is "
                               "create_performance_profile's computation, which itself takes no seed)",
        "probability_of_improvement": "P(X > Y) (rliable.metrics.probability_of_improvement: Mann-Whitney U / "
                                      f"(runs_x·runs_y), averaged over tasks) of each {CANDIDATE} group over each "
                                      f"other group; CI from resampling X's and Y's runs independently ({reps} reps)",
        "small_groups": f"a group with fewer than {MIN_RUNS_FOR_CI} runs having a final return gets a point "
                        "estimate only (CI null), also in every probability of improvement it takes part in; "
                        "a group with none is left out"
                        + (f"; here: {', '.join(small)}" if small else ""),
    }
    return notes


def compute(groups: Sequence[Group], *, reps: int = REPS, seed: int = SEED,
            tau_points: int = TAU_POINTS) -> dict[str, Any]:
    """Everything above for the groups that have at least one run: ``aggregates`` (rows),
    ``probability_of_improvement`` (rows), ``performance_profile`` (one curve per group) and
    ``method`` (notes). Raises :class:`RliableUnavailable` without rliable."""
    load_rliable()
    present = [g for g in groups if g.runs > 0]
    tasks = {g.scores.shape[1] for g in present}
    if len(tasks) > 1:
        raise ValueError(f"groups have scores on different numbers of tasks: {sorted(tasks)}")
    return {
        "aggregates": interval_estimates(present, reps=reps, seed=seed),
        "probability_of_improvement": probabilities_of_improvement(present, reps=reps, seed=seed),
        "performance_profile": performance_profiles(present, tau_grid(present, tau_points), reps=reps, seed=seed),
        "method": method_notes(present, reps=reps, seed=seed, tau_points=tau_points),
    }
