"""Cutting a window out of a video file by frame index, and counting a video's frames (OpenCV).

No ffmpeg is needed: frames are decoded with ``cv2.VideoCapture`` and written with
``cv2.VideoWriter`` (``mp4v``) at the source's size and frame rate. The window [start, end] in
seconds is the frames with index in [round(start * fps), round(end * fps)), so a window of 1 s at
10 fps is 10 frames, whatever the container's seek accuracy.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..distractors.video_io import UnreadableVideo


def cut_clip(source: Path, dest: Path, start: float, end: float) -> tuple[int, str]:
    """Write the frames of ``source`` with index in [round(start * fps), round(end * fps)) to
    ``dest`` (mp4v, same size and fps). Returns the frame count and a note when the video ends
    early; :class:`UnreadableVideo` when it does not open or has no frame in the window."""
    import cv2  # lazy: keeps the CLI's start cheap

    capture = cv2.VideoCapture(str(source))
    writer = None
    written = index = 0
    try:
        fps = capture.get(cv2.CAP_PROP_FPS) if capture.isOpened() else 0.0
        if not fps or not math.isfinite(fps) or fps <= 0:
            raise UnreadableVideo(f"OpenCV cannot decode the downloaded video ({source.suffix or 'no extension'})")
        first, last = round(start * fps), round(end * fps)
        while index < last:
            if index < first:
                if not capture.grab():
                    break
            else:
                ok, frame = capture.read()
                if not ok or frame is None:
                    break
                if writer is None:
                    writer = cv2.VideoWriter(str(dest), cv2.VideoWriter.fourcc(*"mp4v"), fps,
                                             (frame.shape[1], frame.shape[0]))
                    if not writer.isOpened():
                        raise UnreadableVideo(f"OpenCV cannot write an mp4v video to '{dest}'")
                writer.write(frame)
                written += 1
            index += 1
    finally:
        capture.release()
        if writer is not None:
            writer.release()
    if not written:
        dest.unlink(missing_ok=True)
        raise UnreadableVideo(f"no frame in the window {start:g}-{end:g} s "
                              f"(the video has {index} frames at {fps:g} fps)")
    short = written < last - first
    return written, f"the video ends early: {written} of {last - first} frames" if short else ""


def count_frames(path: Path) -> int | None:
    """The frame count OpenCV reads from a video's header, or None when it cannot open it."""
    import cv2

    capture = cv2.VideoCapture(str(path))
    try:
        return int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else None
    finally:
        capture.release()
