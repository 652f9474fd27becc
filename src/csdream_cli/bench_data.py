"""What the data side of training costs: the simulator's throughput and a replay's memory and
sampling time (``csdream bench``'s environment and replay figures).

:func:`data_side` runs in a spawned child of :func:`csdream_cli.bench.run_benchmark` (MuJoCo's GL
context and a filled replay stay out of the train-step process, whose peak memory the benchmark
reports); :func:`peak_rss_gib` and :func:`current_memory_gib` are the memory readings both use.
"""

from __future__ import annotations

import multiprocessing
import re
import resource
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import validate


def peak_rss_gib() -> float:
    """Peak resident set size of this process in GiB (2**30 bytes; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def current_memory_gib() -> dict[str, float]:
    """This process's resident memory now (Linux ``/proc/self/status``): total, anonymous and
    file-backed (a memory-mapped replay is file-backed page cache), in GiB."""
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return {"rss": peak_rss_gib(), "anon": float("nan"), "file": float("nan")}
    def field(name: str) -> float:
        match = re.search(rf"^{name}:\s+(\d+) kB", status, re.M)
        return int(match.group(1)) / 1024**2 if match else float("nan")
    return {"rss": field("VmRSS"), "anon": field("RssAnon"), "file": field("RssFile")}


def replay_figures(steps: int, obs_shape: tuple[int, ...], action_dim: int, batch_size: int, batch_length: int,
                   memmap: bool = False, episode_length: int = 1000, seed: int = 0) -> dict[str, Any]:
    """Fill a replay of capacity ``steps`` completely and time batch sampling.

    Returns the resident memory the full replay added (anonymous and file-backed), bytes per
    stored step, its projection to 1M steps, fill time and the median sampling time per batch.
    ``memmap`` keeps the frames in an on-disk memory map in a temporary folder (removed after).
    """
    from .training.replay import Replay

    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory(prefix="csdream-bench-replay-") as tmp:
        episode: dict[str, np.ndarray] = {
            "image": rng.integers(0, 256, (episode_length, *obs_shape), dtype=np.uint8),
            "action": np.zeros((episode_length, action_dim), np.float32),
            "reward": np.zeros(episode_length, np.float32), "is_first": np.zeros(episode_length, bool),
            "is_terminal": np.zeros(episode_length, bool),
        }
        before = current_memory_gib()
        replay = Replay(steps, obs_shape, action_dim, memmap_path=Path(tmp) / "frames.npy" if memmap else None)
        t0 = time.perf_counter()
        while len(replay) < steps:
            n = min(episode_length, steps - len(replay))
            replay.add_episode({k: v[:n] for k, v in episode.items()})
        fill_s = time.perf_counter() - t0
        after = current_memory_gib()
        times = []
        for _ in range(20):
            t0 = time.perf_counter()
            replay.sample(batch_size, batch_length, rng)
            times.append(time.perf_counter() - t0)
        added = {k: after[k] - before[k] for k in after}
        del replay
    per_step = added["anon"] * 1024**3 / steps if memmap else added["rss"] * 1024**3 / steps
    return {
        "steps": steps, "memmap": memmap, "fill_s": fill_s, "sample_s": statistics.median(times),
        "added_rss_gib": added["rss"], "added_anon_gib": added["anon"], "added_file_gib": added["file"],
        "frame_bytes": int(np.prod(obs_shape)), "resident_bytes_per_step": per_step,
        "projected_1m_steps_gib": per_step * 1e6 / 1024**3,
    }


def data_side(cfg_data: dict[str, Any], source: str, env_steps: int, replay_steps: int,
              replay_memmap: bool) -> dict[str, Any]:
    """The simulator's observation shape, action space and throughput, and the replay figures.

    Runs in a spawned child of :func:`csdream_cli.bench.run_benchmark` (MuJoCo's GL context and a filled replay
    stay out of the train-step process). With ``env_steps=0`` the simulator is not built where
    its plugin declares its spaces (DMC does): the update can be timed on a machine without the
    physics engine's renderer (a GPU node without EGL, say).
    """
    from .simulators import declared_spaces
    from .simulators import make as make_simulator
    from .simulators.bench import time_random_steps
    from .training.evaluate import action_dim

    cfg = validate(cfg_data, source=source)
    declared = declared_spaces(cfg) if env_steps == 0 else None
    if declared is not None:
        observation_space, space = declared
        rate = None
    else:
        env = make_simulator(cfg, seed=0, split="train")
        try:
            observation_space, space = env.observation_space, env.action_space
            rate = env_steps / time_random_steps(env, env_steps) if env_steps > 0 else None
        finally:
            env.close()
    obs_shape = tuple(int(v) for v in observation_space.shape or ())
    replay = None
    if replay_steps > 0:
        replay = replay_figures(replay_steps, obs_shape, action_dim(space), cfg.train.batch_size,
                                cfg.train.batch_length, memmap=replay_memmap)
    return {"obs_shape": obs_shape, "action_space": space, "env_agent_steps_per_s": rate, "replay": replay}


def in_child(function: Any, *args: Any) -> Any:
    """Run ``function(*args)`` in a spawned process (fork after rendering can hang) and return its result."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(function, args)
