"""What ``csdream train`` shows while it runs: the rich progress bar and the one-line stats."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


def progress_bar(console: Console, enabled: bool) -> Progress:
    """``train ━━━━ 1200/6000 env steps 0:01:10 0:04:40 <stats>``; a task's ``stats`` field is the tail."""
    return Progress(
        TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(), TextColumn("env steps"),
        TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[stats]}"),
        console=console, disable=not enabled, transient=False,
    )


def stats_line(
    metrics: dict[str, Any],
    *,
    step: int | None = None,
    total: int | None = None,
    rates: tuple[float, float] | None = None,
    last_return: float | None = None,
) -> str:
    """``step 1000/6000  12.3 env/s  0.77 upd/s  return 356.0  wm 167  MI 0.0123`` (parts that are known).

    Args:
        metrics: the latest update / episode metrics (``wm/loss``, ``wm/mi_upper_bound`` are shown).
        step, total: env steps done and to do (a logged row).
        rates: ``(env steps/s, updates/s)`` since this session started.
        last_return: the return of the last finished episode.
    """
    parts = []
    if step is not None:
        parts.append(f"step {step}/{total}")
    if rates is not None:
        parts.append(f"{rates[0]:.1f} env/s")
        parts.append(f"{rates[1]:.2f} upd/s")
    if last_return is not None:
        parts.append(f"return {last_return:.1f}")
    if "eval/return_mean" in metrics:
        parts.append(eval_text(metrics))
    if "wm/loss" in metrics:
        parts.append(f"wm {metrics['wm/loss']:.3g}")
    if "wm/mi_upper_bound" in metrics:
        parts.append(f"MI {metrics['wm/mi_upper_bound']:.3g}")
    return "  ".join(parts)


def eval_text(metrics: dict[str, Any]) -> str:
    """``eval 512.0 ± 40.0 (random policy 48.0 ± 9.0)`` from a row with ``eval/return_mean``."""
    text = f"eval {metrics['eval/return_mean']:.1f} ± {metrics.get('eval/return_std', 0.0):.1f}"
    if "eval/random_return_mean" in metrics:
        text += f" (random policy {metrics['eval/random_return_mean']:.1f} ± {metrics.get('eval/random_return_std', 0.0):.1f})"
    return text
