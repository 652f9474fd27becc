"""What one train step costs on this machine (``csdream bench``; the tables are printed by :mod:`csdream_cli.cli.bench`).

For a preset and world model it times one full train step on a random batch of the preset's shape
(world-model update, behaviour update, both), counts its FLOPs with
``torch.utils.flop_counter.FlopCounterMode``, measures this machine's dense matmul throughput in
the same precision so the step's efficiency is a ratio to the hardware limit, and reports peak
resident memory, parameter counts, environment and replay throughput, and the resulting
environment steps per hour at the preset's train ratio.

The data side (the simulator's throughput and a replay filled to ``--replay-steps``,
:mod:`csdream_cli.bench_data`) runs first in a spawned child process, so the peak resident memory
reported for the train step is that of a process holding only the agent, as a training process
does besides its replay.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from .bench_data import data_side, in_child, peak_rss_gib
from .config.variants import bench_config
from .errors import ConfigError


def matmul_gflops(precision: str, device: torch.device, size: int = 2048, iters: int = 8) -> float:
    """Median dense matmul GFLOP/s for ``size`` x ``size`` operands in ``precision``."""
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    a = torch.randn(size, size, device=device, dtype=dtype)
    b = torch.randn(size, size, device=device, dtype=dtype)
    out = a @ b
    times = []
    for _ in range(iters):
        _sync(device)
        t0 = time.perf_counter()
        torch.matmul(a, b, out=out)
        _sync(device)
        times.append(time.perf_counter() - t0)
    return 2 * size**3 / statistics.median(times) / 1e9


class _GlobalOnly:
    """Stands in for FlopCounterMode's module tracker: every FLOP counts towards "Global" only.

    The tracker's module hooks assert on outputs of modules whose parameters are frozen
    (``requires_grad_(False)`` during the behaviour update), so per-module attribution is skipped.
    """

    parents = {"Global"}
    is_bw = False

    def __enter__(self) -> _GlobalOnly:
        return self

    def __exit__(self, *args: Any) -> None:
        return None


def flop_counter() -> Any:
    """A ``torch.utils.flop_counter.FlopCounterMode`` counting the total FLOPs of what runs inside."""
    from torch.utils.flop_counter import FlopCounterMode

    from .op_timing import register_packed_linear_flops

    register_packed_linear_flops()  # the observe loop's packed per-step products on the CPU
    counter = FlopCounterMode(display=False)
    counter.mod_tracker = _GlobalOnly()  # type: ignore[assignment]
    return counter


@contextlib.contextmanager
def _eager(agent: Any) -> Iterator[None]:
    """Run compiled modules eagerly inside (a FLOP counter sees no ATen ops in compiled kernels)."""
    if agent.cfg.compile == "off":
        yield
        return
    with torch.compiler.set_stance("force_eager"):
        yield


def cpu_seconds() -> tuple[float, float] | None:
    """``(busy CPU seconds of the whole machine, this process's CPU seconds)`` so far, from
    ``/proc/stat`` and :func:`os.times`; None where there is no ``/proc/stat``."""
    try:
        with open("/proc/stat") as stat:
            fields = [int(v) for v in stat.readline().split()[1:8]]
    except (OSError, ValueError):
        return None
    user, nice, system, _idle, _iowait, irq, softirq = fields
    own = os.times()
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK"), own.user + own.system


def other_processes_cores(before: tuple[float, float] | None, after: tuple[float, float] | None,
                          wall_s: float) -> float | None:
    """Cores kept busy by other processes on average between two :func:`cpu_seconds` readings."""
    if before is None or after is None or wall_s <= 0:
        return None
    return max(0.0, (after[0] - before[0]) - (after[1] - before[1])) / wall_s


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def random_batch(cfg: Any, obs_shape: tuple[int, ...], action_dim: int, discrete: bool, device: torch.device,
                 seed: int = 0) -> dict[str, torch.Tensor]:
    """A batch of the preset's shape (uint8 frames), as the replay would hand it to the agent."""
    rng = np.random.default_rng(seed)
    b, t = cfg.train.batch_size, cfg.train.batch_length
    if discrete:
        action = np.eye(action_dim, dtype=np.float32)[rng.integers(action_dim, size=(b, t))]
    else:
        action = rng.uniform(-1, 1, (b, t, action_dim)).astype(np.float32)
    is_first = np.zeros((b, t), bool)
    is_first[:, 0] = True
    batch: dict[str, np.ndarray] = {
        "image": rng.integers(0, 256, (b, t, *obs_shape), dtype=np.uint8),
        "action": action,
        "reward": rng.normal(size=(b, t)).astype(np.float32),
        "is_first": is_first,
        "is_terminal": np.zeros((b, t), bool),
    }
    from .training.device import batch_to_device

    return batch_to_device(batch, device)


def parameter_counts(agent: Any) -> dict[str, int]:
    """Parameters per world-model component, actor and critic (the slow critic mirrors the critic)."""
    counts = {f"world_model.{name}": sum(p.numel() for p in child.parameters())
              for name, child in agent.world_model.named_children()}
    counts["world_model (total)"] = sum(p.numel() for p in agent.world_model.parameters())
    counts["actor"] = sum(p.numel() for p in agent.actor.parameters())
    counts["critic"] = sum(p.numel() for p in agent.critic.parameters())
    return counts


def _stats(times: list[float]) -> dict[str, float]:
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times)}


def run_benchmark(
    preset: str = "walker_run_clean",
    world_model: str | None = "csrssm",
    precision: str | None = None,
    device: str = "cpu",
    iters: int = 3,
    warmup: int = 1,
    overrides: list[str] | None = None,
    env_steps: int = 200,
    threads: int | None = None,
    log=print,
    compile: str | None = None,
    replay_steps: int = 100_000,
    replay_memmap: bool = False,
    op_breakdown: bool = False,
    cuda_graph: bool = False,
) -> dict[str, Any]:
    """Measure everything ``csdream bench`` prints; returns it as one dict.

    ``precision``: ``auto``, ``fp32`` or ``bf16`` (``None``: the preset's ``agent.precision``), resolved
    for the device as training resolves it; ``result["precision"]`` is the one that ran,
    ``result["precision_requested"]`` what was asked and ``result["precision_reason"]`` why.
    ``op_breakdown``: one more step under :class:`~csdream_cli.op_timing.OpTimer`, whose summary
    (time, calls and GFLOP/s per op category and the slowest ops) is ``result["op_breakdown"]``.
    ``cuda_graph``: ``agent.cuda_graph``; the steps until the capture are extra warm-up, and only
    whole train steps are timed (a replay has no world-model/behaviour split: those are None).
    """
    from gymnasium.spaces import Discrete

    from .training.allocator import keep_freed_memory
    from .training.build import build_agent
    from .training.device import resolve_device
    from .training.evaluate import action_dim

    overrides = list(overrides or [])
    if compile is not None:  # off | modules | steps; None: the preset's agent.compile
        overrides.append(f"agent.compile={compile}")
    if cuda_graph:
        overrides.append("agent.cuda_graph=true")
    cfg = bench_config(preset, world_model, precision, overrides)
    torch_device = resolve_device(device)
    if cfg.agent.cuda_graph and torch_device.type != "cuda":
        raise ConfigError(f"--cuda-graph needs a CUDA device, and --device {device} resolved to {torch_device}")
    log(f"measuring the simulator and a replay of {replay_steps:,} steps in a child process")
    data = in_child(data_side, cfg.raw, preset, env_steps, replay_steps, replay_memmap)
    thread_count = threads or cfg.train.threads
    if thread_count:
        torch.set_num_threads(thread_count)
    allocator = "glibc, freed memory kept" if cfg.train.keep_freed_memory and keep_freed_memory() else "system default"
    obs_shape, space = data["obs_shape"], data["action_space"]
    adim, discrete = action_dim(space), isinstance(space, Discrete)
    agent = build_agent(cfg, obs_shape, space, torch_device)
    precision = agent.cfg.precision  # what auto resolved to on this device
    batch = random_batch(cfg, obs_shape, adim, discrete, torch_device)
    result: dict[str, Any] = {
        "preset": preset, "world_model": cfg.world_model.name, "variant": getattr(cfg.world_model.params, "variant", ""),
        "precision": precision, "precision_requested": cfg.agent.precision, "precision_reason": agent.precision_reason,
        "device": str(torch_device), "threads": torch.get_num_threads(),
        "compile": cfg.agent.compile, "cuda_graph": cfg.agent.cuda_graph, "allocator": allocator,
        "batch": [cfg.train.batch_size, cfg.train.batch_length, *obs_shape], "iters": iters, "warmup": warmup,
    }
    result["parameters"] = parameter_counts(agent)
    log(f"benchmarking {cfg.world_model.name} ({result['variant']}) {precision} ({agent.precision_reason}) on {torch_device}, "
        f"batch {cfg.train.batch_size}x{cfg.train.batch_length}, {torch.get_num_threads()} threads, "
        f"compile {cfg.agent.compile}, allocator: {allocator}")
    result.update(time_train_steps(agent, batch, torch_device, warmup, iters, log))
    result["cpu_count"] = os.cpu_count()
    result["peak_rss_gib"] = peak_rss_gib()
    if torch_device.type == "cuda":
        result["peak_gpu_memory_gib"] = torch.cuda.max_memory_allocated(torch_device) / 1024**3
    result.update(step_efficiency(agent, batch, result.pop("_step_times"), result.pop("_matmul_rates")))
    if op_breakdown:
        log("timing one more step op by op (--op-breakdown)")
        result["op_breakdown"] = time_ops(agent, batch, torch_device, result["matmul_gflops"])
    result.update(training_throughput(cfg, data, result["train_step"]["median_s"]))
    return result


def time_train_steps(agent: Any, batch: dict[str, torch.Tensor], device: torch.device, warmup: int, iters: int,
                     log=print) -> dict[str, Any]:
    """Time ``warmup + iters`` train steps (world-model and behaviour updates apart, except for a
    CUDA-graph replay, which times whole steps), each after a matmul-throughput measurement that
    sees the same machine load; also the cores other processes took and the peak RSS after each
    step. ``_step_times`` and ``_matmul_rates`` are the raw timed figures, for
    :func:`step_efficiency`."""
    cuda_graph = bool(agent.cfg.cuda_graph)
    wm_times, beh_times, step_times, matmul_rates, peak_after = [], [], [], [], []
    if cuda_graph:  # eager warm-up steps and the capture, before the requested warm-up
        captures = 0
        while not agent.cuda_graph_captured:
            agent.train_step(batch)
            captures += 1
        log(f"  captured the train step as a CUDA graph after {captures} steps")
    timed_cpu: list[float | None] = []  # cores other processes used, per timed step
    for i in range(warmup + iters):
        if i >= warmup:  # the hardware limit measured next to each step: both see the same machine load
            matmul_rates.append(matmul_gflops(agent.cfg.precision, device, iters=4))
        _sync(device)
        cpu_before = cpu_seconds()
        t0 = time.perf_counter()
        if cuda_graph:
            agent.train_step(batch)
            t1 = t0
        else:
            _, start = agent.train_world_model(batch)
            _sync(device)
            t1 = time.perf_counter()
            agent.train_behavior(start)
        _sync(device)
        t2 = time.perf_counter()
        if i >= warmup:
            timed_cpu.append(other_processes_cores(cpu_before, cpu_seconds(), t2 - t0))
            wm_times.append(t1 - t0)
            beh_times.append(t2 - t1)
            step_times.append(t2 - t0)
        peak_after.append(peak_rss_gib())
        split = "" if cuda_graph else f"world model {t1 - t0:.2f} s, behaviour {t2 - t1:.2f} s, "
        log(f"  iteration {i + 1}/{warmup + iters}{' (warm-up)' if i < warmup else ''}: "
            f"{split}step {t2 - t0:.2f} s, peak RSS {peak_after[-1]:.2f} GiB")
    others = [c for c in timed_cpu if c is not None]
    train_step = _stats(step_times)
    return {
        "world_model_update": None if cuda_graph else _stats(wm_times),
        "behavior_update": None if cuda_graph else _stats(beh_times),
        "train_step": train_step,
        "updates_per_s": 1.0 / train_step["median_s"],
        # contention: how much of the machine other processes took while the steps were timed
        "other_processes_cores": statistics.median(others) if others else None,
        # after each step (warm-up included): a value still rising at the end means memory that is
        # not reused from step to step (allocator fragmentation, a leak)
        "peak_rss_gib_per_iteration": peak_after,
        "_step_times": step_times,
        "_matmul_rates": matmul_rates,
    }


def step_efficiency(agent: Any, batch: dict[str, torch.Tensor], step_times: list[float],
                    matmul_rates: list[float]) -> dict[str, Any]:
    """One step's FLOPs (counted on the eager modules: the counter sees every matmul and conv), the
    rate the timed steps achieved, and their efficiency: per timed step, its achieved rate over the
    matmul rate measured just before it; the median."""
    counter = flop_counter()
    with counter, _eager(agent):
        _, start = agent.train_world_model(batch)
        wm_flops = counter.get_total_flops()
        agent.train_behavior(start)
    total_flops = counter.get_total_flops()
    return {
        "flops": {"world_model": wm_flops, "behavior": total_flops - wm_flops, "total": total_flops},
        "achieved_gflops": total_flops / statistics.median(step_times) / 1e9,
        "matmul_gflops": statistics.median(matmul_rates),
        "efficiency": statistics.median(total_flops / t / 1e9 / rate for t, rate in zip(step_times, matmul_rates)),
    }


def time_ops(agent: Any, batch: dict[str, torch.Tensor], device: torch.device, matmul_gflops: float) -> dict[str, Any]:
    """One more train step under :class:`~csdream_cli.op_timing.OpTimer`: its summary (time, calls
    and GFLOP/s per op category and the slowest ops)."""
    from .op_timing import OpTimer

    timer = OpTimer(device)
    with _eager(agent), timer:
        with timer.phase("world model"):
            _, start = agent.train_world_model(batch)
        with timer.phase("behaviour"):
            agent.train_behavior(start)
    return timer.summary(matmul_gflops=matmul_gflops)


def training_throughput(cfg: Any, data: dict[str, Any], step_s: float) -> dict[str, Any]:
    """Environment steps per hour at the preset's train ratio, from the train step, the replay's
    sampling and the simulator's rate, and the share of time spent outside the updates."""
    sample_s = data["replay"]["sample_s"] if data["replay"] else 0.0
    env_rate = data["env_agent_steps_per_s"]
    updates_per_agent_step = cfg.train.train_ratio / (cfg.train.batch_size * cfg.train.batch_length)
    seconds_per_agent_step = updates_per_agent_step * (step_s + sample_s)
    if env_rate:
        seconds_per_agent_step += 1.0 / env_rate
    repeat = int(getattr(cfg.simulator.params, "action_repeat", 1))
    return {
        "replay": data["replay"],
        "env_agent_steps_per_s": env_rate,
        "train_ratio": cfg.train.train_ratio,
        "env_steps_per_hour": 3600.0 / seconds_per_agent_step * repeat,
        "time_outside_updates": 1.0 - updates_per_agent_step * step_s / seconds_per_agent_step,
    }

