"""What a resumed run may change: one rule for ``csdream train`` and ``csdream ablate``."""

from __future__ import annotations

from typing import Any

from .loader import ResolvedConfig, flatten_dotted

#: config keys (prefixes) a resumed run may change: the loop's settings, the device, and the precision
#: (parameters and optimiser state are float32 whatever it is; a run made before ``auto`` became
#: the default saved ``agent.precision: fp32``), and the free-text description
RESUMABLE_CHANGES = ("train.", "device", "agent.precision", "description")


def config_changes(old: dict[str, Any], new: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """Dotted keys whose values differ between two resolved configs."""
    a, b = flatten_dotted(old), flatten_dotted(new)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


Changes = dict[str, tuple[Any, Any]]


def resume_changes(saved: ResolvedConfig, wanted: ResolvedConfig) -> tuple[Changes, Changes]:
    """``(allowed, refused)``: the settings a resume would change, split by :data:`RESUMABLE_CHANGES`.

    Both configs are compared *after validation*, so a key added to the schema since the run was
    made compares as its default, not as missing: a run saved by an older csdream resumes unless a
    setting it was trained with really differs.
    """
    changed = config_changes(saved.raw, wanted.raw)
    allowed = {k: v for k, v in changed.items() if k.startswith(RESUMABLE_CHANGES)}
    refused = {k: v for k, v in changed.items() if k not in allowed}
    return allowed, refused


def describe_refusal(where: str, refused: Changes, asker: str) -> str:
    """One line naming the first refused change (and how many more) for a ``RunDirError``."""
    key, (old_v, new_v) = next(iter(refused.items()))
    more = f" (and {len(refused) - 1} more)" if len(refused) > 1 else ""
    return f"{where} was trained with {key}={old_v!r}, {asker} asks for {new_v!r}{more}"
