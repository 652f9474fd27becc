"""``csdream train``: train CsDreamer, its ablations or the DreamerV3 baseline; re-run to resume."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from ..config import ResolvedConfig, load_config, resolve_dict, validate
from ..config.loader import apply_overrides
from ..config.resume import describe_refusal, resume_changes
from ..errors import CsdreamError, RunDirError
from ..rundir import RunDir
from ..training.progress import eval_text
from .common import PRESET_HELP, console, handle_errors, set_option


def default_run_dir(preset: str, seed: int) -> Path:
    return Path("runs") / f"{Path(preset).stem}-seed{seed}"


def resolve_run(
    preset: str | None, overrides: list[str], run_dir: Path | None, seed: int | None, steps: int | None, device: str | None
) -> tuple[ResolvedConfig, Path, bool]:
    """The config and run folder of a ``train`` call, and whether it resumes an existing run."""
    extra = list(overrides)
    if seed is not None:
        extra.append(f"seed={seed}")
    if steps is not None:
        extra.append(f"train.steps={steps}")
    if device is not None:
        extra.append(f"device={device}")
    if run_dir is not None and RunDir.is_run(run_dir):
        run = RunDir.open(run_dir)
        run.check_writable()  # a read-only run: one line before anything is built
        saved = validate(run.config_dict(), source=str(run.config_path))
        base = resolve_dict(preset) if preset is not None else run.config_dict()
        wanted = validate(apply_overrides(base, extra), source=preset or str(run.config_path))
        for section in ("simulator", "world_model"):
            old, new = getattr(saved, section).name, getattr(wanted, section).name
            if old != new:
                raise RunDirError(
                    f"{run.path} was trained with {section.replace('_', ' ')} '{old}'; resuming it with '{new}' "
                    "is refused: use a new --run-dir"
                )
        changed, refused = resume_changes(saved, wanted)
        if refused:
            raise RunDirError(
                describe_refusal(str(run.path), refused, "this command")
                + "; only train.* settings may change on resume: use a new --run-dir"
            )
        for key, (old_v, new_v) in changed.items():
            console.print(f"resume: {key}: {old_v!r} -> {new_v!r}", highlight=False)
        return wanted, run.path, True
    if preset is None:
        raise RunDirError("--preset is required to start a new run (or --run-dir of an existing run to resume it)")
    cfg = load_config(preset, extra)
    path = run_dir if run_dir is not None else default_run_dir(preset, cfg.seed)
    if RunDir.is_run(path):
        return resolve_run(preset, overrides, path, seed, steps, device)
    return cfg, path, False


@handle_errors
def train(
    preset: str = typer.Option(None, "--preset", "-p", help=f"{PRESET_HELP} (not needed to resume an existing --run-dir)"),
    overrides: list[str] = set_option(),
    steps: int = typer.Option(None, "--steps", help="environment steps to train for (sets train.steps)"),
    seed: int = typer.Option(None, "--seed", help="master seed (sets seed)"),
    run_dir: Path = typer.Option(None, "--run-dir", "-o", help="run directory (default: runs/<preset>-seed<seed>); an "
                                                               "existing one is resumed"),
    device: str = typer.Option(None, "--device", help="auto | cpu | cuda (default: the config's, auto)"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show the progress bar"),
) -> None:
    """Train a world model and agent; running the same command again resumes from the last checkpoint."""
    cfg, path, resuming = resolve_run(preset, overrides, run_dir, seed, steps, device)
    if not resuming:  # (a run to resume was checked when resolve_run opened it)
        RunDir.check_new(path)
    # torch is imported only now: a bad config, preset or run folder is one line without it
    from ..training.device import resolve_device
    from ..training.loop import Trainer

    torch_device = resolve_device(cfg.device)
    # Build the simulator and the agent, and read the checkpoint to resume, before anything is
    # written: a missing video folder, an image size the encoder cannot take or a checkpoint of
    # another world model fails here, leaving no half-made run folder and an existing one as it was.
    trainer = Trainer(cfg, RunDir(path), torch_device, console)
    # SIGINT/SIGTERM stop gracefully until the outcome is recorded: one that comes after the final
    # checkpoint is written cannot turn a stopped run into an interrupted one
    with trainer.stop.handling():
        summary, run = _train(trainer, cfg, path, preset, resuming, torch_device, progress)
        finished = summary["env_steps"] >= cfg.train.steps and not summary.get("stopped_by")
        _mark(run, status="finished" if finished else "stopped", env_steps=summary["env_steps"],
              updates=summary["updates"], episodes=summary["episodes"])
        _print_summary(summary)


def _train(trainer: Any, cfg: ResolvedConfig, path: Path, preset: str | None, resuming: bool, torch_device: Any,
           progress: bool) -> tuple[dict[str, Any], RunDir]:
    """Resume or create the run, train it under its lock; the summary and the run."""
    from ..training.signals import TrainingInterrupted

    # agent.precision as resolved for this device (auto: bf16 where the hardware computes it natively)
    precision = {"precision": trainer.agent.cfg.precision, "precision_reason": trainer.agent.precision_reason}
    try:
        if resuming:
            console.print(f"resuming run [bold]{path}[/]", highlight=False, soft_wrap=True)
            trainer.resume()
            run = trainer.run
        else:
            run = RunDir.create(
                path,
                cfg.to_yaml(),
                {"preset": preset, "seed": cfg.seed, "device": str(torch_device),
                 "world_model": cfg.world_model.name, "simulator": cfg.simulator.name,
                 "distractor": cfg.distractor.name},
            )
            console.print(f"new run [bold]{path}[/] ({cfg.world_model.name} on {cfg.simulator.name}, "
                          f"device {torch_device})", highlight=False, soft_wrap=True)
        console.print(f"precision {precision['precision']}: {escape(precision['precision_reason'])}",
                      highlight=False, soft_wrap=True)
        with run.lock():
            run.update_info(**precision)
            run.update_info(simulator_info=getattr(trainer.env, "run_info", {}), device=str(torch_device),
                            eval_policy=cfg.train.eval_policy, status="running", clear=("error",))
            try:
                summary = {**trainer.train(cfg.train.steps, show_progress=progress), **precision}
            except CsdreamError as exc:
                _mark(run, status="interrupted" if isinstance(exc, TrainingInterrupted) else "failed", error=str(exc))
                raise
    finally:
        trainer.close()
    return summary, run


def _mark(run: RunDir, **fields: Any) -> None:
    """Record the run's status in ``run.json``; a failure to (a full disk) must not hide the real outcome."""
    try:
        run.update_info(**fields)
    except OSError as exc:
        console.print(f"[yellow]warning: could not update {run.info_path}: {exc.strerror or exc}[/]", highlight=False)


def _print_summary(summary: dict[str, Any]) -> None:
    table = Table(title="training summary", show_header=False)
    for key in ("run_dir", "env_steps", "updates", "episodes", "last_return", "resumed_from", "skipped_updates",
                "seconds", "precision", "precision_reason"):
        value = summary.get(key)
        if isinstance(value, float):
            value = f"{value:.2f}"
        table.add_row(key, str(value))
    metrics = summary.get("final_metrics", {})
    for key in ("wm/loss", "wm/mi_upper_bound"):
        if key in metrics:
            table.add_row(key, f"{metrics[key]:.4g}")
    if "eval/return_mean" in metrics:
        table.add_row(f"last evaluation ({summary.get('eval_policy', 'sample')} actions)", eval_text(metrics))
    console.print(table)
    if summary.get("stopped_by"):
        console.print(
            f"stopped by {summary['stopped_by']} at env step {summary['env_steps']}; a checkpoint was written. "
            f"Resume with: csdream train --run-dir {summary['run_dir']}",
            highlight=False, soft_wrap=True,
        )
    console.print(json.dumps({k: summary[k] for k in ("run_dir", "env_steps", "updates", "episodes")}), highlight=False)
