"""Turn a pydantic ``ValidationError`` into one line a user can act on.

Examples::

    unknown config key 'world_model.lamda_mi' (did you mean 'lambda_mi'?)
    train.steps: -5 is out of range: must be >= 1
    world_model.lambda_mi: expected a number (float), got 'abc' (str)
    simulator.render_quality: 'fats' is not one of 'faithful', 'fast' (did you mean 'fast'?)
"""

from __future__ import annotations

import typing
from typing import Any

from pydantic import BaseModel, ValidationError

from ..errors import did_you_mean

_TYPE_WORDS = {
    "int_type": "an integer (int)",
    "int_from_float": "an integer (int)",
    "int_parsing": "an integer (int)",
    "float_type": "a number (float)",
    "float_parsing": "a number (float)",
    "bool_type": "true or false (bool)",
    "bool_parsing": "true or false (bool)",
    "string_type": "a string (str)",
    "list_type": "a list",
    "dict_type": "a mapping",
    "model_type": "a mapping",
    "model_attributes_type": "a mapping",
}

_BOUNDS = {
    "greater_than": ">",
    "greater_than_equal": ">=",
    "less_than": "<",
    "less_than_equal": "<=",
}


def _submodel(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The (nested) model class that owns the field at ``loc[-1]``."""
    for part in loc[:-1]:
        if model is None or not isinstance(part, str) or part not in model.model_fields:
            return None
        ann = model.model_fields[part].annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return model


def _literal_choices(model: type[BaseModel] | None, field: Any) -> list[str]:
    if model is None or field not in model.model_fields:
        return []
    ann = model.model_fields[field].annotation
    for arg in (ann, *typing.get_args(ann)):
        if typing.get_origin(arg) is typing.Literal:
            return [str(a) for a in typing.get_args(arg)]
    return []


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def format_validation_error(exc: ValidationError, model: type[BaseModel] | None, prefix: str = "",
                            typed: bool = False) -> str:
    """One line for the first error of ``exc`` raised while validating ``model`` at ``prefix``.

    ``typed``: the value is shown as it was typed on the command line (``--k 0``), not as a YAML
    value (``'0'``); the CLI's option errors use it."""
    show = (lambda v: str(v) if isinstance(v, str) else _show(v)) if typed else _show
    sep = " " if typed else ": "  # "--k 0 is out of range", "train.k: 0 is out of range"
    err = exc.errors()[0]
    loc = tuple(err.get("loc", ()))
    key = ".".join([prefix, *map(str, loc)] if prefix else map(str, loc)) or prefix or "config"
    kind = err.get("type", "")
    value = err.get("input")
    owner = _submodel(model, loc)
    field = loc[-1] if loc else None
    if kind == "extra_forbidden":
        known = sorted(owner.model_fields) if owner else []
        hint = did_you_mean(str(field), known)
        valid = f"; valid keys here: {', '.join(known)}" if known and not hint else ""
        return f"unknown config key '{key}'{hint}{valid}"
    if kind == "missing":
        return f"{key} is required"
    if kind == "literal_error":
        choices = _literal_choices(owner, field)
        listed = ", ".join(f"'{c}'" for c in choices) or err.get("ctx", {}).get("expected", "")
        return f"{key}{sep}{show(value)} is not one of {listed}{did_you_mean(str(value), choices)}"
    if kind in _BOUNDS:
        bound = next(iter(err.get("ctx", {}).values()), "?")
        return f"{key}{sep}{show(value)} is out of range: must be {_BOUNDS[kind]} {bound}"
    if kind in _TYPE_WORDS:
        got = f"'{value}'" if typed else f"{show(value)} ({type(value).__name__})"
        return f"{key}: expected {_TYPE_WORDS[kind]}, got {got}"
    message = err.get("msg", "invalid value")
    message = message.removeprefix("Value error, ")
    return f"{key}: {message} (got {show(value)})"
