"""User-facing errors: one clear line, a did-you-mean where a name was misspelt.

Every mistake a user can make (a bad preset name, a wrong config type, a missing video folder)
raises :class:`CsdreamError`. The CLI prints its message as a single line on stderr and exits
non-zero without a traceback (unless ``--debug``). An operating-system failure that is expected
(a file where a folder should be, a read-only place, a full disk, bytes that are not UTF-8) is
turned into such an error by :func:`from_os_error`, the one place that words them.
"""

from __future__ import annotations

import difflib
import errno
import math
from collections.abc import Iterable


class CsdreamError(Exception):
    """An error caused by the user's input, shown as one line without a traceback."""

    exit_code: int = 2


class ConfigError(CsdreamError):
    """A configuration value, key, preset or override is invalid."""


class PluginError(CsdreamError):
    """A plugin is unknown, broken, or does not provide what was asked of it."""


class RunDirError(CsdreamError):
    """A run directory is missing, not a run, or incompatible with the request."""


class WriteError(CsdreamError):
    """A write failed or cannot happen (a read-only place, no permission, a full disk): exit 4.
    What was written before is intact; the fix is a writable place or free space, then the same command."""

    exit_code = 4


#: (what is wrong with the path, how to fix it) for each expected errno
_OS_PROBLEMS: dict[int, tuple[str, str]] = {
    errno.EROFS: ("is on a read-only file system", "choose a folder on a writable file system (or remount it read-write)"),
    errno.EACCES: ("cannot be accessed: permission denied", "fix its permissions or choose another place"),
    errno.EPERM: ("cannot be accessed: operation not permitted", "fix its permissions or choose another place"),
    errno.ENOSPC: ("could not be written: no space left on device", "free some space and re-run the same command"),
    errno.EDQUOT: ("could not be written: disk quota exceeded", "free some space and re-run the same command"),
    errno.EFBIG: ("could not be written: file too large", "free some space or choose another file system"),
    errno.EIO: ("could not be written: input/output error", "check the disk, then re-run the same command"),
    errno.EEXIST: ("exists and is not a folder", "give a folder path (it is created if missing) or move the file away"),
    errno.ENOTDIR: ("cannot be used: a part of it is a file, not a folder", "give a path whose parents are folders"),
    errno.EISDIR: ("is a folder, not a file", "give the path of a file"),
    errno.ENOENT: ("does not exist", "check the path"),
    errno.ELOOP: ("is a symbolic link, which csdream does not follow", "replace the link by the file or folder itself"),
    errno.ENAMETOOLONG: ("is too long a path for this file system", "choose a shorter path"),
}
#: errno values that mean the input was wrong (exit 2); every other one is a place that cannot be
#: written or a write that failed (exit 4)
BAD_INPUT_ERRNOS = frozenset({errno.EEXIST, errno.ENOTDIR, errno.EISDIR, errno.ENOENT, errno.ELOOP, errno.ENAMETOOLONG})


def from_os_error(exc: OSError | UnicodeDecodeError, path: object = None) -> CsdreamError:
    """The one-line :class:`CsdreamError` for an operating-system failure: the path, what is wrong,
    how to fix it. A place that cannot be written or a failed write is a :class:`WriteError`
    (exit 4); a file where a folder is expected, a missing path or bytes that are not UTF-8 are bad
    input (exit 2)."""
    if isinstance(exc, UnicodeDecodeError):
        where = f"'{path}'" if path is not None else "a file"
        return CsdreamError(
            f"{where} is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}): "
            "it is damaged or not a text file; give a UTF-8 text file"
        )
    name = path if path is not None else exc.filename
    shown = f"'{name}'" if name is not None else "a file"
    problem, fix = _OS_PROBLEMS.get(exc.errno or 0, (f"failed: {exc.strerror or exc}", "check the path and re-run"))
    message = f"{shown} {problem}; {fix}"
    return CsdreamError(message) if exc.errno in BAD_INPUT_ERRNOS else WriteError(message)


def resume_fix(code: int | None) -> str:
    """What to do after a write into a run failed with ``code``, before re-running the same command."""
    if code in (errno.EROFS, errno.EACCES, errno.EPERM):
        return "Make the run folder writable and re-run the same command to resume"
    return "Free some space and re-run the same command to resume"


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest candidate, or ``""`` if none is close."""
    matches = difflib.get_close_matches(str(name), sorted(set(candidates)), n=1, cutoff=0.6)
    return f" (did you mean '{matches[0]}'?)" if matches else ""


def unknown_name(what: str, name: str, candidates: Iterable[str]) -> str:
    """Format ``unknown <what> 'name' (did you mean ...?); choose from: a, b, c``."""
    cands = sorted(set(candidates))
    return f"unknown {what} '{name}'{did_you_mean(name, cands)}; choose from: {', '.join(cands) or '(none)'}"


def non_negative_number(text: str, not_a_number: str, out_of_range: str) -> float:
    """``float(text)`` if it is a finite number >= 0; else a :class:`ConfigError` with the message
    for the case (what was given and what would be accepted)."""
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(not_a_number) from None
    if not math.isfinite(value) or value < 0:
        raise ConfigError(out_of_range)
    return value
