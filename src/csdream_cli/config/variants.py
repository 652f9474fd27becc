"""Variants: the named settings of the world models that ``ablate`` sweeps and ``bench`` measures.

Each world-model plugin declares its variants (:class:`csdream_cli.registry.WorldModelPlugin`):
``csrssm`` has the paper's ``csdreamer``, ``no_mi`` and ``no_cd`` (Sec. 5.3, App. D.3), ``rssm``
has ``dreamer`` (DreamerV3), and a world model installed with pip brings its own (one named after
it if it declares none). Switching a config to a variant of another world model maps the size
settings through the plugins' ``size_keys`` (``s_deter`` <-> ``deter`` ...), so a sweep compares
models of the same size, and drops what the other model does not have (the c-branch, λ). Works on
the merged config dict, before validation.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

from .. import registry
from ..errors import ConfigError, unknown_name

if TYPE_CHECKING:
    from .loader import ResolvedConfig

#: The four models of paper Fig. 7 / Fig. 14, in the order the paper discusses them: what
#: ``csdream ablate`` runs unless ``--variants`` says otherwise.
PAPER_VARIANTS: tuple[str, ...] = ("csdreamer", "no_mi", "no_cd", "dreamer")
#: The world model of a config section without a ``name`` (the schema's default).
DEFAULT_WORLD_MODEL = "csrssm"


def find_variant(name: str) -> tuple[str, registry.Variant]:
    """``(world model, variant)`` of a variant name; an unknown one fails with a did-you-mean."""
    known = registry.world_model_variants()
    if name not in known:
        raise ConfigError(unknown_name("variant", name, known))
    return known[name]


def variant_names() -> list[str]:
    """Every installed variant, the paper's first."""
    known = registry.world_model_variants()
    return [v for v in PAPER_VARIANTS if v in known] + [v for v in known if v not in PAPER_VARIANTS]


def takes_lambda(name: str) -> bool:
    """Whether variant ``name`` has a regulariser weight that a sweep's ``--lambda`` sets."""
    return find_variant(name)[1].lambda_key is not None


def fixed_lambda(name: str) -> float | None:
    """The regulariser weight a variant without a λ axis fixes (0 for ``no_mi``/``no_cd``, which
    drop the MI term, App. D.3); ``None`` where its world model has no such weight (``dreamer``)."""
    model, variant = find_variant(name)
    keys = {v.lambda_key for v in registry.variants_of(registry.get("world_model", model)) if v.lambda_key}
    for key in sorted(keys):
        if key in variant.settings:
            return float(variant.settings[key])
    return None


def map_world_model(section: dict[str, Any], source: str, target: str) -> dict[str, Any]:
    """A world-model section of plugin ``source`` as plugin ``target``'s keys (``name`` dropped).

    Size keys go through the common names of both plugins' ``size_keys``; a key only ``source``
    knows is dropped, and a key neither knows is kept, so that validation still names a typo.
    """
    if source == target:
        return {k: v for k, v in section.items() if k != "name"}
    src, tgt = registry.get("world_model", source), registry.get("world_model", target)
    to_common = {own: common for common, own in registry.size_keys_of(src).items()}
    from_common = registry.size_keys_of(tgt)
    src_fields, tgt_fields = set(src.config.model_fields), set(tgt.config.model_fields)
    out: dict[str, Any] = {}
    for key, value in section.items():
        if key == "name":
            continue
        common = to_common.get(key, key)
        mapped = from_common.get(common, common)
        if mapped in tgt_fields or key not in src_fields:
            out[mapped] = value
    return out


def apply_variant(data: dict[str, Any], variant: str, lambda_mi: float | None = None) -> dict[str, Any]:
    """A copy of the config dict ``data`` set to ``variant`` (and its λ where it has one)."""
    model, declared = find_variant(variant)
    if lambda_mi is not None and declared.lambda_key is None:
        raise ConfigError(f"variant '{variant}' has no decoupling regulariser, so λ={lambda_mi} does not apply")
    if lambda_mi is not None and lambda_mi < 0:
        raise ConfigError(f"λ must be >= 0, got {lambda_mi}")
    out = copy.deepcopy(data)
    section = dict(out.get("world_model") or {})
    mapped = map_world_model(section, str(section.get("name", DEFAULT_WORLD_MODEL)), model)
    mapped.update(copy.deepcopy(dict(declared.settings)))
    if lambda_mi is not None and declared.lambda_key is not None:
        mapped[declared.lambda_key] = float(lambda_mi)
    out["world_model"] = {"name": model, **mapped}
    return out


def variant_label(name: str) -> str:
    """A variant's name in reports and legends (``"CsDreamer w/o MI"``); the name itself for a
    variant no installed world model declares (a report of a sweep copied from elsewhere)."""
    known = registry.world_model_variants().get(name)
    return known[1].display if known else name


def bench_config(preset: str, world_model: str | None, precision: str | None, overrides: list[str]) -> ResolvedConfig:
    """``csdream bench``'s config: the preset with ``overrides``, switched to ``world_model``'s default
    variant at the same sizes (where it names another model) and ``agent.precision`` set (where
    given), validated. Imports no torch, so ``bench`` reports a bad ``--set`` in one line before it
    imports torch."""
    from .loader import resolve_dict, validate

    data = resolve_dict(preset, overrides)
    current = (data.get("world_model") or {}).get("name", DEFAULT_WORLD_MODEL)
    if world_model is not None and world_model != current:
        data = apply_variant(data, registry.variants_of(registry.get("world_model", world_model))[0].name)
    if precision is not None:
        data.setdefault("agent", {})["precision"] = precision
    return validate(data, source=preset)
