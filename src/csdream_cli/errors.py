"""User-facing errors: one clear line, a did-you-mean where a name was misspelt.

Every mistake a user can make (a bad preset name, a wrong config type, a missing video folder)
raises :class:`CsdreamError`. The CLI prints its message as a single line on stderr and exits
non-zero without a traceback (unless ``--debug``).
"""

from __future__ import annotations

import difflib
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


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest candidate, or ``""`` if none is close."""
    matches = difflib.get_close_matches(str(name), sorted(set(candidates)), n=1, cutoff=0.6)
    return f" (did you mean '{matches[0]}'?)" if matches else ""


def unknown_name(what: str, name: str, candidates: Iterable[str]) -> str:
    """Format ``unknown <what> 'name' (did you mean ...?); choose from: a, b, c``."""
    cands = sorted(set(candidates))
    return f"unknown {what} '{name}'{did_you_mean(name, cands)}; choose from: {', '.join(cands) or '(none)'}"
