"""``csdream eval RUN_DIR``: deterministic evaluation episodes, optionally on held-out videos."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer
from rich.progress import Progress
from rich.table import Table

from ..errors import ConfigError, did_you_mean
from ..safe_io import atomic_write_json
from .common import command_simulator, console, handle_errors, open_analysed_run


def _check_split(cfg, split: str) -> None:
    if split not in ("train", "eval"):
        raise ConfigError(f"--distractor-split '{split}' is not 'train' or 'eval'")
    if split == "eval" and getattr(cfg.distractor.params, "split_ratio", None) is None:
        raise ConfigError(
            f"this run's distractor '{cfg.distractor.name}' has no train/eval split "
            "(simulator.distractor.split_ratio is null), so there are no held-out videos; use --distractor-split train"
        )


POLICIES = ("sample", "mode")


def result_stem(step: int, policy: str, run_policy: str, distractor_split: str) -> str:
    """File name (without suffix) of an evaluation's results in ``eval/``: ``<step>`` for the run's
    own policy on the training videos, with ``-<policy>`` and ``-eval-split`` added otherwise, so
    evaluations of one checkpoint in different ways never overwrite each other."""
    stem = str(step)
    if policy != run_policy:
        stem += f"-{policy}"
    if distractor_split == "eval":
        stem += "-eval-split"
    return stem


def _policy(policy: str | None, explore: bool, default: str) -> str:
    """The evaluation's action choice: ``--policy``, ``--explore`` (= sample), else the run's default."""
    if policy is None:
        return "sample" if explore else default
    if policy not in POLICIES:
        raise ConfigError(f"--policy '{policy}' is not one of {', '.join(POLICIES)}{did_you_mean(policy, POLICIES)}")
    if explore and policy != "sample":
        raise ConfigError(f"--explore samples actions, and --policy {policy} asks for the mode: give one of them")
    return policy


@handle_errors
def evaluate(
    run_dir: Path = typer.Argument(..., help="a run directory made by 'csdream train'"),
    episodes: int = typer.Option(10, "--episodes", "-n", min=1, help="evaluation episodes"),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="'latest' or the env step of a checkpoint"),
    video: bool = typer.Option(False, "--video", help="also write an MP4 of the first episode (what the agent saw)"),
    seed: int = typer.Option(None, "--seed", help="evaluation seed (default: the run's seed)"),
    distractor_split: str = typer.Option("train", "--distractor-split", help="train | eval: background videos to use "
                                                                             "(Appendix E.4)"),
    policy: str = typer.Option(None, "--policy", help="sample | mode: how actions are chosen (default: the run's "
                                                      "train.eval_policy)"),
    explore: bool = typer.Option(False, "--explore", help="the same as --policy sample"),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
) -> None:
    """Evaluate a checkpoint: prints mean ± std return and writes eval/<step>.json (and .mp4 with --video);
    ``eval/<step>-<policy>.json`` for a ``--policy`` other than the run's, ``...-eval-split`` for the held-out videos.

    Actions are sampled from the policy (DreamerV3 v1) or its mode, as the run's ``train.eval_policy``
    says unless ``--policy`` does; the JSON records which (``policy``)."""
    from ..config import validate
    from ..media import write_mp4
    from ..seeding import episode_seed

    analysed = open_analysed_run(run_dir, device)
    run = analysed.run
    cfg = validate(run.config_dict())
    _check_split(cfg, distractor_split)
    policy = _policy(policy, explore, cfg.train.eval_policy)
    _, loaded = analysed.load("eval", checkpoint)
    torch_device = analysed.device
    seed = cfg.seed if seed is None else seed
    import torch

    torch.manual_seed(seed)  # the latent samples of the filter (and sampled actions): same seed, same returns
    env = command_simulator(cfg, "eval", seed, split="eval" if distractor_split == "eval" else "train")
    returns, lengths, first = [], [], None
    try:
        with Progress(console=console, transient=True) as progress:
            task = progress.add_task(f"eval {loaded.checkpoint.name}", total=episodes)
            for i in range(episodes):
                from ..training.evaluate import rollout

                ep = rollout(loaded.agent, env, seed=episode_seed(seed, f"evalcmd-{distractor_split}", i),
                             explore=policy == "sample", record=video and i == 0, device=torch_device)
                returns.append(ep.total_reward)
                lengths.append(ep.length)
                if i == 0:
                    first = ep
                progress.update(task, advance=1, description=f"eval: last return {ep.total_reward:.1f}")
    finally:
        env.close()
    result = {
        "checkpoint": loaded.checkpoint.name,
        "step": loaded.step,
        "episodes": episodes,
        "returns": returns,
        "lengths": lengths,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "distractor_split": distractor_split,
        "policy": policy,
        "seed": seed,
    }
    stem = result_stem(loaded.step, policy, cfg.train.eval_policy, distractor_split)
    out = run.inside(f"eval/{stem}.json")
    if video and first is not None and first.frames:
        path = write_mp4(first.frames, run.inside(f"eval/{stem}.mp4"), fps=30, scale=4)
        result["video"] = str(path.relative_to(run.path.resolve()))
    atomic_write_json(out, result)
    table = Table(title=f"evaluation of {run.path} at step {loaded.step}")
    for col in ("episodes", "return (mean ± std)", "min", "max", "split", "actions"):
        table.add_column(col)
    table.add_row(str(episodes), f"{result['return_mean']:.1f} ± {result['return_std']:.1f}",
                  f"{min(returns):.1f}", f"{max(returns):.1f}", distractor_split, policy)
    console.print(table)
    console.print(f"wrote {out}" + (f" and {result['video']}" if "video" in result else ""), highlight=False)
