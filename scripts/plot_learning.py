"""Evaluation-return curves of csdream runs and NM512/dreamerv3-torch logdirs, side by side.

    python scripts/plot_learning.py OUT.png LABEL=GLOB [LABEL=GLOB ...] [--random LABEL=GLOB]

Each GLOB names run folders (quote it): a csdream run (``metrics.jsonl`` with ``eval/return_mean``
at env steps) or an NM512 logdir (``metrics.jsonl`` with ``eval_return``; its ``step`` is env
steps too). A label with several folders (seeds) is drawn as the mean with a band from the lowest
to the highest seed; every seed's points are drawn faintly. ``--random`` draws a csdream run's
random-policy baseline (``eval/random_policy.json``) as a dashed line. Next to OUT.png the script
writes OUT.csv: one row per (label, folder, env step, eval return), the numbers behind the figure.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
from pathlib import Path

import numpy as np


def eval_curve(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, eval returns) of one run folder, csdream's or NM512's format."""
    steps, values, previous = [], [], None
    for line in (folder / "metrics.jsonl").read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue  # a torn last line of a running job
        value = row.get("eval/return_mean", row.get("eval_return"))
        if not isinstance(value, (int, float)):
            continue
        key = (value, row.get("eval/return_std"))
        if "eval/return_mean" in row and key == previous:
            continue  # csdream rows carry the last evaluation forward
        previous = key
        steps.append(int(row["step"]))
        values.append(float(value))
    return np.asarray(steps), np.asarray(values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("series", nargs="+", help="LABEL=GLOB of run folders")
    parser.add_argument("--random", default=None, help="LABEL=GLOB of csdream runs whose random-policy baseline to draw")
    parser.add_argument("--title", default="")
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=130)
    rows = []
    for spec in args.series:
        label, _, pattern = spec.partition("=")
        folders = sorted(Path(p) for p in glob.glob(pattern) if (Path(p) / "metrics.jsonl").is_file())
        curves = [(f, *eval_curve(f)) for f in folders]
        curves = [c for c in curves if c[1].size]
        if not curves:
            print(f"{label}: no evaluations yet in {pattern}")
            continue
        for folder, steps, values in curves:
            rows += [{"label": label, "run": str(folder), "env_step": int(s), "eval_return": float(v)}
                     for s, v in zip(steps, values)]
        common = sorted(set.intersection(*(set(c[1].tolist()) for c in curves)))
        matrix = np.array([[dict(zip(c[1].tolist(), c[2].tolist()))[s] for s in common] for c in curves])
        line = ax.plot(common, matrix.mean(0), "o-", ms=3, label=f"{label} ({len(curves)} seed{'s' * (len(curves) > 1)})")
        if len(curves) > 1:
            ax.fill_between(common, matrix.min(0), matrix.max(0), color=line[0].get_color(), alpha=0.2)
        for _, steps, values in curves:
            ax.plot(steps, values, ".", color=line[0].get_color(), alpha=0.35, ms=3)
    if args.random:
        label, _, pattern = args.random.partition("=")
        means = [json.loads((Path(p) / "eval" / "random_policy.json").read_text())["return_mean"]
                 for p in glob.glob(pattern) if (Path(p) / "eval" / "random_policy.json").is_file()]
        if means:
            ax.axhline(float(np.mean(means)), color="k", ls="--", lw=1, label=label)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(args.title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    with open(args.out.with_suffix(".csv"), "w", newline="") as handle:
        writer = csv.DictWriter(handle, ["label", "run", "env_step", "eval_return"])
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {args.out} and {args.out.with_suffix('.csv')}")


if __name__ == "__main__":
    main()
