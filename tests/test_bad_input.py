"""Bad input, tried as a new user would, through the real ``csdream`` executable.

Every mistake must give one clear ``error:`` line on stderr (warnings about skipped files may
precede it), a non-zero exit and no traceback, and must leave what is already on disk as it was:
a new run folder is not created, an existing run's files keep their bytes.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from rich.console import Console

from csdream_cli.config import resolve_dict, validate
from csdream_cli.config.variants import apply_variant
from csdream_cli.rundir import RunDir
from csdream_cli.training.loop import Trainer

TINY = str(Path(__file__).parent / "fixtures" / "tiny.yaml")
#: a one-episode run with a checkpoint at env step 100 and no update (prefill covers it)
SHORT = ["train.steps=100", "train.prefill=1000", "train.checkpoint_every=100", "train.log_every=50"]


def make_run(path: Path, variant: str) -> Path:
    cfg = validate(apply_variant(resolve_dict(TINY, SHORT), variant))
    run = RunDir.create(path, cfg.to_yaml(), {"world_model": cfg.world_model.name})
    Trainer(cfg, run, torch.device("cpu"), Console(quiet=True)).train(show_progress=False)
    assert run.checkpoint_steps() == [100]
    return path


def write_mp4(path: Path) -> None:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (32, 32))
    for i in range(12):
        writer.write(np.full((32, 32, 3), 20 * i, np.uint8))
    writer.release()
    assert path.stat().st_size > 0


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict[str, Path]:
    """Runs and video folders shared by the cases (each case works on its own copy of a run)."""
    root = tmp_path_factory.mktemp("bad_input")
    videos = root / "videos"
    for name in ("mixed", "corrupt", "no_video"):
        (videos / name).mkdir(parents=True)
    write_mp4(videos / "mixed" / "b_good.mp4")
    for path in (videos / "mixed" / "a_corrupt.mp4", videos / "corrupt" / "clip.mp4"):
        path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    (videos / "no_video" / "notes.txt").write_text("not a video\n")
    (root / "syntax.yaml").write_text("extends: quickstart\ntrain:\n  steps: [100, 200\n  prefill: 5\n")
    (root / "plain_folder").mkdir()
    (root / "plain_folder" / "notes.txt").write_text("hello\n")
    no_ckpt = validate(resolve_dict(TINY, SHORT))
    RunDir.create(root / "no_checkpoint", no_ckpt.to_yaml(), {})
    return {
        "root": root,
        "videos": videos,
        "csrssm": make_run(root / "csrssm", "csdreamer"),
        "rssm": make_run(root / "rssm", "dreamer"),
    }


def snapshot(folder: Path) -> dict[str, bytes]:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).digest() if p.is_file() else b"dir"
            for p in sorted(folder.rglob("*"))}


@dataclass
class Case:
    """One mistake: the command (built from the fixture paths and the case's own folder)."""

    args: Callable[[dict[str, Path], Path], list[str]]
    fragment: str
    code: int = 2
    run: str | None = None  # an existing run the command targets, copied into the case's folder
    setup: Callable[[Path, dict[str, Path]], None] | None = None
    env: dict[str, str] = field(default_factory=dict)
    warnings: bool = False  # 'warning:' lines may precede the error
    may_change: tuple[str, ...] = ()  # files of the run that may change (a run that trained before failing)


def train_new(*extra: str) -> Callable[[dict[str, Path], Path], list[str]]:
    return lambda w, here: ["train", "--preset", TINY, "--run-dir", str(here / "new"), "--no-progress", *extra]


def kinetics(folder: str) -> Callable[[dict[str, Path], Path], list[str]]:
    return lambda w, here: train_new("--set", "simulator.distractor.name=kinetics",
                                     "--set", f"simulator.distractor.path={w['videos'] / folder}")(w, here)


def plant_foreign_checkpoint(run: Path, w: dict[str, Path]) -> None:
    """A csrssm checkpoint, newer than the rssm run's own, in the rssm run."""
    shutil.copy(w["csrssm"] / "checkpoints" / "ckpt_0000000100.pt", run / "checkpoints" / "ckpt_0000000500.pt")


def widen_world_model(run: Path, _w: dict[str, Path]) -> None:
    """Edit config.yaml so the networks no longer have the checkpoint's shapes."""
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["world_model"]["s_deter"] = 32
    (run / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))


_HELD: list = []  # lock handles kept open for the module's lifetime


def hold_lock(run: Path, _w: dict[str, Path]) -> None:
    """Hold the run's lock, as a 'csdream train' still running on it does."""
    import fcntl

    handle = (run / ".lock").open("a")
    fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    _HELD.append(handle)


GPU = torch.cuda.is_available()
NO_SUCH_DEVICE = "cuda:99" if GPU else "cuda"
NO_SUCH_DEVICE_MESSAGE = "only" if GPU else "--device cuda was requested but no CUDA GPU is available"
#: a run that trained and then hit the full disk may have logged and saved episodes; nothing else
TRAINED_FILES = ("run.json", "metrics.jsonl", "tb/")

CASES: dict[str, Case] = {
    "unknown preset": Case(lambda w, here: ["train", "--preset", "walker_rn_gb", "--run-dir", str(here / "new")],
                           "unknown preset 'walker_rn_gb' (did you mean 'walker_run_gb'?)"),
    "missing preset file": Case(lambda w, here: ["train", "--preset", str(here / "nope.yaml"), "--run-dir", str(here / "new")],
                                "nope.yaml' does not exist"),
    "preset YAML syntax error": Case(lambda w, here: ["train", "--preset", str(w["root"] / "syntax.yaml"),
                                                      "--run-dir", str(here / "new")],
                                     "syntax.yaml:4:10: invalid YAML: expected ',' or ']'"),
    "unknown config key": Case(train_new("--set", "train.stpes=5"),
                               "unknown config key 'train.stpes' (did you mean 'steps'?)"),
    "wrong type": Case(train_new("--set", "train.batch_size=abc"), "train.batch_size: expected an integer"),
    "negative steps": Case(train_new("--steps", "-5"), "train.steps: -5 is out of range: must be >= 1"),
    "negative lambda": Case(train_new("--set", "world_model.lambda_mi=-1"), "world_model.lambda_mi: -1 is out of range"),
    "image size the encoder cannot take": Case(train_new("--set", "simulator.image_size=48"),
                                              "image size 48x48x3 is not supported by the CNN encoder"),
    "distractor path does not exist": Case(
        train_new("--set", "simulator.distractor.name=kinetics", "--set", "simulator.distractor.path=/nonexistent"),
        "simulator.distractor.path '/nonexistent' does not exist"),
    "distractor folder without videos": Case(kinetics("no_video"), "no video files"),
    "distractor folder of corrupt videos": Case(kinetics("corrupt"), "none of the 1 video files", warnings=True),
    "eval of a folder that is not a run": Case(lambda w, here: ["eval", str(w["root"] / "plain_folder")],
                                               "is not a csdream run: it has no config.yaml"),
    "probe of a missing folder": Case(lambda w, here: ["probe", str(here / "missing")], "does not exist"),
    "visualize of a run without checkpoint": Case(lambda w, here: ["visualize", str(here / "no_checkpoint")],
                                                  "has no checkpoint yet", run="no_checkpoint"),
    "resume with another world model": Case(
        lambda w, here: ["train", "--preset", TINY, "--run-dir", str(here / "rssm")],
        "was trained with world model 'rssm'; resuming it with 'csrssm' is refused", run="rssm"),
    "train on another world model's checkpoint": Case(
        lambda w, here: ["train", "--run-dir", str(here / "rssm"), "--steps", "600", "--no-progress"],
        "checkpoint ckpt_0000000500.pt was made with world model 'csrssm', but this run uses 'rssm'",
        run="rssm", setup=plant_foreign_checkpoint),
    "eval of another world model's checkpoint": Case(
        lambda w, here: ["eval", str(here / "rssm"), "-n", "1"],
        "checkpoint ckpt_0000000500.pt was made with world model 'csrssm', but this run uses 'rssm'",
        run="rssm", setup=plant_foreign_checkpoint),
    "eval after config.yaml was edited": Case(
        lambda w, here: ["eval", str(here / "csrssm"), "-n", "1"],
        "checkpoint ckpt_0000000100.pt does not fit this run's networks", run="csrssm", setup=widen_world_model),
    "train on a run another process is training": Case(
        lambda w, here: ["train", "--run-dir", str(here / "csrssm"), "--steps", "200", "--no-progress"],
        "is in use by another 'csdream train' process", run="csrssm", setup=hold_lock),
    "full disk while writing a checkpoint": Case(
        lambda w, here: ["train", "--run-dir", str(here / "csrssm"), "--steps", "200", "--no-progress"],
        "ckpt_0000000200.pt: No space left on device; the previous checkpoint ckpt_0000000100.pt is intact",
        code=4, run="csrssm", env={"CSDREAM_FAULT_ENOSPC": ".pt"}, may_change=TRAINED_FILES),
    "full disk while saving an episode": Case(
        lambda w, here: ["train", "--run-dir", str(here / "csrssm"), "--steps", "200", "--no-progress"],
        "No space left on device; the last checkpoint ckpt_0000000100.pt is intact",
        code=4, run="csrssm", env={"CSDREAM_FAULT_ENOSPC": ".npz"}, may_change=TRAINED_FILES),
    "a GPU that is not there": Case(train_new("--device", NO_SUCH_DEVICE), NO_SUCH_DEVICE_MESSAGE),
}


@dataclass
class Outcome:
    """What one case's command did."""

    proc: subprocess.CompletedProcess
    target: Path
    before: dict[str, bytes]


@pytest.fixture(scope="module")
def outcomes(world, tmp_path_factory) -> dict[str, Outcome]:
    """Run every case's command, a few at a time: each is mostly interpreter and torch start-up."""

    def run(name: str) -> Outcome:
        case, here = CASES[name], tmp_path_factory.mktemp("case")
        if case.run is not None:
            shutil.copytree(world.get(case.run, world["root"] / case.run), here / case.run)
            if case.setup is not None:
                case.setup(here / case.run, world)
        target = here / (case.run or "new")
        before = snapshot(target)
        env = {**os.environ, "COLUMNS": "100", **case.env}
        proc = subprocess.run(["csdream", *case.args(world, here)], check=False, capture_output=True, text=True, env=env,
                              timeout=300)
        return Outcome(proc, target, before)

    with ThreadPoolExecutor(max_workers=max(2, min(4, os.cpu_count() or 2))) as pool:
        return dict(zip(CASES, pool.map(run, CASES)))


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_clear_line_and_changes_nothing(name, world, outcomes):
    case, outcome = CASES[name], outcomes[name]
    proc, target, before = outcome.proc, outcome.target, outcome.before
    lines = proc.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("error: ")]
    assert proc.returncode == case.code, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert len(errors) == 1, proc.stderr
    others = [line for line in lines if not line.startswith("error: ")]
    assert (not others) if not case.warnings else all(line.startswith("warning: ") for line in others), proc.stderr
    assert case.fragment in errors[0]
    after = snapshot(target)
    if case.run is None:
        assert not target.exists(), f"a failed new run left {sorted(after)}"
        return
    changed = {k for k in before if after.get(k) != before[k]}
    assert all(k.startswith(case.may_change) for k in changed) if case.may_change else not changed, changed
    assert not [k for k in after if k.endswith(".tmp")]
    if case.may_change:  # the run trained, then a write failed: what it had is still there
        assert set(before) <= set(after)
        assert (target / "metrics.jsonl").read_bytes().startswith(_original(world, case, "metrics.jsonl"))
    else:
        assert set(after) == set(before), sorted(set(after) ^ set(before))


def _original(world: dict[str, Path], case: Case, name: str) -> bytes:
    return (world[case.run] / name).read_bytes()


def test_a_corrupt_video_among_good_ones_is_skipped_with_a_warning(world, tmp_path):
    proc = subprocess.run(  # the exit code is asserted
        ["csdream", "train", "--preset", TINY, "--run-dir", str(tmp_path / "run"), "--no-progress",
         *[arg for item in SHORT for arg in ("--set", item)],
         "--set", "simulator.distractor.name=kinetics", "--set", f"simulator.distractor.path={world['videos'] / 'mixed'}"],
        capture_output=True, text=True, timeout=180,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip().splitlines() == ["warning: skipping unreadable video 'a_corrupt.mp4'"]
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["status"] == "finished" and info["simulator_info"]["distractor"] == "kinetics"
    assert RunDir.open(tmp_path / "run").checkpoint_steps() == [100]
