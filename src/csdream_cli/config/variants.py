"""The paper's ablation variants as one name: ``csdreamer``, ``no_mi``, ``no_cd`` and ``dreamer``.

``csdreamer``, ``no_mi`` and ``no_cd`` are variants of the ``csrssm`` world model; ``dreamer`` is
the ``rssm`` baseline (DreamerV3). Switching between the two backends maps the task-relevant
branch's settings onto the baseline's single latent (``s_deter`` <-> ``deter`` ...), so a sweep
compares models of the same size, and drops what the other backend does not have (the c-branch,
λ). Works on the merged config dict, before validation.
"""

from __future__ import annotations

import copy
from typing import Any

from ..errors import ConfigError, unknown_name

VARIANTS = ("csdreamer", "no_mi", "no_cd", "dreamer")
#: which variants have the decoupling regulariser (and therefore a λ)
HAS_LAMBDA = ("csdreamer",)

# csrssm key -> rssm key for the task-relevant branch; other keys are shared by name.
_S_TO_SINGLE = {
    "s_stoch": "stoch",
    "s_classes": "classes",
    "s_deter": "deter",
    "s_hidden": "hidden",
    "beta_dyn_s": "beta_dyn",
    "beta_rep_s": "beta_rep",
}
_CS_ONLY = ("c_stoch", "c_classes", "c_deter", "c_hidden", "beta_dyn_c", "beta_rep_c", "lambda_mi", "variant")


def check_variant(name: str) -> str:
    if name not in VARIANTS:
        raise ConfigError(unknown_name("variant", name, VARIANTS))
    return name


def apply_variant(data: dict[str, Any], variant: str, lambda_mi: float | None = None) -> dict[str, Any]:
    """A copy of the config dict ``data`` set to ``variant`` (and ``lambda_mi`` where it applies)."""
    check_variant(variant)
    if lambda_mi is not None and variant not in HAS_LAMBDA:
        raise ConfigError(f"variant '{variant}' has no decoupling regulariser, so λ={lambda_mi} does not apply")
    if lambda_mi is not None and lambda_mi < 0:
        raise ConfigError(f"λ must be >= 0, got {lambda_mi}")
    out = copy.deepcopy(data)
    wm = dict(out.get("world_model") or {})
    name = wm.get("name", "csrssm")
    if variant == "dreamer":
        if name != "rssm":
            wm = {_S_TO_SINGLE.get(k, k): v for k, v in wm.items() if k not in _CS_ONLY}
        wm["name"], wm["variant"] = "rssm", "dreamer"
    else:
        if name == "rssm":
            single_to_s = {v: k for k, v in _S_TO_SINGLE.items()}
            wm = {single_to_s.get(k, k): v for k, v in wm.items() if k != "variant"}
        wm["name"], wm["variant"] = "csrssm", variant
        if lambda_mi is not None:
            wm["lambda_mi"] = float(lambda_mi)
    out["world_model"] = wm
    return out


def variant_of(world_model_name: str, params: Any) -> str:
    """The variant name of a resolved world-model section."""
    return "dreamer" if world_model_name == "rssm" else str(getattr(params, "variant", world_model_name))
