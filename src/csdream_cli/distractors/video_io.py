"""Reading and writing videos with OpenCV, and a per-process cache of decoded, resized frames.

Decoding happens once per (file, size, gray) in a process: frames are converted (BGR -> RGB, or
to gray with ``COLOR_BGR2GRAY``), resized once with ``INTER_AREA`` to the size the simulator asked
for, and kept as read-only ``uint8`` arrays of shape ``(T, H, W, C)`` with ``C`` 1 or 3. Every
environment of the process (train, eval, vectorised copies) shares them. The cache evicts the
least recently used videos beyond ``CSDREAM_VIDEO_CACHE_MB`` (default 2048 MiB).

``cv2`` is imported on first use, so importing this module stays cheap.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

VIDEO_EXTENSIONS: frozenset[str] = frozenset(
    {".mp4", ".avi", ".mkv", ".webm", ".mov", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".gif"}
)
IMAGE_EXTENSIONS: frozenset[str] = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".webp"})


class UnreadableVideo(Exception):
    """OpenCV could not decode a single frame of a video file or frame folder."""


def _cv2() -> Any:
    import cv2  # lazy: keeps plugin imports cheap

    return cv2


def list_video_files(folder: Path) -> list[Path]:
    """Every video file under ``folder`` (recursively), sorted by path relative to it."""
    found = [p for p in folder.rglob("*") if p.suffix.lower() in VIDEO_EXTENSIONS and p.is_file()]
    return sorted(found, key=lambda p: p.relative_to(folder).as_posix())


def list_frame_files(folder: Path) -> list[Path]:
    """The image files directly inside ``folder``, sorted by name (DAVIS ``00000.jpg`` ...)."""
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()),
                  key=lambda p: p.name)


def _convert(image_bgr: np.ndarray, size: tuple[int, int], gray: bool) -> np.ndarray:
    cv2 = _cv2()
    height, width = size
    if image_bgr.ndim == 2:
        image = image_bgr if gray else cv2.cvtColor(image_bgr, cv2.COLOR_GRAY2RGB)
    elif gray:
        image = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)
    else:
        image = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2RGB)
    if image.shape[:2] != (height, width):
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)  # cv2 takes (w, h)
    return image.reshape(height, width, 1) if gray else image


def _stack(frames: list[np.ndarray], where: Path) -> np.ndarray:
    if not frames:
        raise UnreadableVideo(f"no frame of '{where}' could be decoded")
    out = np.stack(frames).astype(np.uint8, copy=False)
    out.flags.writeable = False
    return out


def decode_video(path: Path, size: tuple[int, int], gray: bool, max_frames: int | None = None) -> np.ndarray:
    """All frames (or the first ``max_frames``) of a video file, converted and resized.

    Raises :class:`UnreadableVideo` when OpenCV cannot open it or decodes no frame.
    """
    cv2 = _cv2()
    capture = cv2.VideoCapture(str(path))
    frames: list[np.ndarray] = []
    try:
        if not capture.isOpened():
            raise UnreadableVideo(f"OpenCV cannot open '{path}'")
        while max_frames is None or len(frames) < max_frames:
            ok, image = capture.read()
            if not ok or image is None:
                break
            frames.append(_convert(image, size, gray))
    finally:
        capture.release()
    return _stack(frames, path)


def decode_frame_folder(folder: Path, size: tuple[int, int], gray: bool) -> np.ndarray:
    """The sorted image files of a folder (a DAVIS video) as frames; unreadable images are skipped."""
    cv2 = _cv2()
    flag = cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR
    frames = []
    for file in list_frame_files(folder):
        image = cv2.imread(str(file), flag)
        if image is not None:
            frames.append(_convert(image, size, gray))
    return _stack(frames, folder)


def probe_video(path: Path) -> bool:
    """Whether OpenCV can open ``path`` and decode its first frame (cheap; nothing is cached)."""
    cv2 = _cv2()
    capture = cv2.VideoCapture(str(path))
    try:
        return bool(capture.isOpened() and capture.read()[0])
    finally:
        capture.release()


class FrameCache:
    """A thread-safe LRU of decoded videos, bounded by total bytes."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[tuple[Any, ...], np.ndarray] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, key: tuple[Any, ...]) -> np.ndarray | None:
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key: tuple[Any, ...], value: np.ndarray) -> None:
        with self._lock:
            if key in self._items:
                return
            self._items[key] = value
            self._bytes += value.nbytes
            while self._bytes > self.max_bytes and len(self._items) > 1:
                _, evicted = self._items.popitem(last=False)
                self._bytes -= evicted.nbytes

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0

    def __len__(self) -> int:
        return len(self._items)

    @property
    def nbytes(self) -> int:
        return self._bytes


FRAME_CACHE = FrameCache(int(os.environ.get("CSDREAM_VIDEO_CACHE_MB", "2048")) * 2**20)


def _file_key(path: Path) -> tuple[str, int, int]:
    stat = path.stat()
    return (str(path.resolve()), stat.st_mtime_ns, stat.st_size)


def cached_video(path: Path, size: tuple[int, int], gray: bool) -> np.ndarray:
    """:func:`decode_video` through :data:`FRAME_CACHE` (keyed on file, mtime, size and gray)."""
    key = ("video", *_file_key(path), tuple(size), bool(gray))
    frames = FRAME_CACHE.get(key)
    if frames is None:
        frames = decode_video(path, size, gray)
        FRAME_CACHE.put(key, frames)
    return frames


def cached_frame_folder(folder: Path, size: tuple[int, int], gray: bool) -> np.ndarray:
    """:func:`decode_frame_folder` through :data:`FRAME_CACHE`."""
    files = list_frame_files(folder)
    stamp = max((f.stat().st_mtime_ns for f in files), default=0)
    key = ("frames", str(folder.resolve()), len(files), stamp, tuple(size), bool(gray))
    frames = FRAME_CACHE.get(key)
    if frames is None:
        frames = decode_frame_folder(folder, size, gray)
        FRAME_CACHE.put(key, frames)
    return frames


def write_frame_folder(folder: Path, frames: Sequence[np.ndarray], quality: int = 95) -> Path:
    """Write RGB frames as ``00000.jpg, 00001.jpg, ...`` (the DAVIS layout); returns ``folder``."""
    cv2 = _cv2()
    folder.mkdir(parents=True, exist_ok=True)
    for index, frame in enumerate(frames):
        bgr = cv2.cvtColor(np.ascontiguousarray(frame, dtype=np.uint8), cv2.COLOR_RGB2BGR)
        if not cv2.imwrite(str(folder / f"{index:05d}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)]):
            raise OSError(f"OpenCV cannot write '{folder / f'{index:05d}.jpg'}'")
    return folder
