"""``csdream visualize RUN_DIR``: Figure 8 -- reconstructions from (s, c), c only, s only, imagined."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import ConfigError
from ..safe_io import atomic_write_json
from .common import command_simulator, console, handle_errors, open_analysed_run


def check_timesteps(text: str | None) -> list[int] | None:
    """``"0,10,20"`` -> [0, 10, 20] (``None``: the default); an empty list or entry, or one that is
    not a non-negative integer, is refused before anything runs."""
    if text is None:
        return None
    parts = [part.strip() for part in text.split(",")]
    if not any(parts):
        raise ConfigError(f"--timesteps '{text}' is empty: give comma-separated steps, e.g. 0,10,20 "
                          "(or leave the option out for 10 evenly spaced steps)")
    for index, part in enumerate(parts, 1):
        if not part.isdigit():
            what = "is empty" if not part else f"'{part}' is not a non-negative integer"
            raise ConfigError(f"--timesteps '{text}': entry {index} {what} (e.g. --timesteps 0,10,20)")
    return [int(part) for part in parts]


def parse_timesteps(text: str | None, length: int, count: int = 10) -> list[int]:
    """``"0,10,20"`` -> [0, 10, 20]; default: ``count`` evenly spaced steps of the trajectory."""
    steps = check_timesteps(text)
    if steps is None:
        import numpy as np

        return sorted(set(np.linspace(0, length - 1, min(count, length)).round().astype(int).tolist()))
    bad = [t for t in steps if not 0 <= t < length]
    if bad:
        raise ConfigError(f"--timesteps {','.join(map(str, bad))}: the trajectory has steps 0..{length - 1}")
    return steps


@handle_errors
def visualize(
    run_dir: Path = typer.Argument(..., help="a run directory made by 'csdream train'"),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="'latest' or the env step of a checkpoint"),
    timesteps: str = typer.Option(None, "--timesteps", help="comma-separated steps shown in the PNG (default: 10 evenly spaced)"),
    length: int = typer.Option(100, "--length", min=6, help="agent steps of the sampled trajectory"),
    context: int = typer.Option(5, "--context", min=1, help="posterior steps before open-loop imagination (the paper: 5)"),
    seed: int = typer.Option(0, "--seed", help="seed of the sampled trajectory"),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
) -> None:
    """Write visualize/<step>.png (rows: truth, joint, c only, s only, imagined; labelled) and an MP4 of the rows."""
    check_timesteps(timesteps)
    analysed = open_analysed_run(run_dir, device)
    out, loaded = analysed.load("visualize", checkpoint)
    bad = [t for t in check_timesteps(timesteps) or [] if t >= length]
    if bad:
        raise ConfigError(f"--timesteps {','.join(map(str, bad))}: beyond --length {length} "
                          f"(the trajectory has steps 0..{length - 1} at most)")
    from ..analysis.visualize import ROW_NAMES, labelled_grid, reconstruction_rows, side_by_side_frames
    from ..media import write_mp4, write_png
    from ..seeding import episode_seed
    from ..training.evaluate import rollout

    torch_device = analysed.device
    env = command_simulator(loaded.cfg, "visualize", seed)
    try:
        episode = rollout(loaded.agent, env, seed=episode_seed(seed, "visualize", 0), record=True, device=torch_device)
    finally:
        env.close()
    arrays = episode.arrays()
    n = min(length, len(arrays["image"]))
    rows = reconstruction_rows(loaded.agent.world_model, arrays["image"][:n], arrays["action"][:n], context, torch_device)
    steps = parse_timesteps(timesteps, n)
    image, layout = labelled_grid(rows, steps, scale=2)
    png = write_png(image, out / f"{loaded.step}.png")
    mp4 = write_mp4(side_by_side_frames(rows), out / f"{loaded.step}.mp4", fps=15, scale=3)
    atomic_write_json(out / f"{loaded.step}.json", {"rows": [ROW_NAMES.get(r, r) for r in rows], "timesteps": steps,
                                                    "context": context, "checkpoint": loaded.checkpoint.name,
                                                    "label_margin": {"left": layout.left, "top": layout.top}})
    console.print("rows: " + " | ".join(ROW_NAMES.get(r, r) for r in rows), highlight=False)
    console.print(f"wrote {png} and {mp4}", highlight=False)
