"""HTTP downloads that survive a dropped connection, with their progress and a SHA-256 check.

:func:`download` streams a URL to ``NAME.part`` next to its final name, resumes an existing
``.part`` with ``Range: bytes=N-`` (a server that ignores the range and answers 200 restarts it
from zero), retries a dropped connection with a growing pause, checks the size the server
announced and, when given, the SHA-256, and only then renames ``.part`` to the final name. A
checksum mismatch keeps the ``.part`` and names both hashes. Progress is a ``rich`` bar on a
terminal, else a line every 10% (:class:`ByteProgress`). Only the standard library's ``urllib``
talks HTTP; zip extraction is :mod:`.archive`.
"""

from __future__ import annotations

import hashlib
import http.client
import os
import socket
import ssl
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from email.message import Message
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    DownloadColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
    TransferSpeedColumn,
)

from .. import __version__
from ..errors import ConfigError, CsdreamError

CHUNK = 1 << 16
USER_AGENT = f"csdream/{__version__} (Python urllib)"
#: network failures worth another try; anything else (a 404, a full disk) ends the download at once
_TRANSIENT = (ConnectionError, TimeoutError, http.client.HTTPException, ssl.SSLError, urllib.error.URLError)


class _Retry(Exception):
    """A failure after which the download is tried again (the ``.part`` kept, or reset when ``restart``)."""


def human_bytes(count: float) -> str:
    """``812.4 MB``: a byte count in decimal units, as download tools show it."""
    for unit in ("B", "kB", "MB", "GB"):
        if abs(count) < 1000 or unit == "GB":
            return f"{count:.0f} {unit}" if unit == "B" else f"{count:.1f} {unit}"
        count /= 1000
    return f"{count:.1f} GB"


class ByteProgress:
    """Progress of one transfer: a ``rich`` bar (bytes, speed, ETA) when ``bar``, else one line at
    the start, at every 10% and at the end, so that a log shows how far it got."""

    def __init__(self, console: Console, bar: bool) -> None:
        self.console, self.bar = console, bar
        self._progress: Progress | None = None
        self._task: TaskID | None = None
        self._name, self._done, self._decile, self._t0, self._start, self._end = "", 0, 0, 0.0, 0, "100%"
        self._total: int | None = None

    def start(self, name: str, total: int | None, done: int = 0, verb: str = "downloading") -> None:
        """Begin showing ``name`` (``total`` bytes if known), of which ``done`` are already there."""
        self._name, self._total, self._done, self._start, self._t0 = name, total, done, done, time.monotonic()
        self._end = "100%" if verb == "downloading" else verb.removesuffix("ing") + "ed"
        self._decile = 10 * done // total if total else 0
        if self.bar:
            self._progress = Progress(
                TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TransferSpeedColumn(),
                TimeRemainingColumn(), console=self.console, transient=False,
            )
            self._progress.start()
            self._task = self._progress.add_task(f"{verb} {name}", total=total, completed=done)
            return
        size = f" of {human_bytes(total)}" if total else " (size unknown)"
        resumed = f", resuming after {human_bytes(done)}" if done else ""
        self.console.print(f"{verb} {name}{size}{resumed}", highlight=False, soft_wrap=True)

    def advance(self, count: int) -> None:
        """``count`` more bytes are done."""
        self._done += count
        if self._progress is not None and self._task is not None:
            self._progress.update(self._task, advance=count)
        elif self._total and 10 * self._done // self._total > self._decile:
            self._decile = min(10 * self._done // self._total, 10)
            if self._decile < 10:
                self.console.print(f"{self._name}: {self._decile * 10}% ({human_bytes(self._done)} of "
                                   f"{human_bytes(self._total)}{self._speed()})", highlight=False, soft_wrap=True)

    def finish(self, ok: bool = True) -> None:
        """Stop showing the transfer; a line says how it ended when there is no bar."""
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
        elif ok:
            self.console.print(f"{self._name}: {self._end}, {human_bytes(self._done)}{self._speed()}",
                               highlight=False, soft_wrap=True)

    def _speed(self) -> str:
        seconds = time.monotonic() - self._t0
        return f", {human_bytes((self._done - self._start) / seconds)}/s" if seconds > 0.05 else ""


@dataclass(frozen=True)
class Downloaded:
    """A completed download."""

    path: Path
    url: str
    size: int
    sha256: str


@contextmanager
def new_folder(folder: Path) -> Iterator[Path]:
    """Make ``folder`` (and its parents) for the block; on a failure, remove those of them that it
    made and that are still empty, so that a download refused or failed before its first byte
    leaves nothing behind."""
    made = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        yield folder
    except BaseException:
        for path in made:  # deepest first
            try:
                path.rmdir()
            except OSError:
                break
        raise


def sha256_file(path: Path) -> str:
    """The SHA-256 of a file, as 64 lower-case hex digits."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()


def check_sha256(path: Path, actual: str, expected: str | None, kept: str) -> None:
    """Raise a one-line :class:`CsdreamError` naming both hashes when ``expected`` is given and differs."""
    if expected is not None and actual != expected:
        raise CsdreamError(f"SHA-256 mismatch for '{path}': expected {expected}, got {actual}; {kept}")


def check_url(url: str, option: str) -> str:
    """``url`` if it is an http(s) address, else a :class:`ConfigError` naming ``option``."""
    parsed = urllib.parse.urlparse(url)
    if parsed.scheme not in ("http", "https") or not parsed.netloc:
        raise ConfigError(f"{option} '{url}' is not an http or https address")
    return url


def download(url: str, dest: Path, progress: ByteProgress, *, expected_sha256: str | None = None,
             offline: str = "--from-archive FILE", attempts: int = 4, backoff_s: float = 1.0,
             timeout_s: float = 30.0) -> Downloaded:
    """Download ``url`` to ``dest`` through ``dest.part`` (resumed if present; see the module).

    Raises :class:`CsdreamError` when the server cannot be reached or refuses (naming the URL), when
    every attempt failed (the ``.part`` kept for the next run), or on a SHA-256 mismatch (the
    ``.part`` kept). An ``OSError`` writing the file propagates (the CLI words it). ``offline``
    is the option that gives a copy obtained otherwise, named when the server cannot be reached.
    """
    part = dest.with_name(dest.name + ".part")
    for attempt in range(1, attempts + 1):
        try:
            _fetch_into(url, part, progress, timeout_s, offline)
            break
        except _Retry as exc:
            kept = part.stat().st_size if part.exists() else 0
            if attempt == attempts:
                then = (f"{human_bytes(kept)} are kept in '{part}': re-run the same command to resume" if kept
                        else f"check the network and re-run, or download the file by other means and pass {offline}")
                raise CsdreamError(f"could not download '{url}' ({exc}) after {attempts} attempts; {then}") from None
            pause = backoff_s * 2 ** (attempt - 1)
            progress.console.print(f"{dest.name}: {exc}; trying again in {pause:g} s from byte {kept}",
                                   highlight=False, soft_wrap=True)
            time.sleep(pause)
    digest = sha256_file(part)
    check_sha256(part, digest, expected_sha256,
                 "the download is kept there: delete it to download again, or check --sha256")
    os.replace(part, dest)
    return Downloaded(dest, url, dest.stat().st_size, digest)


def _fetch_into(url: str, part: Path, progress: ByteProgress, timeout_s: float, offline: str) -> None:
    """One attempt: append the rest of ``url`` to ``part``; :class:`_Retry` on a transient failure."""
    have = part.stat().st_size if part.exists() else 0
    headers = {"User-Agent": USER_AGENT, **({"Range": f"bytes={have}-"} if have else {})}
    try:
        response = urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout_s)
    except urllib.error.HTTPError as exc:
        _http_failure(url, exc, part, have)
        return
    except _TRANSIENT as exc:
        reason = getattr(exc, "reason", exc)
        if isinstance(reason, socket.gaierror) and reason.errno != socket.EAI_AGAIN:
            raise CsdreamError(
                f"could not reach '{url}': {reason.strerror or reason} (no network, or a wrong address); check the "
                f"network and the address, or download the file by other means and pass {offline}"
            ) from None
        raise _Retry(f"could not connect: {one_line(reason)}") from None
    with response:
        if have and response.status == 200:
            progress.console.print(f"{part.name}: the server ignored the resume request; starting again from zero",
                                   highlight=False, soft_wrap=True)
            have = 0
        elif have and _range_start(response.headers) != have:
            part.unlink()
            raise _Retry("the server resumed at the wrong offset; starting again")
        length = response.headers.get("Content-Length")
        total = have + int(length) if length and length.isdigit() else None
        progress.start(part.name.removesuffix(".part"), total, have)
        done = have
        try:
            with open(part, "ab" if have else "wb") as out:
                while chunk := response.read(CHUNK):
                    out.write(chunk)
                    done += len(chunk)
                    progress.advance(len(chunk))
        except _TRANSIENT as exc:
            progress.finish(ok=False)
            raise _Retry(f"connection lost: {one_line(exc)}") from None
        progress.finish(ok=total is None or done >= total)
        if total is not None and done < total:
            raise _Retry(f"connection closed after {done} of {total} bytes")


def _http_failure(url: str, exc: urllib.error.HTTPError, part: Path, have: int) -> None:
    """A 416 on a complete ``.part`` is success; a 5xx, 408 or 429 is retried; any other status ends it."""
    if exc.code == 416 and have:
        total = (exc.headers.get("Content-Range") or "").rpartition("/")[2]
        if total.isdigit() and int(total) == have:
            return  # the .part already holds every byte
        part.unlink()
        raise _Retry("the server refused to resume; starting again from zero") from None
    if exc.code >= 500 or exc.code in (408, 429):
        raise _Retry(f"HTTP {exc.code} {exc.reason}") from None
    raise CsdreamError(f"'{url}' answered HTTP {exc.code} {exc.reason}: check the address") from None


def _range_start(headers: Message) -> int | None:
    """The first byte of a ``Content-Range: bytes START-END/TOTAL`` answer, or None."""
    value = (headers.get("Content-Range") or "").removeprefix("bytes ").partition("-")[0].strip()
    return int(value) if value.isdigit() else None


def one_line(exc: object) -> str:
    """An exception's message on one line (its type's name when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__
