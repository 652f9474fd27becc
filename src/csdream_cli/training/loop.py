"""The training loop (the paper's Algorithm 1 with DreamerV3's schedule), crash-safe and resumable.

Read top to bottom: build simulator, world model and agent; reopen the replay and the newest
checkpoint if the run directory already has them; then alternate environment steps (random policy
during prefill) with ``train_ratio / (batch_size * batch_length)`` updates per agent step, saving
each finished episode at once, logging metrics, evaluating and checkpointing periodically.
SIGINT/SIGTERM stop at the next safe point with a checkpoint.
"""

from __future__ import annotations

import math
import signal
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ..config import ResolvedConfig
from ..errors import CsdreamError
from ..rundir import RunDir
from ..simulators import make as make_simulator
from .build import build_agent
from .checkpoint import check_compatible, latest_loadable, restore_rng, rng_state, save_checkpoint
from .evaluate import action_dim, random_action, rollout, to_env_action
from .logger import MetricsLogger
from .replay import Replay


class TrainingStopped(CsdreamError):
    """Training stopped itself (e.g. too many non-finite updates); the last checkpoint is intact."""

    exit_code = 3


@dataclass
class Counters:
    """Progress of a run; saved in every checkpoint."""

    env_steps: int = 0
    agent_steps: int = 0
    updates: int = 0
    episodes: int = 0
    bad_updates: int = 0  # consecutive updates skipped for non-finite values
    update_base: int = 0  # agent step from which the update schedule counts (no catch-up on resume)
    updates_at_base: int = 0


def stream(seed: int, name: str) -> np.random.Generator:
    """An independent generator for one purpose (``explore``, ``sampler``, ``eval``...)."""
    key = [ord(ch) for ch in name]
    return np.random.default_rng(np.random.SeedSequence([seed, *key]))


def episode_seed(seed: int, split: str, index: int) -> int:
    """The reset seed of episode ``index``: resuming continues the same sequence of episodes."""
    ss = np.random.SeedSequence([seed, index, *[ord(c) for c in split]])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


class Trainer:
    """One training run in one run directory."""

    def __init__(self, cfg: ResolvedConfig, run: RunDir, device: torch.device, console: Console | None = None) -> None:
        self.cfg, self.run, self.device = cfg, run, device
        self.console = console or Console()
        self.train_cfg = cfg.train
        torch.manual_seed(cfg.seed)
        self.env = make_simulator(cfg, seed=cfg.seed, split="train")
        self.obs_shape = tuple(self.env.observation_space.shape)
        self.action_space = self.env.action_space
        self.agent = build_agent(cfg, self.obs_shape, self.action_space, device)
        self.explore_rng = stream(cfg.seed, "explore")
        self.sampler_rng = stream(cfg.seed, "sampler")
        self.counters = Counters()
        self.action_repeat = int(getattr(self.env, "action_repeat", 1))
        tc = self.train_cfg
        memmap = run.path / "replay_memmap" / "image.npy" if tc.replay_memmap else None
        self.replay = Replay(tc.replay_capacity, self.obs_shape, action_dim(self.action_space), run.replay, memmap)
        self.updates_per_step = tc.train_ratio / (tc.batch_size * tc.batch_length)
        self.resumed_from: str | None = None
        self._stop_signal: int | None = None
        self.last_return: float | None = None
        self.last_metrics: dict[str, float] = {}

    # ------------------------------------------------------------------ resume / checkpoint

    def resume(self, logged_step: int = 0) -> None:
        """Continue from the newest loadable checkpoint and the saved replay episodes."""
        found = latest_loadable(self.run, map_location=self.device)
        if found is not None:
            path, data = found
            check_compatible(data, path, self.cfg.world_model.name, self.cfg.simulator.name)
        episodes = self.replay.load()
        files = Replay.episode_files(self.run.replay)
        last_saved = Replay.episode_env_step(files[-1]) if files else 0
        if found is not None:
            self.agent.load_state_dict(data["agent"])
            self.counters = Counters(**data["counters"])
            restore_rng(data["rng"], self.explore_rng, self.sampler_rng)
            self.resumed_from = path.name
        # Episodes that finished after the checkpoint are kept (nothing is lost); the step counter
        # moves past them and past the last logged step, so no metric step repeats, and the update
        # schedule restarts from here instead of catching up (sheeprl#280's OOM).
        c = self.counters
        c.env_steps = max(c.env_steps, last_saved, logged_step)
        c.agent_steps = max(c.agent_steps, c.env_steps // self.action_repeat)
        c.episodes = max(c.episodes, episodes)
        c.update_base, c.updates_at_base = c.agent_steps, c.updates

    def checkpoint(self) -> None:
        payload = {
            "world_model": self.cfg.world_model.name,
            "simulator": self.cfg.simulator.name,
            "counters": asdict(self.counters),
            "agent": self.agent.state_dict(),
            "rng": rng_state(self.explore_rng, self.sampler_rng),
        }
        save_checkpoint(self.run, self.counters.env_steps, payload, self.train_cfg.keep_checkpoints)

    # ------------------------------------------------------------------ the loop

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._stop_signal = signum

    def _updates_owed(self) -> int:
        c = self.counters
        if c.env_steps < self.train_cfg.prefill or len(self.replay) < self.train_cfg.batch_length:
            c.update_base, c.updates_at_base = c.agent_steps, c.updates
            return 0
        target = c.updates_at_base + math.floor((c.agent_steps - c.update_base) * self.updates_per_step)
        return max(0, target - c.updates)

    def _update(self) -> None:
        tc = self.train_cfg
        batch_np = self.replay.sample(tc.batch_size, tc.batch_length, self.sampler_rng)
        batch = {k: torch.from_numpy(v).to(self.device, non_blocking=True) for k, v in batch_np.items()}
        metrics = self.agent.train_step(batch)
        self.counters.updates += 1
        if metrics.get("nonfinite"):
            self.counters.bad_updates += 1
            self.console.print(
                f"[yellow]update {self.counters.updates} skipped: non-finite {metrics['nonfinite']}[/]"
            )
            if self.counters.bad_updates >= tc.max_bad_updates:
                latest = self.run.latest_checkpoint()
                raise TrainingStopped(
                    f"training stopped: {self.counters.bad_updates} consecutive updates had non-finite values "
                    f"(last: {metrics['nonfinite']}); the last good checkpoint is "
                    f"{latest if latest else 'none (no checkpoint was written yet)'}"
                )
        else:
            self.counters.bad_updates = 0
        self.last_metrics = {k: v for k, v in metrics.items() if isinstance(v, (int, float))}

    def evaluate(self, episodes: int) -> dict[str, float]:
        env = make_simulator(self.cfg, seed=self.cfg.seed, split="eval")
        try:
            returns = [
                rollout(self.agent, env, seed=episode_seed(self.cfg.seed, "eval", self.counters.env_steps + i),
                        explore=False, device=self.device).total_reward
                for i in range(episodes)
            ]
        finally:
            env.close()
        return {"eval/return_mean": float(np.mean(returns)), "eval/return_std": float(np.std(returns))}

    def train(self, total_env_steps: int | None = None, show_progress: bool = True) -> dict[str, Any]:
        """Run until ``total_env_steps`` (default ``train.steps``); returns a summary."""
        tc = self.train_cfg
        total = int(total_env_steps or tc.steps)
        logger = MetricsLogger(self.run.metrics_path, self.run.tensorboard)
        self.resume(logged_step=max(logger.last_step, 0))
        c = self.counters  # bound after resume(), which replaces the counters
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        dim = action_dim(self.action_space)
        next_log = (c.env_steps // tc.log_every + 1) * tc.log_every
        next_ckpt = (c.env_steps // tc.checkpoint_every + 1) * tc.checkpoint_every
        next_eval = (c.env_steps // tc.eval_every + 1) * tc.eval_every if tc.eval_every else None
        start_time, start_env, start_updates = time.time(), c.env_steps, c.updates
        update_time = 0.0
        progress = Progress(
            TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(), TextColumn("env steps"),
            TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[stats]}"),
            console=self.console, disable=not show_progress, transient=False,
        )
        state = self.agent.initial_policy_state(1)
        obs, info = self.env.reset(seed=episode_seed(self.cfg.seed, "train", c.episodes))
        self.replay.add(obs, np.zeros(dim, np.float32), 0.0, True, False)
        is_first, episode_return = True, 0.0
        stopped_by = None
        try:
            with progress:
                task = progress.add_task("train", total=total, completed=min(c.env_steps, total), stats="")
                while c.env_steps < total:
                    if self._stop_signal is not None:
                        stopped_by = signal.Signals(self._stop_signal).name
                        break
                    # ---- act
                    if c.env_steps < tc.prefill:
                        action = random_action(self.action_space, self.explore_rng)
                    else:
                        obs_t = torch.from_numpy(np.ascontiguousarray(obs[None])).to(self.device)
                        first_t = torch.tensor([is_first], device=self.device)
                        action_t, state = self.agent.act(obs_t, state, first_t, explore=True)
                        action = action_t[0].float().cpu().numpy()
                    obs, reward, terminated, truncated, info = self.env.step(to_env_action(action, self.action_space))
                    is_first = False
                    c.agent_steps += 1
                    c.env_steps += self.action_repeat
                    episode_return += float(reward)
                    self.replay.add(obs, action, float(reward), False, bool(terminated))
                    if terminated or truncated:
                        self.replay.finish_episode(c.env_steps)
                        c.episodes += 1
                        self.last_return = episode_return
                        logger_row = {"episode/return": episode_return, "episode/count": c.episodes}
                        self.last_metrics.update(logger_row)
                        obs, info = self.env.reset(seed=episode_seed(self.cfg.seed, "train", c.episodes))
                        self.replay.add(obs, np.zeros(dim, np.float32), 0.0, True, False)
                        state = self.agent.initial_policy_state(1)
                        is_first, episode_return = True, 0.0
                    # ---- learn
                    t0 = time.time()
                    for _ in range(self._updates_owed()):
                        self._update()
                    update_time += time.time() - t0
                    # ---- evaluate, log, checkpoint
                    if next_eval is not None and c.env_steps >= next_eval and tc.eval_episodes > 0:
                        self.last_metrics.update(self.evaluate(tc.eval_episodes))
                        next_eval += tc.eval_every
                    if c.env_steps >= next_log:
                        elapsed = max(time.time() - start_time, 1e-9)
                        row = {
                            **self.last_metrics,
                            "perf/env_steps_per_s": (c.env_steps - start_env) / elapsed,
                            "perf/updates_per_s": (c.updates - start_updates) / elapsed,
                            "perf/update_time_fraction": update_time / elapsed,
                            "train/updates": c.updates,
                            "train/replay_steps": len(self.replay),
                        }
                        logger.log(c.env_steps, row)
                        next_log += tc.log_every
                        if not self.console.is_terminal and show_progress:
                            self.console.print(self._stats_text(row, c.env_steps, total), highlight=False)
                    if c.env_steps >= next_ckpt:
                        self.checkpoint()
                        next_ckpt += tc.checkpoint_every
                    progress.update(task, completed=min(c.env_steps, total), stats=self._stats_text(self.last_metrics, None, None, elapsed=time.time() - start_time, env0=start_env, upd0=start_updates))
            self.checkpoint()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            logger.close()
            self.env.close()
        elapsed = time.time() - start_time
        return {
            "run_dir": str(self.run.path),
            "env_steps": c.env_steps,
            "updates": c.updates,
            "episodes": c.episodes,
            "last_return": self.last_return,
            "resumed_from": self.resumed_from,
            "stopped_by": stopped_by,
            "seconds": elapsed,
            "final_metrics": self.last_metrics,
        }

    def _stats_text(self, metrics: dict[str, Any], step: int | None, total: int | None, elapsed: float | None = None,
                    env0: int = 0, upd0: int = 0) -> str:
        parts = []
        if step is not None:
            parts.append(f"step {step}/{total}")
        if elapsed:
            parts.append(f"{(self.counters.env_steps - env0) / elapsed:.1f} env/s")
            parts.append(f"{(self.counters.updates - upd0) / elapsed:.2f} upd/s")
        if self.last_return is not None:
            parts.append(f"return {self.last_return:.1f}")
        if "wm/loss" in metrics:
            parts.append(f"wm {metrics['wm/loss']:.3g}")
        if "wm/mi_upper_bound" in metrics:
            parts.append(f"MI {metrics['wm/mi_upper_bound']:.3g}")
        return "  ".join(parts)
