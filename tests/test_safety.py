"""Safety: checkpoints never run code, plugins load only when chosen, runs never write outside.

* Checkpoints are read with ``torch.load(weights_only=True)``: one that pickles a Python object
  (a class instance, ``os.system``) is refused with one line, and none of it runs.
* A plugin module is imported only when its plugin is selected (or listed).
* Commands write only inside the run directory: a subfolder that leads outside (a symlink planted
  in a downloaded run) is refused before anything is written.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import torch
from rich.console import Console

from csdream_cli.config import load_config
from csdream_cli.errors import RunDirError
from csdream_cli.rundir import RunDir
from csdream_cli.training.checkpoint import load_checkpoint
from csdream_cli.training.loop import Trainer

TINY = str(Path(__file__).parent / "fixtures" / "tiny.yaml")
SHORT = ["train.steps=100", "train.prefill=1000", "train.checkpoint_every=100", "train.log_every=50"]


class RunsAShellCommand:
    """Unpickling this calls ``os.system(command)``: what a malicious checkpoint would do."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class PlainObject:
    """An ordinary class instance: not a tensor or plain container either."""


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).digest() if p.is_file() else b"dir"
            for p in sorted(folder.rglob("*"))}


def run_csdream(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["csdream", *args], check=False, capture_output=True, text=True, timeout=300)


def run_concurrently(commands: list[list[str]]) -> list[subprocess.CompletedProcess]:
    """Several ``csdream`` commands at once (each is mostly interpreter and torch start-up)."""
    with ThreadPoolExecutor(max_workers=max(2, min(4, os.cpu_count() or 2))) as pool:
        return list(pool.map(lambda args: run_csdream(*args), commands))


def assert_one_error_line(proc: subprocess.CompletedProcess, fragment: str) -> str:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert fragment in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A one-episode run with a checkpoint at env step 100."""
    path = tmp_path_factory.mktemp("safety") / "run"
    cfg = load_config(TINY, SHORT)
    run = RunDir.create(path, cfg.to_yaml(), {})
    Trainer(cfg, run, torch.device("cpu"), Console(quiet=True)).train(show_progress=False)
    return path


@pytest.fixture
def run_copy(trained, tmp_path) -> Path:
    shutil.copytree(trained, tmp_path / "run")
    return tmp_path / "run"


def test_a_checkpoint_that_would_run_code_is_refused_and_never_runs_it(run_copy, tmp_path):
    marker = tmp_path / "pwned"
    evil = {"format": 1, "agent": RunsAShellCommand(f"touch {marker}"), "counters": {}, "rng": {}}
    torch.save(evil, run_copy / "checkpoints" / "ckpt_0000000500.pt")
    before = snapshot(run_copy)

    refused = "ckpt_0000000500.pt was refused: it contains a pickled Python object (posix.system)"
    evaluated, resumed = run_concurrently([["eval", str(run_copy), "-n", "1"],
                                           ["train", "--run-dir", str(run_copy), "--steps", "600", "--no-progress"]])
    line = assert_one_error_line(evaluated, refused)
    assert "weights_only=True" in line
    line = assert_one_error_line(resumed, refused)
    assert "to resume from the previous checkpoint ckpt_0000000100.pt, move ckpt_0000000500.pt out of" in line
    assert not marker.exists(), "the checkpoint's code ran"
    assert snapshot(run_copy) == before


def test_a_checkpoint_holding_a_class_instance_is_refused(tmp_path):
    path = tmp_path / "ckpt_0000000001.pt"
    torch.save({"format": 1, "agent": {"weights": PlainObject()}, "counters": {}, "rng": {}}, path)
    with pytest.raises(RunDirError, match=r"was refused: it contains a pickled Python object \(.*PlainObject\)") as info:
        load_checkpoint(path)
    assert "\n" not in str(info.value)


def test_own_checkpoints_hold_only_tensors_and_plain_containers(trained):
    data = torch.load(RunDir.open(trained).latest_checkpoint(), weights_only=True)
    assert {"format", "world_model", "simulator", "agent", "counters", "rng"} <= set(data)


def _modules_after(code: str) -> set[str]:
    script = f"import sys, json\n{code}\nprint(json.dumps(sorted(m for m in sys.modules if m.startswith('csdream_cli'))))"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=120)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.fixture(scope="module")
def after_load_config() -> set[str]:
    """The csdream modules imported by ``load_config('walker_run_clean')`` in a fresh interpreter."""
    return _modules_after("from csdream_cli.config import load_config\nload_config('walker_run_clean')")


def test_only_the_selected_distractor_plugin_is_imported(after_load_config):
    assert "csdream_cli.distractors.none" in after_load_config
    for plugin in ("davis", "kinetics", "synthetic", "noise"):
        assert f"csdream_cli.distractors.{plugin}" not in after_load_config


def test_only_the_selected_world_model_plugin_is_imported(after_load_config):
    assert "csdream_cli.world_models.plugins.csrssm" in after_load_config
    assert "csdream_cli.world_models.plugins.rssm" not in after_load_config
    # its model module (torch) is imported when a model is built, not to validate a config
    assert "csdream_cli.world_models.csrssm" not in after_load_config


def test_listing_plugins_imports_them_and_selecting_one_imports_only_it():
    listed = _modules_after("from csdream_cli import registry\nregistry.list_plugins(['distractor'])")
    assert {"csdream_cli.distractors.davis", "csdream_cli.distractors.kinetics"} <= listed
    names_only = _modules_after("from csdream_cli import registry\nregistry.names('distractor')")
    assert not any(m.startswith("csdream_cli.distractors.") and m != "csdream_cli.distractors.base" for m in names_only)


ESCAPES = {"eval": "eval", "probe": "probe", "visualize": "visualize", "train": "checkpoints"}


@pytest.fixture(scope="module")
def escapes(trained, tmp_path_factory) -> dict[str, tuple[subprocess.CompletedProcess, Path, Path, dict, dict]]:
    """Each command on a copy of the run whose ``folder`` is a symlink to a folder outside it."""
    cases, commands = {}, []
    for command, folder in ESCAPES.items():
        here = tmp_path_factory.mktemp(f"escape_{command}")
        run, outside = here / "run", here / "outside"
        shutil.copytree(trained, run)
        outside.mkdir()
        if (run / folder).exists():
            (run / folder).rename(outside / folder)  # keep what was there, reachable through the link
            (run / folder).symlink_to(outside / folder)
        else:
            (run / folder).symlink_to(outside)
        cases[command] = (run, outside, snapshot(outside), snapshot(run))
        if command == "train":
            commands.append(["train", "--run-dir", str(run), "--steps", "200", "--no-progress"])
        else:
            commands.append([command, str(run), *(["-n", "1"] if command != "visualize" else [])])
    return {command: (proc, *cases[command]) for command, proc in zip(ESCAPES, run_concurrently(commands))}


@pytest.mark.parametrize("command", list(ESCAPES))
def test_a_run_folder_leading_outside_the_run_is_refused_before_writing(command, escapes):
    proc, run, outside, before_outside, before_run = escapes[command]
    assert_one_error_line(proc, f"path '{ESCAPES[command]}' would write outside the run directory")
    assert snapshot(outside) == before_outside and snapshot(run) == before_run
