"""Simulator throughput: agent steps per second of ``dmc`` per distractor, compositor and quality.

``python -m csdream_cli.simulators.bench`` prints a table (``--json``: one JSON line of all rows);
:func:`env_throughput` is the reusable measurement. Kinetics and DAVIS run on small generated
data (mp4 files and JPEG folders made from synthetic clips), so no dataset is needed. Steps use
uniformly random actions; decoding and set-up happen before the clock starts.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

DISTRACTORS: tuple[str, ...] = ("none", "synthetic", "kinetics", "davis", "noise")
COMPOSITORS: tuple[str, ...] = ("segmentation", "color_threshold", "skybox")
QUALITIES: tuple[str, ...] = ("faithful", "fast")


def time_random_steps(env: Any, steps: int, *, warmup: int = 10, seed: int = 0) -> float:
    """Seconds for ``steps`` uniformly random agent steps of ``env`` after ``warmup`` untimed ones.

    Actions are drawn before the clock starts; episodes that end are reset inside the timed loop,
    as in training. ``env`` is left open.
    """
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(max(steps, warmup))]
    env.reset(seed=seed)
    for action in actions[:warmup]:
        env.step(action)
    start = time.perf_counter()
    for action in actions[:steps]:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def env_throughput(
    task: str = "walker-run",
    distractor: str = "none",
    distractor_params: Mapping[str, Any] | None = None,
    *,
    render_quality: str = "faithful",
    image_size: int = 64,
    steps: int = 200,
    warmup: int = 10,
    seed: int = 0,
    simulator: str = "dmc",
    simulator_params: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Time ``steps`` random-action agent steps of one simulator configuration.

    Returns a JSON-serialisable dict: the configuration, ``seconds``, ``agent_steps_per_s`` and
    ``env_steps_per_s`` (agent steps times action repeat). Episodes that end are reset inside the
    timed loop, as in training.
    """
    from . import build_simulator

    params = {"task": task, "render_quality": render_quality, "image_size": image_size, **(simulator_params or {})}
    env = build_simulator(simulator, params, distractor, dict(distractor_params or {}), seed=seed)
    try:
        seconds = time_random_steps(env, steps, warmup=warmup, seed=seed)
        repeat = int(getattr(env, "action_repeat", 1))
        info = getattr(env, "run_info", {})
    finally:
        env.close()
    return {
        "simulator": simulator,
        "task": task,
        "distractor": distractor,
        "compositor": info.get("compositor"),
        "render_quality": render_quality,
        "image_size": image_size,
        "steps": steps,
        "seconds": round(seconds, 4),
        "agent_steps_per_s": round(steps / seconds, 1),
        "env_steps_per_s": round(steps * repeat / seconds, 1),
        "mujoco_gl": info.get("mujoco_gl"),
    }


def make_bench_data(folder: Path, videos: int = 3, frames: int = 90, size: tuple[int, int] = (120, 160)) -> dict[str, Path]:
    """Write small stand-in datasets: ``kinetics/`` (mp4 files) and ``davis/`` (JPEG folders)."""
    from ..distractors.synthetic import SyntheticClip
    from ..distractors.video_io import write_frame_folder
    from ..media import write_mp4

    out = {"kinetics": folder / "kinetics", "davis": folder / "davis"}
    for index in range(videos):
        clip = SyntheticClip(np.random.default_rng(index), size, num_shapes=5)
        images = [clip.frame(t) for t in range(frames)]
        write_mp4(images, out["kinetics"] / f"video{index:02d}.mp4")
        write_frame_folder(out["davis"] / f"video{index:02d}", images)
    return out


def _distractor_params(name: str, compositor: str, data: Mapping[str, Path]) -> dict[str, Any]:
    params: dict[str, Any] = {"compositor": compositor}
    if name in data:
        params["path"] = str(data[name])
    return params


def run_matrix(
    task: str, distractors: list[str], compositors: list[str], qualities: list[str], *,
    steps: int, image_size: int, data: Mapping[str, Path],
) -> list[dict[str, Any]]:
    """:func:`env_throughput` for every combination (``none`` once per quality)."""
    rows = []
    for distractor in distractors:
        for quality in qualities:
            for compositor in ([None] if distractor == "none" else compositors):
                params = {} if compositor is None else _distractor_params(distractor, compositor, data)
                rows.append(env_throughput(task, distractor, params, render_quality=quality,
                                           image_size=image_size, steps=steps))
    return rows


def _table(rows: list[dict[str, Any]]) -> Any:
    from rich.table import Table

    table = Table(title=f"dmc {rows[0]['task']} at {rows[0]['image_size']}x{rows[0]['image_size']} "
                        f"(MUJOCO_GL={rows[0]['mujoco_gl']}, {os.cpu_count()} CPUs)" if rows else "dmc")
    for column in ("distractor", "compositor", "render_quality", "agent steps/s", "env steps/s"):
        table.add_column(column, justify="right" if "steps" in column else "left")
    for row in rows:
        table.add_row(row["distractor"], str(row["compositor"] or "-"), row["render_quality"],
                      f"{row['agent_steps_per_s']:.1f}", f"{row['env_steps_per_s']:.1f}")
    return table


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point of ``python -m csdream_cli.simulators.bench``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="walker-run", help="dmc task (default walker-run)")
    parser.add_argument("--steps", type=int, default=300, help="timed agent steps per row (default 300)")
    parser.add_argument("--image-size", type=int, default=64, help="frame side (default 64)")
    parser.add_argument("--distractors", nargs="+", default=list(DISTRACTORS), choices=DISTRACTORS)
    parser.add_argument("--compositors", nargs="+", default=list(COMPOSITORS),
                        choices=(*COMPOSITORS, "color_threshold_ge"))
    parser.add_argument("--qualities", nargs="+", default=list(QUALITIES), choices=QUALITIES)
    parser.add_argument("--json", action="store_true", help="print one JSON line ({'rows': [...]}) instead of a table")
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    with tempfile.TemporaryDirectory(prefix="csdream-bench-") as tmp:
        data = make_bench_data(Path(tmp)) if {"kinetics", "davis"} & set(args.distractors) else {}
        rows = run_matrix(args.task, args.distractors, args.compositors, args.qualities,
                          steps=args.steps, image_size=args.image_size, data=data)
    if args.json:
        print(json.dumps({"bench": "simulators", "task": args.task, "cpus": os.cpu_count(), "rows": rows}))
    else:
        from rich.console import Console

        Console().print(_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
