"""What a data folder holds, and which presets can use it (``csdream data list DIR``).

A folder holds video files (searched recursively, as the ``kinetics`` distractor does: name,
frames, duration, resolution and fps from OpenCV's reading of the header) and frame folders
(sub-folders of images, DAVIS style: frames and resolution). A DAVIS root (``DIR/DAVIS`` or
``DIR`` itself holding ``JPEGImages/480p``) stands for its 480p folder, the one the ``davis``
distractor reads. Each shipped preset whose distractor reads such a folder is named with what it
would use: the ``kinetics`` presets' ``select``, ``split_ratio`` and ``max_videos`` and the
``davis`` presets' ``videos`` and ``num_videos`` are applied to the folder's contents.
"""

from __future__ import annotations

import errno
import fnmatch
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from ..config import preset_names, resolve_dict
from ..distractors.davis import DAVIS17_TRAINING_VIDEOS, DAVIS17_VALIDATION_VIDEOS
from ..distractors.split import train_count
from ..distractors.video_io import list_frame_files, list_video_files
from ..errors import CsdreamError, from_os_error

DAVIS_FRAMES = (Path("DAVIS", "JPEGImages", "480p"), Path("JPEGImages", "480p"))


@dataclass(frozen=True)
class VideoFile:
    """A video file (its path relative to the folder); ``frames`` is None when OpenCV cannot open it."""

    name: str
    frames: int | None
    fps: float | None
    width: int | None
    height: int | None

    @property
    def duration_s(self) -> float | None:
        """Frames divided by frame rate, or None when either is unknown."""
        return self.frames / self.fps if self.frames is not None and self.fps else None


@dataclass(frozen=True)
class FrameFolder:
    """A sub-folder of image files (a DAVIS video)."""

    name: str
    frames: int
    width: int | None
    height: int | None


@dataclass(frozen=True)
class PresetUse:
    """What one preset would use of the folder: ``used`` of ``available`` videos, said in ``detail``."""

    preset: str
    distractor: str
    used: int
    available: int
    detail: str


@dataclass
class Inventory:
    """The contents of a data folder (``folder``: the one to pass as ``simulator.distractor.path``)."""

    given: Path
    folder: Path
    davis_root: bool
    videos: list[VideoFile] = field(default_factory=list)
    frame_folders: list[FrameFolder] = field(default_factory=list)
    presets: list[PresetUse] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """A JSON-serialisable form (``--json``)."""
        return {
            "path": str(self.given), "folder": str(self.folder), "davis_root": self.davis_root,
            "videos": [{**asdict(v), "duration_s": v.duration_s} for v in self.videos],
            "frame_folders": [asdict(f) for f in self.frame_folders],
            "total": {"videos": len(self.videos), "video_frames": sum(v.frames or 0 for v in self.videos),
                      "video_seconds": round(sum(v.duration_s or 0.0 for v in self.videos), 3),
                      "frame_folders": len(self.frame_folders),
                      "folder_frames": sum(f.frames for f in self.frame_folders)},
            "presets": [asdict(p) for p in self.presets],
        }


def data_folder(path: Path) -> tuple[Path, bool]:
    """The folder to inspect for ``path`` and whether ``path`` is a DAVIS root; one line when it is
    missing or not a folder."""
    if not path.exists():
        raise from_os_error(OSError(errno.ENOENT, os.strerror(errno.ENOENT)), path)
    if not path.is_dir():
        raise CsdreamError(f"'{path}' exists and is not a folder; give a folder of video files or of frame folders")
    for frames in DAVIS_FRAMES:
        if (path / frames).is_dir():
            return path / frames, True
    return path, False


def scan(path: Path) -> Inventory:
    """Everything ``csdream data list`` reports about ``path``."""
    folder, davis_root = data_folder(path)
    inventory = Inventory(path, folder, davis_root)
    inventory.videos = [probe_video_file(p, folder) for p in list_video_files(folder)]
    subfolders = sorted((d for d in folder.iterdir() if d.is_dir()), key=lambda d: d.name)
    inventory.frame_folders = [f for f in (probe_frame_folder(d) for d in subfolders) if f is not None]
    inventory.presets = preset_uses([v.name for v in inventory.videos], [f.name for f in inventory.frame_folders])
    return inventory


def probe_video_file(path: Path, folder: Path) -> VideoFile:
    """Frames, frame rate and size of a video file from OpenCV (no frame is decoded)."""
    import cv2  # lazy: keeps the CLI's start cheap

    name = path.relative_to(folder).as_posix()
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            return VideoFile(name, None, None, None, None)
        fps = float(capture.get(cv2.CAP_PROP_FPS)) or None
        return VideoFile(name, int(capture.get(cv2.CAP_PROP_FRAME_COUNT)), fps,
                         int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    finally:
        capture.release()


def probe_frame_folder(folder: Path) -> FrameFolder | None:
    """A sub-folder's image count and the size of its first image, or None when it holds no image."""
    import cv2

    frames = list_frame_files(folder)
    if not frames:
        return None
    first = cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED)
    height, width = (first.shape[0], first.shape[1]) if first is not None else (None, None)
    return FrameFolder(folder.name, len(frames), width, height)


def preset_uses(videos: list[str], frame_folders: list[str]) -> list[PresetUse]:
    """For every shipped preset whose distractor would read this folder, what it would use."""
    uses = []
    for name in preset_names():
        try:
            params = resolve_dict(name).get("simulator", {}).get("distractor", {}) or {}
        except CsdreamError:
            continue
        kind = params.get("name")
        if kind == "kinetics" and videos:
            uses.append(_kinetics_use(name, params, videos))
        elif kind == "davis" and frame_folders:
            uses.append(_davis_use(name, params, frame_folders))
    return uses


def _kinetics_use(preset: str, params: dict[str, Any], videos: list[str]) -> PresetUse:
    """The ``kinetics`` distractor's choice: ``select`` on file names, the split, then ``max_videos``."""
    select, most, ratio = params.get("select"), params.get("max_videos"), params.get("split_ratio")
    chosen = [v for v in videos if select is None or fnmatch.fnmatchcase(PurePosixPath(v).name, select)]
    notes = [f"select '{select}'"] if select is not None else []
    if not chosen:
        return PresetUse(preset, "kinetics", 0, len(videos), f"cannot use it: no file name matches select '{select}'")
    if ratio is not None:
        if len(chosen) < 2:
            return PresetUse(preset, "kinetics", 0, len(videos), f"cannot use it: split {ratio} needs 2 videos or more")
        train = train_count(len(chosen), ratio)
        train, held = (min(train, most), min(len(chosen) - train, most)) if most else (train, len(chosen) - train)
        notes = [*notes, f"split {ratio:g}, alphabetical"] + ([f"max {most}"] if most else [])
        detail = f"{train} train + {held} eval of {len(videos)} videos ({', '.join(notes)})"
        return PresetUse(preset, "kinetics", train + held, len(videos), detail)
    used = min(len(chosen), most) if most else len(chosen)
    if most:
        notes.append(f"max {most}" + (f"; fewer than the {most} it asks for" if len(chosen) < most else ""))
    head = f"{used} of {len(videos)} videos" if notes or used < len(videos) else f"all {used} videos"
    detail = head + (f" ({', '.join(notes)})" if notes else "")
    return PresetUse(preset, "kinetics", used, len(videos), detail)


def _davis_use(preset: str, params: dict[str, Any], folders: list[str]) -> PresetUse:
    """The ``davis`` distractor's choice: ``videos`` (all, DCS's train or val, or names), then ``num_videos``."""
    videos, most = params.get("videos", "all"), params.get("num_videos")
    named = {"train": ("DCS training", DAVIS17_TRAINING_VIDEOS), "val": ("DCS validation", DAVIS17_VALIDATION_VIDEOS)}
    if videos == "all":
        chosen, detail = list(folders), f"all {len(folders)} video folders"
    else:
        if isinstance(videos, str) and videos in named:
            what, wanted = named[videos]
        else:
            what, wanted = "named", tuple(videos) if isinstance(videos, list) else (str(videos),)
        chosen = [v for v in wanted if v in folders]
        detail = f"{len(chosen)} of the {len(wanted)} {what} videos (of {len(folders)} folders)"
    if most and len(chosen) > most:
        chosen, detail = chosen[:most], f"{detail}, the first {most}"
    if not chosen:
        detail = f"cannot use it: {detail}"
    return PresetUse(preset, "davis", len(chosen), len(folders), detail)
