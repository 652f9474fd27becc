"""``csdream probe RUN_DIR``: KNN R² from s- and c-features to the true agent state (Appendix E.6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.progress import Progress
from rich.table import Table

from ..errors import ConfigError, CsdreamError, did_you_mean
from ..rundir import RunDir, atomic_write_json
from ..seeding import command_simulator_seed
from .common import console, handle_errors


@handle_errors
def probe(
    run_dir: Path = typer.Argument(..., help="a run directory made by 'csdream train'"),
    episodes: int = typer.Option(20, "--episodes", "-n", min=1, help="evaluation episodes to collect (the paper: 20)"),
    k: int = typer.Option(5, "--k", min=1, help="neighbours of the KNN regressor"),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="'latest' or the env step of a checkpoint"),
    all_checkpoints: bool = typer.Option(False, "--all-checkpoints", help="R² of every checkpoint on the same data (Figure 16)"),
    data: Path = typer.Option(None, "--data", help="probe on fixed data: another run's directory (its training "
                                                   "episodes, see --episodes-from) or a probe .npz file"),
    episodes_from: str = typer.Option(
        "auto", "--episodes-from",
        help="replay: the last --last training episodes of the --data run (or of RUN_DIR), as the paper (E.6) | "
        "rollout: collect --episodes new episodes with the checkpoint's policy (or reuse the --data run's probe/episodes.npz) | "
        "auto: replay with --data RUN or --all-checkpoints, else rollout"),
    last: int = typer.Option(20, "--last", min=1, help="training episodes read in replay mode (the paper: the last 20)"),
    test_fraction: float = typer.Option(0.2, "--test-fraction", min=0.05, max=0.95, help="held-out share of episodes"),
    seed: int = typer.Option(0, "--seed", help="seed of the collected episodes and of the split"),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
) -> None:
    """Fit a KNN regressor from s-features and from c-features to the true state; report held-out R²."""
    import numpy as np

    from ..analysis.probe import ProbeData, collect, encode, knn_r2_by_dimension
    from ..media import write_png
    from ..simulators import make as make_simulator
    from ..training.build import load_run
    from ..training.device import resolve_device

    torch_device = resolve_device(device)
    run = RunDir.open(run_dir)
    mode = _data_mode(episodes_from, data, all_checkpoints)
    out_dir = run.output("probe")  # a file in its place, a read-only run: one line before any work
    loaded = load_run(run.path, checkpoint, torch_device)
    if mode == "replay":
        source_run = RunDir.open(data) if data is not None else run
        dataset = ProbeData.from_replay(source_run.replay, last)
        data_info = {"source": "replay", "run": str(source_run.path), "last": last}
        console.print(f"probe data: the last {dataset.image.shape[0]} training episodes of {source_run.path}",
                      highlight=False, soft_wrap=True)
    elif data is not None:
        source = data / "probe" / "episodes.npz" if data.is_dir() else data
        if not source.is_file():
            raise CsdreamError(f"--data {data}: no probe dataset there (expected a .npz or a run with probe/episodes.npz)")
        dataset = ProbeData.load(source)
        data_info = {"source": "file", "path": str(source)}
    else:
        longest = getattr(loaded.cfg.simulator.params, "episode_length", None)
        if isinstance(longest, int):  # refuse an impossible --k before collecting anything
            _check_k(k, episodes, longest + 1, test_fraction, "at most ")
        env = make_simulator(loaded.cfg, seed=command_simulator_seed(seed, "probe"), split="eval")
        try:
            with Progress(console=console, transient=True) as bar:
                task = bar.add_task("collecting probe episodes", total=episodes)
                dataset = collect(loaded.agent, env, episodes, seed, torch_device,
                                  progress=lambda i, ret: bar.update(task, completed=i,
                                                                     description=f"collecting (return {ret:.1f})"))
        finally:
            env.close()
        data_info = {"source": "rollout", "policy": "mode", "checkpoint_step": loaded.step,
                     "note": "episodes of the probed policy itself: the paper warns R² is artificially high on them"}
    _check_k(k, dataset.image.shape[0], dataset.image.shape[1], test_fraction)
    if data_info["source"] == "rollout":
        dataset.save(out_dir / "episodes.npz")
    steps = run.checkpoint_steps() if all_checkpoints else [loaded.step]
    results = []
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("probing checkpoints", total=len(steps))
        for step in steps:
            agent = loaded.agent if step == loaded.step else load_run(run.path, step, torch_device).agent
            feats = encode(agent.world_model, dataset, torch_device)
            row: dict[str, Any] = {"step": step}
            for latent in ("s", "c"):
                if latent not in feats:
                    row[f"{latent}_r2"] = None
                    continue
                by_dim = knn_r2_by_dimension(feats[latent], dataset.true_state, k, test_fraction, seed)
                row[f"{latent}_r2"] = float(np.mean(list(by_dim.values())))
                row[f"{latent}_r2_by_state"] = {dataset.state_names[j]: v for j, v in by_dim.items()}
            results.append(row)
            bar.update(task, advance=1)
    summary = {"world_model": loaded.cfg.world_model.name, "k": k, "episodes": int(dataset.image.shape[0]),
               "steps_per_episode": int(dataset.image.shape[1]), "state_dims": len(dataset.state_names),
               "test_fraction": test_fraction, "features": "policy features (h^s, s) and (h^c, c)", "data": data_info,
               "results": results}
    name = "r2_curve" if all_checkpoints else f"r2_{loaded.step}"
    atomic_write_json(out_dir / f"{name}.json", summary)
    table = Table(title=f"KNN R² to the true state (k={k}, {summary['episodes']} episodes)")
    for col in ("checkpoint step", "R² from s", "R² from c"):
        table.add_column(col)
    for row in results:
        table.add_row(str(row["step"]), f"{row['s_r2']:.3f}", "-" if row["c_r2"] is None else f"{row['c_r2']:.3f}")
    console.print(table)
    if all_checkpoints:
        write_png(_curve_png(results), out_dir / "r2_curve.png")
    console.print(f"wrote {out_dir / (name + '.json')}", highlight=False)


def _check_k(k: int, episodes: int, steps: int, test_fraction: float, bound: str = "") -> None:
    """Refuse a ``--k`` above the number of points the regressor is fitted on (it would be capped)."""
    from ..analysis.probe import fitted_points, held_out_episodes

    points = fitted_points(episodes, steps, test_fraction)
    if k > points:
        fitted = (f"{episodes - held_out_episodes(episodes, test_fraction)} of {episodes} episodes" if episodes > 1
                  else f"the first {1 - test_fraction:.0%} of 1 episode")
        raise ConfigError(
            f"--k {k} is more than the KNN regressor can use: it is fitted on {bound}{points} points ({fitted}, "
            f"{bound}{steps} steps each); use --k {max(points, 1)} or less, or more --episodes"
        )


def _data_mode(episodes_from: str, data: Path | None, all_checkpoints: bool) -> str:
    """``replay`` or ``rollout`` from ``--episodes-from`` (see its help), or a one-line error."""
    modes = ("auto", "replay", "rollout")
    if episodes_from not in modes:
        raise ConfigError(f"--episodes-from '{episodes_from}' is not one of {', '.join(modes)}"
                          f"{did_you_mean(episodes_from, modes)}")
    if episodes_from == "replay" and data is not None and not data.is_dir():
        raise ConfigError(f"--episodes-from replay reads a run's training episodes, and --data {data} is not a run directory")
    if episodes_from != "auto":
        return episodes_from
    if data is not None:
        return "replay" if RunDir.is_run(data) else "rollout"
    return "replay" if all_checkpoints else "rollout"


def _curve_png(results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=120)
    steps = [r["step"] for r in results]
    ax.plot(steps, [r["s_r2"] for r in results], "o-", label="s (task-relevant)")
    if results[0]["c_r2"] is not None:
        ax.plot(steps, [r["c_r2"] for r in results], "s-", label="c (task-irrelevant)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("R² to true state")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image
