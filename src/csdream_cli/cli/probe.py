"""``csdream probe RUN_DIR``: KNN R² from s- and c-features to the true agent state (Appendix E.6)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import Progress
from rich.table import Table

from ..errors import CsdreamError
from ..rundir import RunDir, atomic_write_json
from .common import console, handle_errors


@handle_errors
def probe(
    run_dir: Path = typer.Argument(..., help="a run directory made by 'csdream train'"),
    episodes: int = typer.Option(20, "--episodes", "-n", min=1, help="evaluation episodes to collect (the paper: 20)"),
    k: int = typer.Option(5, "--k", min=1, help="neighbours of the KNN regressor"),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="'latest' or the env step of a checkpoint"),
    all_checkpoints: bool = typer.Option(False, "--all-checkpoints", help="R² of every checkpoint on the same data (Figure 16)"),
    data: Path = typer.Option(None, "--data", help="reuse episodes: a probe .npz file or another run's directory (its probe/episodes.npz)"),
    test_fraction: float = typer.Option(0.2, "--test-fraction", min=0.05, max=0.95, help="held-out share of episodes"),
    seed: int = typer.Option(0, "--seed", help="seed of the collected episodes and of the split"),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
) -> None:
    """Fit a KNN regressor from s-features and from c-features to the true state; report held-out R²."""
    from ..analysis.probe import ProbeData, collect, encode, knn_r2
    from ..media import write_png
    from ..simulators import make as make_simulator
    from ..training.build import load_run
    from ..training.device import resolve_device

    torch_device = resolve_device(device)
    run = RunDir.open(run_dir)
    loaded = load_run(run.path, checkpoint, torch_device)
    out_dir = run.inside("probe")
    if data is not None:
        source = data / "probe" / "episodes.npz" if data.is_dir() else data
        if not source.is_file():
            raise CsdreamError(f"--data {data}: no probe dataset there (expected a .npz or a run with probe/episodes.npz)")
        dataset = ProbeData.load(source)
    else:
        env = make_simulator(loaded.cfg, seed=seed + 7, split="eval")
        try:
            with Progress(console=console, transient=True) as bar:
                task = bar.add_task("collecting probe episodes", total=episodes)
                dataset = collect(loaded.agent, env, episodes, seed, torch_device,
                                  progress=lambda i, ret: bar.update(task, completed=i, description=f"collecting (return {ret:.1f})"))
        finally:
            env.close()
        dataset.save(out_dir / "episodes.npz")
    steps = run.checkpoint_steps() if all_checkpoints else [loaded.step]
    results = []
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("probing checkpoints", total=len(steps))
        for step in steps:
            agent = loaded.agent if step == loaded.step else load_run(run.path, step, torch_device).agent
            feats = encode(agent.world_model, dataset, torch_device)
            row = {"step": step, "s_r2": knn_r2(feats["s"], dataset.true_state, k, test_fraction, seed)}
            row["c_r2"] = knn_r2(feats["c"], dataset.true_state, k, test_fraction, seed) if "c" in feats else None
            results.append(row)
            bar.update(task, advance=1)
    summary = {"world_model": loaded.cfg.world_model.name, "k": k, "episodes": int(dataset.image.shape[0]),
               "steps_per_episode": int(dataset.image.shape[1]), "state_dims": len(dataset.state_names),
               "test_fraction": test_fraction, "features": "policy features (h^s, s) and (h^c, c)", "results": results}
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
