"""Roll out a policy in a simulator: evaluation episodes, videos, true states for the probe."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch


def to_env_action(action: np.ndarray, space: gym.Space) -> Any:
    """The agent's action vector (one-hot for discrete spaces) as the simulator expects it."""
    if isinstance(space, gym.spaces.Discrete):
        return int(np.argmax(action))
    assert isinstance(space, gym.spaces.Box), space  # the conformance check allows Box or Discrete
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    if np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and not (np.all(low == -1) and np.all(high == 1)):
        action = low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (high - low)  # the agent acts in [-1, 1]
    return np.asarray(action).astype(space.dtype or np.float32)


def random_action(space: gym.Space, rng: np.random.Generator) -> np.ndarray:
    """A uniform random action as the agent's action vector (one-hot for discrete spaces)."""
    if isinstance(space, gym.spaces.Discrete):
        vec = np.zeros(space.n, np.float32)
        vec[rng.integers(space.n)] = 1.0
        return vec
    assert isinstance(space, gym.spaces.Box), space
    low = np.maximum(space.low, -1.0)
    high = np.minimum(space.high, 1.0)
    return rng.uniform(low, high).astype(np.float32)


def action_dim(space: gym.Space) -> int:
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)
    return int(np.prod(space.shape or ()))


@dataclass
class Episode:
    """One rolled-out episode."""

    total_reward: float = 0.0
    length: int = 0
    frames: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    true_states: list[np.ndarray] = field(default_factory=list)

    def record(self, frame: np.ndarray, action: np.ndarray, reward: float, info: dict[str, Any]) -> None:
        """Keep frame o_t with the action that produced it and the reward received on arriving."""
        self.frames.append(frame)
        self.actions.append(action)
        self.rewards.append(reward)
        if "true_state" in info:
            self.true_states.append(np.asarray(info["true_state"], np.float32))

    def arrays(self) -> dict[str, np.ndarray]:
        """Stacked arrays in replay convention (action at t produced frame t)."""
        return {
            "image": np.stack(self.frames),
            "action": np.stack(self.actions),
            "reward": np.asarray(self.rewards, np.float32),
            "true_state": np.stack(self.true_states) if self.true_states else np.zeros((0,)),
        }


@torch.no_grad()
def rollout(
    agent: Any,
    env: gym.Env,
    *,
    seed: int,
    explore: bool = False,
    record: bool = False,
    device: torch.device | str = "cpu",
) -> Episode:
    """Run one episode with the agent's policy (its mode unless ``explore``)."""
    obs, info = env.reset(seed=seed)
    dim = action_dim(env.action_space)
    episode = Episode()
    prev, arrived_with = np.zeros(dim, np.float32), 0.0
    state = agent.initial_policy_state(1)
    is_first = True
    while True:
        if record:
            episode.record(obs, prev, arrived_with, info)
        obs_t = torch.from_numpy(np.ascontiguousarray(obs[None])).to(device)
        first_t = torch.tensor([is_first], device=device)
        action_t, state = agent.act(obs_t, state, first_t, explore=explore)
        action = action_t[0].float().cpu().numpy()
        obs, reward, terminated, truncated, info = env.step(to_env_action(action, env.action_space))
        episode.total_reward += float(reward)
        episode.length += 1
        prev, arrived_with, is_first = action, float(reward), False
        if terminated or truncated:
            if record:
                episode.record(obs, prev, arrived_with, info)
            return episode


def random_rollout(env: gym.Env, *, seed: int, rng: np.random.Generator) -> Episode:
    """One episode of a uniform random policy (the baseline every evaluation is compared with)."""
    env.reset(seed=seed)
    episode = Episode()
    while True:
        action = random_action(env.action_space, rng)
        _, reward, terminated, truncated, _ = env.step(to_env_action(action, env.action_space))
        episode.total_reward += float(reward)
        episode.length += 1
        if terminated or truncated:
            return episode


def return_summary(returns: list[float]) -> dict[str, Any]:
    """``{"returns", "return_mean", "return_std", "episodes"}`` of a list of episode returns."""
    return {"episodes": len(returns), "returns": [float(r) for r in returns],
            "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns))}
