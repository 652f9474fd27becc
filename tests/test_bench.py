"""The benchmark prints every figure on a tiny preset (a smoke test, not a timing test)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from csdream_cli import bench, simulators
from csdream_cli.config import load_config

TINY = str(Path(__file__).parent / "fixtures" / "tiny.yaml")


def test_bench_prints_every_figure_and_a_json_line():
    proc = subprocess.run(["csdream", "bench", "--preset", TINY, "--iters", "1", "--warmup", "1", "--env-steps", "20",
                           "--replay-steps", "3000", "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("world_model_update", "behavior_update", "train_step"):
        assert {"median_s", "min_s", "max_s"} <= set(result[key]) and result[key]["median_s"] > 0
    assert result["flops"]["total"] == result["flops"]["world_model"] + result["flops"]["behavior"] > 0
    assert result["achieved_gflops"] > 0 and result["matmul_gflops"] > 0 and 0 < result["efficiency"]
    assert result["peak_rss_gib"] > 0 and result["replay"]["sample_s"] > 0 and result["env_agent_steps_per_s"] > 0
    per_iteration = result["peak_rss_gib_per_iteration"]  # warm-up + timed, never decreasing
    assert len(per_iteration) == 2 and 0 < per_iteration[0] <= per_iteration[1] <= result["peak_rss_gib"]
    assert result["env_steps_per_hour"] > 0 and 0 <= result["time_outside_updates"] <= 1
    assert result["parameters"]["world_model (total)"] > 0 and result["parameters"]["actor"] > 0
    replay = result["replay"]
    assert replay["steps"] == 3000 and replay["memmap"] is False and replay["frame_bytes"] == 16 * 16 * 3
    # the filled ring holds the frames once: no copies beyond the frame and its few scalars
    assert replay["frame_bytes"] * 0.8 < replay["resident_bytes_per_step"] < replay["frame_bytes"] * 2 + 4096
    assert result["allocator"] in ("glibc, freed memory kept", "system default") and result["compile"] is False
    for label in ("train step", "FLOPs per step", "matmul GFLOP/s", "step efficiency", "peak RSS",
                  "environment agent steps/s", "env steps per hour", "replay of 3,000 steps", "allocator"):
        assert label in proc.stdout


def test_without_env_steps_the_update_is_timed_without_building_the_simulator(monkeypatch):
    # a GPU node without MuJoCo's renderer can still time the update: the spaces are declared
    def no_simulator(*args, **kwargs):
        raise AssertionError("the simulator was built")

    monkeypatch.setattr(simulators, "make", no_simulator)
    cfg = load_config(TINY)
    data = bench.data_side(cfg.raw, TINY, env_steps=0, replay_steps=0, replay_memmap=False)
    assert data["obs_shape"] == (16, 16, 3) and data["action_space"].shape == (1,)  # cartpole-balance
    assert data["env_agent_steps_per_s"] is None and data["replay"] is None
    with pytest.raises(AssertionError, match="the simulator was built"):
        bench.data_side(cfg.raw, TINY, env_steps=5, replay_steps=0, replay_memmap=False)
