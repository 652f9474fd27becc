"""Evaluations during training say how they chose actions and stand next to a random policy's return."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

TINY_REACH = str(Path(__file__).parent / "fixtures" / "tiny_reach2d.yaml")


def _train(run: Path, *extra: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(["csdream", "train", "--preset", TINY_REACH, "--run-dir", str(run), "--no-progress", *extra],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_every_evaluation_is_reported_next_to_the_random_policy_measured_once(tmp_path):
    run = tmp_path / "run"
    proc = _train(run)
    baseline = json.loads((run / "eval" / "random_policy.json").read_text())
    assert baseline["episodes"] == 3 and baseline["policy"] == "uniform random"
    evaluated = [r for r in _rows(run) if "eval/return_mean" in r]
    assert evaluated and all(r["eval/random_return_mean"] == pytest.approx(baseline["return_mean"]) for r in evaluated)
    assert "random policy" in proc.stdout and "sample actions" in proc.stdout
    assert json.loads((run / "run.json").read_text())["eval_policy"] == "sample"
    # resumed (longer): the baseline is read back, not measured again
    written = (run / "eval" / "random_policy.json").stat().st_mtime_ns
    _train(run, "--steps", "450")
    assert (run / "eval" / "random_policy.json").stat().st_mtime_ns == written


def test_eval_policy_mode_is_what_the_run_records(tmp_path):
    run = tmp_path / "run"
    proc = _train(run, "--set", "train.eval_policy=mode", "--set", "train.random_baseline_episodes=0")
    assert json.loads((run / "run.json").read_text())["eval_policy"] == "mode"
    assert "mode actions" in proc.stdout and not (run / "eval" / "random_policy.json").exists()
    assert all("eval/random_return_mean" not in r for r in _rows(run))
