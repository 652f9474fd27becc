"""Experiment trackers (train.loggers): wandb offline and mlflow's local store get the rows of
metrics.jsonl, a resumed run continues the same tracker run, and a missing extra is one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from csdream_cli.config import load_config
from csdream_cli.errors import ConfigError
from csdream_cli.training import trackers

TINY_REACH = str(Path(__file__).parent / "fixtures" / "tiny_reach2d.yaml")
OFFLINE = {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "MLFLOW_TRACKING_URI": "", "WANDB_DISABLE_GIT": "true"}


def _train(run: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "csdream_cli", "train", "--preset", TINY_REACH, "--run-dir", str(run),
                           "--no-progress", "--set", "train.loggers=[jsonl, wandb, mlflow]", *extra],
                          capture_output=True, text=True, env={**os.environ, **OFFLINE}, timeout=600, check=False)


def _jsonl_numbers(run: Path, key: str) -> dict[int, float]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return {r["step"]: r[key] for r in rows if isinstance(r.get(key), (int, float))}


def test_wandb_and_mlflow_receive_the_rows_of_metrics_jsonl_and_a_resume_continues_the_same_runs(tmp_path):
    pytest.importorskip("wandb", reason="the [wandb] extra")  # CI installs it with [dev]
    pytest.importorskip("mlflow", reason="the [mlflow] extra")
    from mlflow.tracking import MlflowClient

    run = tmp_path / "run"
    proc = _train(run, "--steps", "200")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ids = json.loads((run / "trackers.json").read_text())
    assert not (run / "tb").exists() or not any((run / "tb").iterdir())  # tensorboard left out of train.loggers
    wandb_runs = list((run / "wandb").glob(f"offline-run-*-{ids['wandb']}"))
    assert wandb_runs and (wandb_runs[0] / f"run-{ids['wandb']}.wandb").stat().st_size > 0
    resumed = _train(run, "--steps", "300")
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert json.loads((run / "trackers.json").read_text()) == ids  # the same tracker runs continue
    client = MlflowClient(f"sqlite:///{run / 'mlflow.db'}")
    expected = _jsonl_numbers(run, "episode/return")
    logged = {m.step: m.value for m in client.get_metric_history(ids["mlflow"], "episode/return")}
    assert expected and logged == pytest.approx(expected)
    mlflow_run = client.get_run(ids["mlflow"])
    assert mlflow_run.data.params["train.batch_size"] == "2" and mlflow_run.info.status == "FINISHED"


def test_a_missing_tracker_package_is_one_config_error_naming_its_extra(monkeypatch):
    real = trackers.importlib.util.find_spec
    monkeypatch.setattr(trackers.importlib.util, "find_spec", lambda name: None if name == "wandb" else real(name))
    with pytest.raises(ConfigError, match=r"wandb package is not installed: pip install 'csdream\[wandb\]'"):
        trackers.check_trackers(["jsonl", "tensorboard", "wandb"])
    trackers.check_trackers(["jsonl", "tensorboard"])


@pytest.mark.parametrize(("loggers", "message"), [
    ("[tensorboard]", "must include jsonl"), ("[jsonl, jsonl]", "names a logger twice"), ("[jsonl, comet]", "comet"),
])
def test_train_loggers_must_keep_jsonl_and_name_known_loggers(loggers, message):
    with pytest.raises(ConfigError, match=message):
        load_config(TINY_REACH, [f"train.loggers={loggers}"])
