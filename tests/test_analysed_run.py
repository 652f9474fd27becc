"""How ``csdream eval``, ``probe`` and ``visualize`` open the run they analyse
(:func:`csdream_cli.cli.common.open_analysed_run`): the device's name, the folder, the output folder,
the device itself (torch is imported from here on), the checkpoint, then each command's own
simulator seed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from rich.console import Console

from csdream_cli.cli.common import command_simulator, open_analysed_run
from csdream_cli.config import resolve_dict, validate
from csdream_cli.errors import CsdreamError, RunDirError
from csdream_cli.rundir import RunDir
from csdream_cli.seeding import COMMAND_SIMULATOR_OFFSETS
from csdream_cli.simulators import make as make_simulator
from csdream_cli.training.loop import Trainer

TINY = str(Path(__file__).parent / "fixtures" / "tiny.yaml")
#: a one-episode run with a checkpoint at env step 100 and no update (prefill covers it)
SHORT = ["train.steps=100", "train.prefill=1000", "train.checkpoint_every=100", "train.log_every=50"]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    cfg = validate(resolve_dict(TINY, SHORT))
    run = RunDir.create(tmp_path_factory.mktemp("analysed") / "run", cfg.to_yaml(), {})
    Trainer(cfg, run, torch.device("cpu"), Console(quiet=True)).train(show_progress=False)
    return run.path


def test_the_device_is_checked_before_the_folder(tmp_path):
    with pytest.raises(CsdreamError, match="unknown device 'tpu'"):
        open_analysed_run(tmp_path / "missing", "tpu")
    with pytest.raises(RunDirError, match="does not exist"):
        open_analysed_run(tmp_path / "missing", "cpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a CUDA GPU")
def test_a_gpu_that_is_not_there_is_refused_after_the_folders_and_before_the_checkpoint(tmp_path):
    cfg = validate(resolve_dict(TINY, SHORT))
    path = RunDir.create(tmp_path / "run", cfg.to_yaml(), {}).path  # no checkpoint yet
    analysed = open_analysed_run(path, "cuda")  # a device name: checked without torch
    (path / "eval").write_text("")
    with pytest.raises(CsdreamError, match="exists and is not a folder"):
        analysed.load("eval", "latest")
    (path / "eval").unlink()
    with pytest.raises(CsdreamError, match="--device cuda was requested but no CUDA GPU is available"):
        analysed.load("eval", "latest")


def test_the_output_folder_is_checked_before_the_checkpoint_is_looked_for(tmp_path):
    cfg = validate(resolve_dict(TINY, SHORT))
    path = RunDir.create(tmp_path / "run", cfg.to_yaml(), {}).path  # no checkpoint yet
    (path / "eval").write_text("")
    analysed = open_analysed_run(path, "cpu")
    with pytest.raises(CsdreamError, match="exists and is not a folder"):
        analysed.load("eval", "latest")
    (path / "eval").unlink()
    with pytest.raises(RunDirError, match="has no checkpoint yet"):
        analysed.load("eval", "latest")


def test_load_gives_the_checked_output_folder_and_the_checkpoint_on_the_device(short_run):
    analysed = open_analysed_run(short_run, "cpu")
    out, loaded = analysed.load("probe", "latest")
    assert out == (short_run / "probe").resolve()
    assert loaded.step == 100 and loaded.checkpoint.name == "ckpt_0000000100.pt"
    assert loaded.agent.device == torch.device("cpu") == analysed.device
    assert analysed.load_checkpoint(100).checkpoint == loaded.checkpoint


def test_each_command_rolls_out_in_a_simulator_of_its_own_seed(short_run):
    cfg = open_analysed_run(short_run, "cpu").load_checkpoint("latest").cfg

    def first_frame(env) -> np.ndarray:
        try:
            return env.reset()[0]
        finally:
            env.close()

    frames = {}
    for command, offset in COMMAND_SIMULATOR_OFFSETS.items():
        frames[command] = first_frame(command_simulator(cfg, command, 3))
        np.testing.assert_array_equal(frames[command], first_frame(make_simulator(cfg, seed=3 + offset, split="eval")))
    assert not np.array_equal(frames["eval"], frames["probe"])
    train_split = first_frame(command_simulator(cfg, "eval", 3, split="train"))
    np.testing.assert_array_equal(train_split, first_frame(make_simulator(cfg, seed=4, split="train")))
