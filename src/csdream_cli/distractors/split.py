"""The train/eval split of a video collection: alphabetical, by ratio (paper Appendix E.4).

With ``ratio=None`` both splits use every video, as DBC did (it read the same ``driving_car``
folder for training and evaluation). With ``ratio=0.8`` the names are sorted and the first
``floor(0.8 * n)`` train, the rest evaluate: 641 Kinetics ``driving_car`` videos give 512 : 129,
the numbers the paper reports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import ConfigError
from .base import SPLITS


@dataclass(frozen=True)
class VideoSplit:
    """The videos one split uses, and what the run must record about the split."""

    split: str
    ratio: float | None
    videos: list[str]
    train_count: int
    eval_count: int

    def run_info(self) -> dict[str, Any]:
        """JSON-serialisable record of the split and its resolved video list."""
        return {
            "split": self.split,
            "split_ratio": self.ratio,
            "train_videos": self.train_count,
            "eval_videos": self.eval_count,
            "videos": list(self.videos),
        }


def train_count(n: int, ratio: float) -> int:
    """How many of ``n`` videos train under ``ratio``: ``floor(ratio * n)``, keeping both sides non-empty."""
    return min(max(math.floor(ratio * n + 1e-9), 1), n - 1)


def split_videos(names: Sequence[str], ratio: float | None, split: str, *, what: str = "video") -> VideoSplit:
    """The videos of ``split`` ("train" or "eval") among ``names`` (any order; sorted here).

    Raises :class:`ConfigError` when a ratio is asked of fewer than two videos.
    """
    if split not in SPLITS:
        raise ConfigError(f"unknown split '{split}'; choose from: {', '.join(SPLITS)}")
    ordered = sorted(names)
    if ratio is None:
        return VideoSplit(split, None, ordered, len(ordered), len(ordered))
    if not 0.0 < ratio < 1.0:
        raise ConfigError(f"simulator.distractor.split_ratio must be between 0 and 1, got {ratio}")
    if len(ordered) < 2:
        raise ConfigError(
            f"simulator.distractor.split_ratio={ratio} needs at least 2 {what}s to split, found {len(ordered)}"
        )
    k = train_count(len(ordered), ratio)
    chosen = ordered[:k] if split == "train" else ordered[k:]
    return VideoSplit(split, ratio, chosen, k, len(ordered) - k)
