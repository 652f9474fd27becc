"""The sweep's figures, drawn with matplotlib's Agg canvas (no display, no global pyplot state).

* :func:`learning_curves`: mean episode return over env steps with a shaded 95% CI over seeds,
  one line per variant (and λ): paper Fig. 3 / 7 / 14 and Fig. 6 right.
* :func:`lambda_sweep`: mean return and MI upper bound against λ (log axis), paper Fig. 6 left /
  Fig. 15; the unregularised models are drawn as horizontal references.
* :func:`aggregate_estimates`: IQM and mean of the final returns with bootstrap CIs side by side,
  and the performance profile (the rliable aggregates of Fig. 3/6/7's comparisons).
* :func:`improvement_probabilities`: P(CsDreamer > X) with bootstrap CIs.

They take the plain data of :func:`csdream_cli.analysis.aggregate.summarize` (the last two: of
:mod:`csdream_cli.analysis.rl_statistics`) and return PNG bytes (``None`` when there is nothing
to draw).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

#: Fixed colours, so a model looks the same in every figure; CsDreamer's λ values get reds.
COLORS = {"no_mi": "tab:blue", "no_cd": "tab:green", "dreamer": "tab:gray"}
DPI = 120


def _steps_label(value: float, _pos: int) -> str:
    for scale, suffix in ((1e6, "M"), (1e3, "K")):
        if abs(value) >= scale:
            return f"{value / scale:g}{suffix}"
    return f"{value:g}"


def _array(values: Sequence[float | None]) -> np.ndarray:
    return np.asarray([np.nan if v is None else v for v in values], dtype=float)


def _csdreamer_lambdas(rows: Sequence[dict[str, Any]]) -> list[float]:
    return sorted({r["lambda_mi"] for r in rows if r["variant"] == "csdreamer" and r["lambda_mi"] is not None})


def _color(variant: str, lambda_mi: float | None, lambdas: list[float]) -> Any:
    if variant != "csdreamer":
        return COLORS.get(variant, "black")
    from matplotlib import colormaps

    rank = lambdas.index(lambda_mi) if lambda_mi in lambdas else 0
    return colormaps["Reds"](0.45 + 0.5 * (rank + 1) / (len(lambdas) or 1))


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, bbox_inches="tight")
    return buffer.getvalue()


def learning_curves(curves: Sequence[dict[str, Any]], title: str = "") -> bytes | None:
    """Mean return (line) and its 95% CI (band) over env steps, one line per (variant, λ)."""
    if not any(c["step"] for c in curves):
        return None
    lambdas = _csdreamer_lambdas(curves)
    fig = Figure(figsize=(7.5, 4.8))
    ax = fig.add_subplot(1, 1, 1)
    for curve in curves:
        if not curve["step"]:
            continue
        color = _color(curve["variant"], curve["lambda_mi"], lambdas)
        steps = np.asarray(curve["step"], dtype=float)
        ax.plot(steps, _array(curve["mean"]), color=color, linewidth=1.8, label=curve["label"])
        low, high = _array(curve["ci_low"]), _array(curve["ci_high"])
        shown = np.isfinite(low) & np.isfinite(high)
        ax.fill_between(steps, low, high, where=shown, color=color, alpha=0.2, linewidth=0)
    ax.xaxis.set_major_formatter(FuncFormatter(_steps_label))
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title(f"{title}: mean and 95% CI over seeds" if title else "mean and 95% CI over seeds")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return _png(fig)


def _reference(ax: Any, group: dict[str, Any], key: str, color: Any) -> None:
    mean = group.get(f"{key}_mean")
    if mean is None:
        return
    ax.axhline(mean, color=color, linestyle="--", linewidth=1.2, label=group["label"])
    low, high = group.get(f"{key}_ci_low"), group.get(f"{key}_ci_high")
    if low is not None and high is not None:
        ax.axhspan(low, high, color=color, alpha=0.12, linewidth=0)


def _errorbar(ax: Any, points: list[dict[str, Any]], key: str, color: Any, label: str) -> None:
    rows = [g for g in points if g.get(f"{key}_mean") is not None]
    if not rows:
        ax.text(0.5, 0.5, "not logged", transform=ax.transAxes, ha="center", va="center", color="gray")
        return
    x = np.asarray([g["lambda_mi"] for g in rows], dtype=float)
    y = np.asarray([g[f"{key}_mean"] for g in rows], dtype=float)
    low = np.asarray([g[f"{key}_ci_low"] if g[f"{key}_ci_low"] is not None else g[f"{key}_mean"] for g in rows])
    high = np.asarray([g[f"{key}_ci_high"] if g[f"{key}_ci_high"] is not None else g[f"{key}_mean"] for g in rows])
    ax.errorbar(x, y, yerr=np.vstack([y - low, high - y]), color=color, marker="o", capsize=4, linewidth=1.8,
                label=label)


def lambda_sweep(groups: Sequence[dict[str, Any]], title: str = "") -> bytes | None:
    """Left: mean return vs λ (95% CI bars; w/o MI and Dreamer as references). Right: the MI
    upper bound vs λ. Only CsDreamer groups with λ > 0 fit a log axis; without any, ``None``."""
    points = sorted((g for g in groups if g["variant"] == "csdreamer" and (g["lambda_mi"] or 0) > 0),
                    key=lambda g: g["lambda_mi"])
    if not points or all(g["return_mean"] is None and g["mi_upper_bound_mean"] is None for g in points):
        return None
    fig = Figure(figsize=(10, 4.2))
    ret_ax, mi_ax = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    red = _color("csdreamer", points[-1]["lambda_mi"], [g["lambda_mi"] for g in points])
    _errorbar(ret_ax, points, "return", red, "CsDreamer")
    for group in groups:
        if group["variant"] != "csdreamer":
            _reference(ret_ax, group, "return", COLORS.get(group["variant"], "black"))
        elif group["lambda_mi"] == 0:
            _reference(ret_ax, {**group, "label": "CsDreamer λ=0"}, "return", "black")
    _errorbar(mi_ax, points, "mi_upper_bound", "tab:purple", "MI upper bound")
    for ax, ylabel in ((ret_ax, "final mean episode return"), (mi_ax, "MI upper bound (Eq. 5)")):
        ax.set_xscale("log")
        ax.set_xlabel("λ (regularisation weight, log scale)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
    ret_ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"{title}: effect of λ (mean and 95% CI over seeds)" if title else "effect of λ")
    return _png(fig)


def label_colors(groups: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Each group label's colour (rows with ``label``, ``variant``, ``lambda_mi``), as in the learning curves."""
    lambdas = _csdreamer_lambdas(groups)
    return {g["label"]: _color(g["variant"], g["lambda_mi"], lambdas) for g in groups}


def _intervals(ax: Any, rows: Sequence[dict[str, Any]], names: Sequence[str], colors: Sequence[Any]) -> None:
    """One horizontal bar per row from ``ci_low`` to ``ci_high`` and a marker at ``point``, top to
    bottom (the marker stays visible when the CI has zero width)."""
    for i, (row, color) in enumerate(zip(rows, colors)):
        y = len(rows) - 1 - i
        if row["ci_low"] is not None and row["ci_high"] is not None:
            ax.barh(y, row["ci_high"] - row["ci_low"], left=row["ci_low"], height=0.6, color=color, alpha=0.75)
        if row["point"] is not None:
            ax.plot([row["point"]], [y], marker="|", markersize=16, markeredgewidth=2.2, color="black")
    ax.set_yticks(range(len(rows)), list(names)[::-1])
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.grid(axis="x", alpha=0.3)


def aggregate_estimates(aggregates: Sequence[dict[str, Any]], profiles: Sequence[dict[str, Any]],
                        title: str = "") -> bytes | None:
    """Left and middle: IQM and mean of the final returns per group (bar: 95% stratified-bootstrap
    CI, tick: point estimate; no bar for groups under 2 runs). Right: the performance profile,
    the fraction of runs whose final return exceeds τ, with its pointwise 95% CI."""
    if not aggregates:
        return None
    colors = label_colors(aggregates)
    labels = list(dict.fromkeys(r["label"] for r in aggregates))
    runs = {r["label"]: r["runs"] for r in aggregates}
    names = [f"{label} (n={runs[label]})" for label in labels]
    fig = Figure(figsize=(14, max(3.4, 0.45 * len(labels) + 1.8)))
    iqm_ax, mean_ax, profile_ax = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1, 1, 1.5]})
    for ax, metric, name in ((iqm_ax, "iqm", "IQM"), (mean_ax, "mean", "mean")):
        by_label = {r["label"]: r for r in aggregates if r["metric"] == metric}
        _intervals(ax, [by_label[label] for label in labels], names, [colors[label] for label in labels])
        ax.set_xlabel(f"{name} of the final return")
        ax.set_title(f"{name} (95% bootstrap CI)")
    mean_ax.tick_params(labelleft=False)
    for profile in profiles:
        color = colors.get(profile["label"], "black")
        tau = np.asarray(profile["tau"], dtype=float)
        profile_ax.plot(tau, _array(profile["fraction"]), color=color, linewidth=1.8, label=profile["label"])
        low, high = _array(profile["ci_low"]), _array(profile["ci_high"])
        profile_ax.fill_between(tau, low, high, where=np.isfinite(low) & np.isfinite(high), color=color, alpha=0.2,
                                linewidth=0)
    profile_ax.set_ylim(-0.02, 1.02)
    profile_ax.set_xlabel("final return τ")
    profile_ax.set_ylabel("fraction of runs with final return > τ")
    profile_ax.set_title("performance profile (95% bootstrap CI)")
    profile_ax.grid(alpha=0.3)
    profile_ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"{title}: final returns across seeds (rliable)" if title else "final returns across seeds (rliable)")
    fig.tight_layout()
    return _png(fig)


def improvement_probabilities(rows: Sequence[dict[str, Any]], groups: Sequence[dict[str, Any]],
                              title: str = "") -> bytes | None:
    """P(X > Y) per (CsDreamer group X, other group Y): bar = 95% bootstrap CI, tick = point
    estimate, dashed line = 0.5 (no difference); coloured by X as in the other figures."""
    if not rows:
        return None
    colors = label_colors(groups)
    fig = Figure(figsize=(8, max(2.6, 0.4 * len(rows) + 1.4)))
    ax = fig.add_subplot(1, 1, 1)
    _intervals(ax, rows, [f"P({r['x']} > {r['y']})" for r in rows], [colors.get(r["x"], "black") for r in rows])
    ax.axvline(0.5, color="gray", linestyle="--", linewidth=1.2)
    ax.set_xlim(-0.03, 1.03)
    ax.set_xlabel("probability of improvement (final return)")
    ax.set_title(f"{title}: P(X > Y), 95% bootstrap CI" if title else "P(X > Y), 95% bootstrap CI")
    return _png(fig)
