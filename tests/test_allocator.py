"""``train.keep_freed_memory``: a train step reuses the previous step's pages instead of faulting new ones in.

Counted in page faults (``ru_minflt``), not in seconds: the claim is about what the kernel has to
do, which does not depend on how busy the machine is.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc tuning is Linux-only")

_PROBE = """
import json, resource, sys, torch
from csdream_cli.training.allocator import keep_freed_memory
applied = keep_freed_memory() if sys.argv[1] == "keep" else False
torch.set_num_threads(1)
w, x = torch.randn(256, 256), torch.randn(4096, 256)
faults = []
for _ in range(10):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    # a miniature train step: activations of several sizes (up to 64 MiB, above glibc's largest
    # mmap threshold), then their release
    h1 = torch.tanh(x @ w)
    h2 = torch.cat([h1, x], -1).repeat(8, 1)
    h3 = h2 * 2.0
    del h1, h2, h3
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"applied": applied, "faults": faults}))
"""
PAGES_PER_STEP = (4 + 64 + 64) * 1024 * 1024 // 4096


def _faults(mode: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_with_the_default_allocator_every_step_faults_its_large_activations_in_again():
    faults = _faults("default")["faults"][1:]
    assert min(faults) > PAGES_PER_STEP // 2, faults


def test_keeping_freed_memory_makes_later_steps_reuse_the_first_steps_pages():
    result = _faults("keep")
    assert result["applied"] is True
    # the heap still grows now and then while its free blocks settle (fragmentation), so the
    # claim is about the total: a small fraction of what the default allocator faults in
    assert sum(result["faults"][1:]) < 0.3 * 9 * PAGES_PER_STEP, result


@pytest.mark.parametrize("keep", [True, False])
def test_the_trainer_tunes_the_allocator_unless_the_config_turns_it_off(tmp_path, monkeypatch, keep):
    from pathlib import Path

    import torch
    from rich.console import Console

    from csdream_cli.config import load_config
    from csdream_cli.rundir import RunDir
    from csdream_cli.training import loop

    calls = []
    monkeypatch.setattr(loop, "keep_freed_memory", lambda: calls.append(True) or True)
    tiny = str(Path(__file__).parent / "fixtures" / "tiny.yaml")
    cfg = load_config(tiny, [f"train.keep_freed_memory={str(keep).lower()}"])
    assert cfg.train.keep_freed_memory is keep
    trainer = loop.Trainer(cfg, RunDir.create(tmp_path / "run", cfg.to_yaml(), {}), torch.device("cpu"),
                           Console(quiet=True))
    trainer.close()
    assert calls == ([True] if keep else [])
