"""The sweep's figures, drawn with matplotlib's Agg canvas (no display, no global pyplot state).

* :func:`learning_curves`: mean episode return over env steps with a shaded 95% CI over seeds,
  one line per variant (and λ): paper Fig. 3 / 7 / 14 and Fig. 6 right.
* :func:`lambda_sweep`: mean return and MI upper bound against λ (log axis), paper Fig. 6 left /
  Fig. 15; the unregularised models are drawn as horizontal references.

Both take the plain data of :func:`csdream_cli.analysis.aggregate.summarize` and return PNG bytes
(``None`` when there is nothing to draw).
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
    lambdas = sorted({c["lambda_mi"] for c in curves if c["variant"] == "csdreamer" and c["lambda_mi"] is not None})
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
