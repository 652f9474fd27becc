"""Playing a collection of clips as a background: DBC's continuous buffer, DCS's ping-pong, and more.

A :class:`ClipStore` is an indexed collection of clips (decoded videos, JPEG folders, procedural
clips) that answers "how long is clip *i*" and "frame *t* of clip *i*". :class:`ClipBackground`
turns one into a :class:`~csdream_cli.distractors.base.BackgroundSource` with one of four
playback modes:

* ``continuous`` (DBC ``RandomVideoSource``): at the first reset the clips are shuffled and read
  until ``total_frames`` frames are collected (cycling through a fresh shuffle if they run out),
  and a random start frame is drawn; the buffer then plays on, wrapping around, across episodes
  (each reset consumes one frame, as DBC's reset observation does).
* ``random_per_episode``: every reset draws a clip and a start frame; it plays forward and loops.
* ``ping_pong`` (DCS ``dynamic=True``): every reset draws a clip, a start frame and a direction;
  playback moves one frame per step and reverses at either end, so motion never cuts. DCS clamps
  at the last frame (showing it twice) and not at the first; here both ends reflect alike.
* ``static`` (DCS ``dynamic=False``): every reset draws a clip and one frame that stays put.

Clips that cannot be decoded are skipped with a warning; if none can, a
:class:`~csdream_cli.errors.ConfigError` names where they came from.
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Literal

import numpy as np

from ..errors import ConfigError
from .base import BackgroundSource, as_rgb
from .video_io import UnreadableVideo

PlaybackMode = Literal["continuous", "random_per_episode", "ping_pong", "static"]


class ClipStore(ABC):
    """An indexed collection of clips of one frame size."""

    def __init__(self, names: Sequence[str], origin: str) -> None:
        self.names = list(names)
        self.origin = origin  #: where the clips come from, for messages ("video files under '/x'")

    def __len__(self) -> int:
        return len(self.names)

    @abstractmethod
    def length(self, index: int) -> int:
        """Frames in clip ``index``; 0 if it cannot be decoded."""

    @abstractmethod
    def frame(self, index: int, t: int) -> np.ndarray:
        """Frame ``t`` of clip ``index``: ``uint8`` ``(H, W, 1)`` or ``(H, W, 3)``."""


class DecodedClipStore(ClipStore):
    """Clips decoded on first use by ``load(index)`` (typically through the per-process cache)."""

    def __init__(
        self, names: Sequence[str], origin: str, load: Callable[[int], np.ndarray], unreadable: Iterable[int] = ()
    ) -> None:
        super().__init__(names, origin)
        self._load = load
        self._frames: dict[int, np.ndarray] = {}
        self._unreadable: set[int] = set(unreadable)  #: clips known not to decode (already warned about)

    def length(self, index: int) -> int:
        return 0 if index in self._unreadable else len(self.frames(index))

    def frames(self, index: int) -> np.ndarray:
        """All frames of clip ``index`` (an empty array if it cannot be decoded)."""
        cached = self._frames.get(index)
        if cached is not None:
            return cached
        if index in self._unreadable:
            return np.zeros((0, 1, 1, 1), np.uint8)
        try:
            frames = self._load(index)
        except UnreadableVideo as exc:
            self._unreadable.add(index)
            warnings.warn(f"skipping unreadable video '{self.names[index]}': {exc}", RuntimeWarning, stacklevel=3)
            return np.zeros((0, 1, 1, 1), np.uint8)
        self._frames = {index: frames}  # the process-wide cache keeps the rest; hold one clip here
        return frames

    def frame(self, index: int, t: int) -> np.ndarray:
        return self.frames(index)[t]


def _ping_pong_position(phase: int, length: int) -> int:
    """Clip position of a ping-pong phase in ``[0, 2(length-1))``."""
    return phase if phase < length else 2 * (length - 1) - phase


class ClipBackground(BackgroundSource):
    """A :class:`BackgroundSource` that plays a :class:`ClipStore` in one :data:`PlaybackMode`."""

    def __init__(
        self,
        store: ClipStore,
        size: tuple[int, int],
        mode: PlaybackMode,
        *,
        total_frames: int | None = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(size)
        if len(store) == 0:
            raise ConfigError(f"no clips to play from {store.origin}")
        self.store = store
        self.mode: PlaybackMode = mode
        self.total_frames = total_frames
        self._info = dict(info or {})
        self._clip = 0
        self._phase = 0  # frame index, or ping-pong phase
        self._sequence: tuple[np.ndarray, np.ndarray] | None = None  # continuous: (clip, t) per frame

    # ------------------------------------------------------------------ choosing clips

    def _draw_clip(self, rng: np.random.Generator) -> tuple[int, int]:
        """A random readable clip and its length (unreadable ones are dropped and redrawn)."""
        candidates = list(range(len(self.store)))
        while candidates:
            index = candidates[int(rng.integers(len(candidates)))]
            length = self.store.length(index)
            if length > 0:
                return index, length
            candidates.remove(index)
        raise ConfigError(f"none of the {len(self.store)} clips in {self.store.origin} could be decoded by OpenCV")

    def _build_sequence(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """DBC's buffer: shuffled clips read in order until ``total_frames`` (or one full pass)."""
        clips: list[np.ndarray] = []
        times: list[np.ndarray] = []
        collected = 0
        target = self.total_frames
        while target is None or collected < target:
            added = 0
            for index in rng.permutation(len(self.store)):
                length = self.store.length(int(index))
                if target is not None:
                    length = min(length, target - collected)
                if length <= 0:
                    continue
                clips.append(np.full(length, index, np.int32))
                times.append(np.arange(length, dtype=np.int32))
                collected += length
                added += length
                if target is not None and collected >= target:
                    break
            if added == 0:
                raise ConfigError(
                    f"none of the {len(self.store)} clips in {self.store.origin} could be decoded by OpenCV"
                )
            if target is None:
                break
        return np.concatenate(clips), np.concatenate(times)

    # ------------------------------------------------------------------ BackgroundSource

    def reset(self, rng: np.random.Generator) -> None:
        if self.mode == "continuous":
            if self._sequence is None:
                self._sequence = self._build_sequence(rng)
                self._phase = int(rng.integers(len(self._sequence[0])))
            else:
                self.advance(1)
            return
        self._clip, length = self._draw_clip(rng)
        start = int(rng.integers(length))
        if self.mode == "ping_pong":
            forward = bool(rng.integers(2))
            self._phase = start if forward or length == 1 else (2 * (length - 1) - start) % (2 * (length - 1))
        else:
            self._phase = start

    def advance(self, n: int = 1) -> None:
        if n < 0:
            raise ValueError(f"advance(n) needs n >= 0, got {n}")
        if self.mode == "continuous":
            if self._sequence is not None:
                self._phase = (self._phase + n) % len(self._sequence[0])
        elif self.mode == "random_per_episode":
            self._phase = (self._phase + n) % self.store.length(self._clip)
        elif self.mode == "ping_pong":
            length = self.store.length(self._clip)
            if length > 1:
                self._phase = (self._phase + n) % (2 * (length - 1))

    def position(self) -> tuple[int, int]:
        """``(clip index, frame index)`` of the current frame."""
        if self.mode == "continuous":
            if self._sequence is None:
                raise RuntimeError("reset() the background before reading its frames")
            return int(self._sequence[0][self._phase]), int(self._sequence[1][self._phase])
        if self.mode == "ping_pong":
            return self._clip, _ping_pong_position(self._phase, self.store.length(self._clip))
        return self._clip, self._phase

    def direction(self) -> int:
        """Ping-pong: +1 while playing forward, -1 backward (others: +1, or 0 for static)."""
        if self.mode == "static":
            return 0
        if self.mode != "ping_pong":
            return 1
        length = self.store.length(self._clip)
        return 1 if length <= 1 or self._phase < length - 1 else -1

    def frame(self) -> np.ndarray:
        clip, t = self.position()
        return as_rgb(self.store.frame(clip, t))

    def rewind(self) -> None:
        self._sequence = None
        self._phase = 0

    @property
    def run_info(self) -> dict[str, Any]:
        return {**self._info, "playback": self.mode, "total_frames": self.total_frames,
                "size": list(self.size)}
