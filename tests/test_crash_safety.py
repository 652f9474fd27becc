"""Kill ``csdream train`` at any moment and lose nothing; stop cleanly on signals and on NaNs.

The kill and signal tests drive the real executable in a subprocess. The fault hook
``CSDREAM_FAULT_SLOW_WRITE=<suffix>:<seconds>`` makes matching atomic writes pause half-way, so a
kill can land while an episode or a checkpoint is being written.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

TINY = Path(__file__).parent / "fixtures" / "tiny.yaml"
EPISODE = re.compile(r"^ep_(\d+)_(\d+)_(\d+)\.npz$")
CKPT = re.compile(r"^ckpt_(\d+)\.pt$")


def train_command(run_dir: Path, steps: int, *extra: str) -> list[str]:
    return ["csdream", "train", "--preset", str(TINY), "--run-dir", str(run_dir), "--no-progress",
            "--steps", str(steps), "--set", "train.checkpoint_every=100", "--set", "train.log_every=50",
            "--set", "train.train_ratio=4", *extra]


def start(command: list[str], log: Path, **env: str) -> subprocess.Popen:
    out = log.open("w")
    return subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, **env})


def wait_for(what: str, condition: Callable[[], bool], proc: subprocess.Popen, log: Path, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None:
            pytest.fail(f"csdream exited ({proc.returncode}) before {what}:\n{log.read_text()}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"timed out waiting for {what}:\n{log.read_text()}")
        time.sleep(0.01)


def kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)


def episodes(run: Path) -> dict[str, str]:
    """Finished episode files and their SHA-256."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((run / "replay").iterdir()) if EPISODE.match(p.name)}


def complete_checkpoints(run: Path) -> list[str]:
    folder = run / "checkpoints"
    return sorted(p.name for p in folder.iterdir() if CKPT.match(p.name)) if folder.is_dir() else []


def temporaries(run: Path) -> list[Path]:
    return list(run.rglob("*.tmp"))


def metric_rows(run: Path, allow_torn_last: bool = False) -> list[dict]:
    lines = (run / "metrics.jsonl").read_text().splitlines() if (run / "metrics.jsonl").exists() else []
    rows = []
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            assert allow_torn_last and i == len(lines) - 1, f"broken metrics line {i}: {line!r}"
    return rows


def assert_every_file_loads(run: Path) -> None:
    """No complete file in the run is truncated: every checkpoint, episode, JSON and YAML loads."""
    for path in run.rglob("*"):
        if path.name.endswith(".tmp") or not path.is_file():
            continue
        if path.suffix == ".pt":
            data = torch.load(path, weights_only=True)
            assert {"agent", "counters", "rng"} <= set(data)
        elif path.suffix == ".npz":
            with np.load(path) as data:
                assert len(data["reward"]) == len(data["image"]) > 0
        elif path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".yaml":
            assert isinstance(yaml.safe_load(path.read_text()), dict)


def assert_episodes_exactly_once(run: Path) -> None:
    names = list(episodes(run))
    indices = [int(EPISODE.match(n).group(1)) for n in names]
    steps = [int(EPISODE.match(n).group(2)) for n in sorted(names)]
    assert sorted(indices) == list(range(len(indices))), f"missing or duplicate episode indices: {names}"
    assert steps == sorted(set(steps)), f"episode env steps repeat: {names}"


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_nothing(tmp_path):
    """SIGKILL during prefill (mid episode write), during updates and mid checkpoint write; each
    re-run of the same command resumes from the newest complete checkpoint and keeps everything."""
    rng = random.Random(20240611)
    run = tmp_path / "run"
    command = train_command(run, 500, "--set", "train.prefill=300")
    seen: dict[str, str] = {}  # every episode file ever observed, with its hash
    expected_resume: str | None = None
    left_over: list[Path] = []  # temporaries of the writes a kill interrupted
    kills = [
        # (what, fault hook, condition to kill at)
        # (episode 1 ends at env step 200, inside the 300-step prefill; only its write is slowed)
        ("an episode file is half-written during prefill", {"CSDREAM_FAULT_SLOW_WRITE": "_0000000200_00051.npz:4"},
         lambda: any(p.name.startswith(".ep_000001_") for p in (run / "replay").glob("*.tmp"))),
        ("updates are running", {},
         lambda: any(r.get("train/updates", 0) > 0 for r in metric_rows(run, allow_torn_last=True))),
        ("a checkpoint is half-written", {"CSDREAM_FAULT_SLOW_WRITE": ".pt:5"},
         lambda: bool(list((run / "checkpoints").glob(".ckpt_*.tmp")))),
    ]
    for index, (what, env, condition) in enumerate(kills):
        log = tmp_path / f"attempt{index}.log"
        proc = start(command, log, **env)
        if expected_resume is not None:
            wait_for("the resume message", lambda log=log: "resuming from checkpoint" in log.read_text(), proc, log)
            assert f"resuming from checkpoint checkpoints/{expected_resume}" in log.read_text()
        wait_for(what, lambda condition=condition: (run / "replay").is_dir() and condition(), proc, log)
        assert not [p for p in left_over if p.exists()], "the resumed run left the interrupted writes' temporaries"
        time.sleep(rng.uniform(0.0, 0.5))  # a random moment within the phase (slowed writes pause for 4-5 s)
        kill(proc)
        assert proc.returncode == -signal.SIGKILL
        now = episodes(run)
        for name, digest in seen.items():
            assert now.get(name) == digest, f"episode {name} changed or vanished after a kill"
        seen.update(now)
        assert_every_file_loads(run)
        metric_rows(run, allow_torn_last=True)
        expected_resume = complete_checkpoints(run)[-1]
        left_over = temporaries(run)
        if index == 0:
            assert list((run / "replay").glob(".ep_*.tmp")), "the kill should have interrupted an episode write"
        if index == 2:
            assert list((run / "checkpoints").glob(".ckpt_*.tmp")), "the kill should have interrupted a checkpoint write"

    log = tmp_path / "final.log"
    proc = subprocess.run(command, check=False, stdout=log.open("w"), stderr=subprocess.STDOUT, timeout=300)
    output = log.read_text()
    assert proc.returncode == 0, output
    assert f"resuming from checkpoint checkpoints/{expected_resume}" in output
    final = episodes(run)
    assert all(final.get(name) == digest for name, digest in seen.items())
    assert_episodes_exactly_once(run)
    assert_every_file_loads(run)
    assert not temporaries(run)
    steps = [row["step"] for row in metric_rows(run)]
    assert steps == sorted(set(steps)) and steps[-1] == 500
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "finished" and info["env_steps"] == 500
    newest = torch.load(run / "checkpoints" / complete_checkpoints(run)[-1], weights_only=True)
    assert newest["counters"]["env_steps"] == 500 and newest["counters"]["episodes"] == len(final)


@pytest.mark.slow
def test_sigterm_and_sigint_checkpoint_and_exit_0_and_a_second_signal_stops_at_once(tmp_path):
    run = tmp_path / "run"
    command = train_command(run, 5000, "--set", "train.prefill=100")
    stopped_at = None
    for sig in (signal.SIGTERM, signal.SIGINT):
        log = tmp_path / f"{sig.name}.log"
        proc = start(command, log)
        if stopped_at is not None:
            wait_for("the resume message", lambda log=log: "resuming from checkpoint" in log.read_text(), proc, log)
            assert f"resuming from checkpoint checkpoints/ckpt_{stopped_at:010d}.pt" in log.read_text()
        floor = 0 if stopped_at is None else stopped_at
        wait_for("training to update", lambda floor=floor: any(r["step"] > floor and r.get("train/updates", 0) > 0
                                                                for r in metric_rows(run, allow_torn_last=True)),
                 proc, log)
        proc.send_signal(sig)
        assert proc.wait(timeout=120) == 0, log.read_text()
        output = log.read_text()
        match = re.search(rf"stopped by {sig.name} at env step (\d+); a checkpoint was written\. "
                          rf"Resume with: csdream train --run-dir (\S+)", output)
        assert match, output
        assert Path(match.group(2)) == run
        stopped_at = int(match.group(1))
        assert f"ckpt_{stopped_at:010d}.pt" == complete_checkpoints(run)[-1]
        data = torch.load(run / "checkpoints" / f"ckpt_{stopped_at:010d}.pt", weights_only=True)
        assert data["counters"]["env_steps"] == stopped_at and data["counters"]["updates"] > 0
        assert json.loads((run / "run.json").read_text())["status"] == "stopped"
        assert not temporaries(run)

    # A second signal, while the final checkpoint is being (slowly) written, stops at once.
    log = tmp_path / "twice.log"
    before = complete_checkpoints(run)
    proc = start(command, log, CSDREAM_FAULT_SLOW_WRITE=".pt:4")
    wait_for("training to update", lambda: any(r["step"] > stopped_at for r in metric_rows(run, True)), proc, log)
    proc.send_signal(signal.SIGTERM)
    wait_for("the first signal to be handled", lambda: "stopping after the current update" in log.read_text(), proc, log)
    wait_for("a checkpoint write", lambda: bool(list((run / "checkpoints").glob(".ckpt_*.tmp"))), proc, log)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 130
    output = log.read_text()
    assert "stopping after the current update" in output
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "interrupted again (SIGTERM)" in errors[0], output
    assert "Traceback" not in output
    assert not temporaries(run), "the interrupted checkpoint write must leave no temporary"
    assert complete_checkpoints(run)[-1] >= before[-1]
    assert_every_file_loads(run)
    assert json.loads((run / "run.json").read_text())["status"] == "interrupted"


def test_nonfinite_updates_are_skipped_named_and_stop_the_run_with_the_last_checkpoint_intact(
    tmp_path, monkeypatch, cli
):
    """NaN rewards in every batch after the first checkpoint: each update is skipped and named,
    and after ``train.max_bad_updates`` the run stops (exit 3) leaving that checkpoint as it was."""
    from csdream_cli.training import loop
    from csdream_cli.training.replay import Replay

    written: dict[Path, str] = {}
    real_save, real_sample = loop.save_checkpoint, Replay.sample

    def save_and_record(run, step, payload, keep):
        path = real_save(run, step, payload, keep)
        written[path] = hashlib.sha256(path.read_bytes()).hexdigest()
        return path

    def poisoned_sample(self, *args, **kwargs):
        batch = real_sample(self, *args, **kwargs)
        if written:  # from the first checkpoint on, every reward is NaN
            batch["reward"][:] = np.nan
        return batch

    monkeypatch.setattr(loop, "save_checkpoint", save_and_record)
    monkeypatch.setattr(Replay, "sample", poisoned_sample)
    run = tmp_path / "run"
    result = cli("train", "--preset", str(TINY), "--run-dir", str(run), "--no-progress", "--steps", "400",
                 "--set", "train.prefill=100", "--set", "train.checkpoint_every=150", "--set", "train.log_every=50",
                 "--set", "train.max_bad_updates=3")
    assert result.exit_code == 3, result.output
    (checkpoint, digest), = written.items()
    assert checkpoint.name == "ckpt_0000000150.pt"
    errors = result.stderr.strip().splitlines()
    assert len(errors) == 1 and "Traceback" not in result.output, result.stderr
    assert "3 consecutive updates had non-finite values (last: wm/reward)" in errors[0]
    assert f"the last good checkpoint {checkpoint.name} is intact" in errors[0]
    assert result.stdout.count("skipped: non-finite wm/reward") == 3
    assert complete_checkpoints(run) == [checkpoint.name]
    assert hashlib.sha256(checkpoint.read_bytes()).hexdigest() == digest
    data = torch.load(checkpoint, weights_only=True)
    assert data["counters"]["updates"] > 0 and data["counters"]["bad_updates"] == 0
    last = metric_rows(run)[-1]
    assert last["train/nonfinite"] == "wm/reward" and last["train/stopped"] == "non-finite updates"
    assert last["train/skipped_updates"] == 3
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "failed" and "non-finite" in info["error"]
