"""Checks every world-model backend's tests make of an Agent built on it, written once.

- :func:`train_step_tensors_without_host_sync`: the CUDA-graph rule of ``world_models/base.py``
  (a train step queues without reading a tensor on the host), checked on the CPU as an
  accelerator would run it;
- :func:`assert_compiled_steps_train_like_eager`: ``agent.compile: steps`` gives the eager
  agent's metrics and weights, and draws no random numbers of its own;
- :func:`csdream`: one ``csdream`` command in a subprocess that must succeed, and :data:`QUICK`,
  the ``--set`` overrides that make a CPU-sized end-to-end run take seconds.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterable, Sequence

import pytest
import torch

from csdream_cli.agent import Agent

QUICK = ("agent.compile=off", "train.prefill=40", "train.eval_every=60", "train.checkpoint_every=60",
         "train.log_every=20", "train.eval_episodes=1", "train.random_baseline_episodes=1")


def set_args(*overrides: str) -> list[str]:
    """``--set KEY=VALUE`` pairs for a ``csdream`` command line."""
    return [arg for override in overrides for arg in ("--set", override)]


def csdream(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run ``csdream ARGS``; fail the test with its output unless it exits 0."""
    proc = subprocess.run(["csdream", *args], capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"csdream {' '.join(args)} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc


def train_step_tensors_without_host_sync(agent: Agent, batch: dict[str, torch.Tensor],
                                         monkeypatch: pytest.MonkeyPatch) -> dict[str, torch.Tensor]:
    """One warm-up train step, then one more recorded with host reads made not free (as on a GPU):
    assert it made no host sync and read no tensor on the host; return its metric tensors."""
    from test_agent import HostSyncRecorder, record_host_reads

    from csdream_cli.world_models import branch

    agent.train_step(batch)
    monkeypatch.setattr(branch, "host_reads_are_free", lambda device: False)
    reads = record_host_reads(monkeypatch)
    with HostSyncRecorder() as recorder:
        tensors = agent._train_step_tensors(batch)
    assert recorder.ops == [] and reads == [], (recorder.ops, reads)
    return tensors


def assert_compiled_steps_train_like_eager(make_agent: Callable[[str], Agent], batches: Iterable[dict[str, torch.Tensor]],
                                           keys: Sequence[str], monkeypatch: pytest.MonkeyPatch,
                                           compiled_names: Sequence[str] | None = ("world_model._filter", "imagine_step",
                                                                                   "critic_loss")) -> tuple[Agent, Agent]:
    """``make_agent("off")`` and ``make_agent("steps")`` (its ``agent.compile``), trained on the same
    batches from the same seed, give the same metrics ``keys``, weights and random stream; the
    compiled agent compiled exactly ``compiled_names`` (``None``: not checked). Returns both agents.
    ``aot_eager`` traces and partitions as inductor does without compiling C++ (seconds, not minutes)."""
    from csdream_cli.agent import compile as compile_module

    monkeypatch.setattr(compile_module, "STEP_BACKEND", "aot_eager")
    eager, compiled = make_agent("off"), make_agent("steps")
    if compiled_names is not None:
        assert compiled.compiled == list(compiled_names)
    for step, batch in enumerate(batches):
        torch.manual_seed(step)
        eager_metrics, eager_rng = eager.train_step(batch), torch.get_rng_state()
        torch.manual_seed(step)
        compiled_metrics = compiled.train_step(batch)
        assert torch.equal(torch.get_rng_state(), eager_rng)  # the compiled steps drew no numbers of their own
        for key in keys:
            assert compiled_metrics[key] == pytest.approx(eager_metrics[key], rel=1e-4, abs=1e-5), (step, key)
    for name, value in compiled.world_model.state_dict().items():
        torch.testing.assert_close(value, eager.world_model.state_dict()[name], rtol=1e-4, atol=1e-5)
    return eager, compiled
