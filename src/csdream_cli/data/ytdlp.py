"""Fetching one video with the yt-dlp Python API (``yt_dlp.YoutubeDL``), quietly.

yt-dlp is the optional extra ``csdream[data]``: :func:`check_yt_dlp` says how to install it
without importing it. A download asks for one file that holds the video (no merge, so no ffmpeg),
at most 480 lines where the height is known, and names the extractor for a YouTube address or a
direct link to a video file, so that yt-dlp does not try the patterns of its ~1900 extractors.
yt-dlp's own messages are not shown: each clip's outcome is one line of csdream's own.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from ..distractors.video_io import VIDEO_EXTENSIONS
from ..errors import CsdreamError

#: one file that holds the video (no merge, so no ffmpeg), at most 480 lines where the height is known
FORMAT = "bv*[height<=?480][ext=mp4]/b[height<=?480]/bv*/b"
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")

_NO_YT_DLP = "yt-dlp is not installed (it fetches the Kinetics clips from YouTube): pip install 'csdream[data]'"


def check_yt_dlp() -> None:
    """One line saying how to install yt-dlp when it is missing (cheap: nothing is imported)."""
    try:
        found = importlib.util.find_spec("yt_dlp") is not None
    except (ImportError, ValueError):  # ValueError: a module set to None in sys.modules
        found = False
    if not found:
        raise CsdreamError(_NO_YT_DLP)


def require_yt_dlp() -> Any:
    """The ``yt_dlp`` module, or one line saying how to install it."""
    try:
        import yt_dlp  # an optional extra, imported when used
    except ImportError:
        raise CsdreamError(_NO_YT_DLP) from None
    return yt_dlp


class _SilentLogger:
    """yt-dlp's messages are not shown: each clip's outcome is one line of csdream's own."""

    def debug(self, message: str) -> None:
        pass

    info = warning = error = debug


def download_video(yt_dlp: Any, url: str, work: Path, stem: str) -> Path:
    """Download the video at ``url`` into ``work/<stem>.<ext>`` (one file, so no ffmpeg merge) and
    return its path; yt-dlp's ``DownloadError`` when it cannot (gone, private, removed, no network)."""
    template = stem.replace("%", "%%") + ".%(ext)s"
    options = {"outtmpl": str(work / template), "format": FORMAT, "quiet": True, "no_warnings": True,
               "noprogress": True, "logger": _SilentLogger(), "noplaylist": True, "retries": 3,
               "socket_timeout": 30, "overwrites": True, "cachedir": False}
    with yt_dlp.YoutubeDL(options) as ydl:
        info = ydl.extract_info(url, download=True, ie_key=extractor_for(url)) or {}
    for done in info.get("requested_downloads") or []:
        if done.get("filepath") and Path(done["filepath"]).is_file():
            return Path(done["filepath"])
    found = sorted(work.glob(f"{stem}.*"))
    if not found:
        raise yt_dlp.utils.DownloadError(f"yt-dlp reported no downloaded file for {url}")
    return found[0]


def extractor_for(url: str) -> str | None:
    """The yt-dlp extractor for ``url``: ``Youtube`` for a YouTube address, ``Generic`` for a direct
    link to a video file, else None (yt-dlp tries its ~1900 extractors' patterns, a second or more)."""
    parsed = urlparse(url)
    host = (parsed.hostname or "").lower()
    if host == "youtu.be" or host == "youtube.com" or host.endswith(".youtube.com"):
        return "Youtube"
    if parsed.scheme in ("http", "https") and Path(parsed.path).suffix.lower() in VIDEO_EXTENSIONS:
        return "Generic"
    return None


def one_line(exc: BaseException) -> str:
    """An exception's message on one line, without yt-dlp's ``ERROR:`` prefix and colours."""
    text = " ".join(_ANSI.sub("", str(exc)).split()).removeprefix("ERROR: ")
    return text[:300] or type(exc).__name__
