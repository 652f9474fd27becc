"""The ablation sweep of paper Sec. 5.3 / App. E.5: per-run overrides, the plan, manifest, run state.

The grid (variants × λ × seeds) is :mod:`csdream_cli.sweep_grid`'s. :func:`plan_sweep` turns it
into :class:`RunSpec` s (run folder, ``--set`` overrides, the exact ``csdream train`` command),
:func:`validate_plan` resolves every run's config before anything is launched, and
:func:`write_sweep_files` writes ``configs/<run>.yaml`` and the ``sweep.yaml`` manifest.
:func:`run_state` says whether a run folder is new, unfinished (resume it) or finished.
"""

from __future__ import annotations

import math
import shlex
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import yaml

from . import registry
from .config import load_config, resolve_dict
from .config.base import PluginConfig
from .config.loader import read_yaml, validate
from .config.resume import describe_refusal, resume_changes
from .config.schema import TrainConfig
from .config.variants import (
    DEFAULT_WORLD_MODEL,
    PAPER_VARIANTS,
    apply_variant,
    find_variant,
    takes_lambda,
    variant_names,
)
from .errors import ConfigError, CsdreamError, RunDirError
from .launchers import Job
from .rundir import RunDir
from .safe_io import atomic_write_text
from .sweep_grid import GridPoint, check_overrides, expand_grid
from .training.logger import read_metrics

#: The four models of paper Fig. 7 / Fig. 14 (the default of ``--variants``); any variant a
#: world-model plugin declares can join a sweep (:mod:`csdream_cli.config.variants`).
VARIANTS: tuple[str, ...] = PAPER_VARIANTS
MANIFEST = "sweep.yaml"
CONFIGS = "configs"
TRAIN_LOG = "train.log"
DEFAULT_TRAIN_COMMAND: tuple[str, ...] = (sys.executable, "-m", "csdream_cli", "train")


class LoadedConfig(Protocol):
    """What :func:`validate_plan` needs of a loaded config (``csdream_cli.config.ResolvedConfig``)."""

    @property
    def raw(self) -> dict[str, Any]: ...

    def to_yaml(self) -> str: ...


ConfigLoader = Callable[[str, list[str]], LoadedConfig]


def _unique(values: Sequence[Any]) -> list[Any]:
    return list(dict.fromkeys(values))


# --------------------------------------------------------------------------- overrides


def world_model_schema(name: str) -> type[PluginConfig]:
    """The config schema of world-model plugin ``name`` (imports the plugin)."""
    return registry.get("world_model", name).config


def yaml_value(value: Any) -> str:
    """A value as ``--set`` parses it back (YAML flow style): 1e-05 -> ``1.0e-05``."""
    text = yaml.safe_dump(value, default_flow_style=True, sort_keys=False, width=1 << 30).strip()
    return text[: -len("...")].strip() if text.endswith("...") else text


def variant_overrides(variant: str, lambda_mi: float | None, base_world_model: dict[str, Any]) -> list[str]:
    """The ``--set`` overrides that turn the preset's (``--set``-merged) world model into ``variant``.

    The section is mapped by :func:`csdream_cli.config.variants.apply_variant`, so the ``dreamer``
    baseline gets the task-relevant branch's sizes (``s_deter`` -> ``deter``...) and a sweep compares
    models of the same size; ``no_mi``/``no_cd`` get λ = 0 (Appendix D.3 drops the MI term for
    both). A key that only the other world model knows (``stoch`` given with ``--set``) reaches only
    the runs of that model; keys neither plugin knows are kept, so a typo still fails validation.
    When only the name, variant and λ change, the overrides are the readable dotted keys
    (``world_model.variant=no_mi``); otherwise the whole section is replaced.
    """
    target, declared = find_variant(variant)
    section = apply_variant({"world_model": dict(base_world_model)}, variant,
                            lambda_mi if declared.lambda_key else None)["world_model"]
    target_fields = set(world_model_schema(target).model_fields)
    other_fields: set[str] = set()
    for other in sorted(set(registry.names("world_model")) - {target}):
        try:
            other_fields |= set(world_model_schema(other).model_fields)
        except CsdreamError:  # a broken plugin: `csdream plugins list` shows why
            continue
    section = {k: v for k, v in section.items() if k == "name" or k in target_fields or k not in other_fields}
    named = ("name", *declared.settings, *([declared.lambda_key] if declared.lambda_key else []))
    named = tuple(dict.fromkeys(named))
    changed = [k for k in named if k in section and base_world_model.get(k) != section[k]]
    untouched = all(section.get(k) == v for k, v in base_world_model.items() if k not in changed)
    same_model = base_world_model.get("name", DEFAULT_WORLD_MODEL) == target
    if same_model and untouched and set(section) <= set(base_world_model) | set(changed):
        return [f"world_model.{k}={yaml_value(section[k])}" for k in named if k in section]
    return [f"world_model={yaml_value(section)}"]


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: where it lives and exactly how it is trained."""

    point: GridPoint
    sweep_dir: Path
    preset: str
    train_overrides: tuple[str, ...]  # the ``--set`` values of the train command
    steps: int
    train_command: tuple[str, ...]

    @property
    def name(self) -> str:
        return self.point.name

    @property
    def dir(self) -> Path:
        return self.sweep_dir / self.name

    @property
    def config_path(self) -> Path:
        return self.sweep_dir / CONFIGS / f"{self.name}.yaml"

    @property
    def log_path(self) -> Path:
        return self.dir / TRAIN_LOG

    @property
    def config_overrides(self) -> list[str]:
        """The overrides ``csdream train`` applies, in its order: ``--set`` values, seed, steps."""
        return [*self.train_overrides, f"seed={self.point.seed}", f"train.steps={self.steps}"]

    @property
    def command(self) -> list[str]:
        """The exact ``csdream train`` command; running it again resumes the run."""
        sets = [arg for o in self.train_overrides for arg in ("--set", o)]
        return [*self.train_command, "--preset", self.preset, *sets, "--steps", str(self.steps),
                "--seed", str(self.point.seed), "--run-dir", str(self.dir.absolute()), "--no-progress"]

    def job(self) -> Job:
        return Job(name=self.name, command=self.command, log_path=self.log_path)


@dataclass(frozen=True)
class SweepPlan:
    """A whole sweep: its options and one :class:`RunSpec` per grid point."""

    sweep_dir: Path
    preset: str
    variants: tuple[str, ...]
    lambdas: tuple[float, ...]
    lambda_source: str  # "--lambda" or "preset"
    seeds: tuple[int, ...]
    steps: int
    overrides: tuple[str, ...]
    runs: tuple[RunSpec, ...]

    @property
    def manifest_path(self) -> Path:
        return self.sweep_dir / MANIFEST


def _preset_argument(preset: str) -> str:
    looks_like_path = preset.endswith((".yaml", ".yml")) or "/" in preset or "\\" in preset
    return str(Path(preset).expanduser().absolute()) if looks_like_path else preset


def _preset_lambda(preset: str, world_model: dict[str, Any], variant: str) -> float:
    """The λ a sweep without ``--lambda`` uses for ``variant``: the preset's, else its world model's
    default. The preset's value counts where its world model is the variant's, or where the
    variant's model has the same key (``cstssm`` extends ``csrssm``'s config): what ``csdream train
    --set world_model.name=<model>`` keeps of the preset."""
    model, declared = find_variant(variant)
    key = str(declared.lambda_key)
    field = world_model_schema(model).model_fields.get(key)
    same_model = world_model.get("name", DEFAULT_WORLD_MODEL) == model
    value = world_model.get(key) if same_model or field is not None else None
    if value is None:
        value = None if field is None else field.default
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ConfigError(f"preset '{preset}' has no usable world_model.{key} ({value!r}); give λ with --lambda")
    return float(value)


def plan_sweep(
    preset: str,
    sweep_dir: Path,
    *,
    variants: Sequence[str] = VARIANTS,
    lambdas: Sequence[float] | None = None,
    seeds: Sequence[int] = (0, 1, 2, 3),
    steps: int | None = None,
    overrides: Sequence[str] = (),
    train_command: Sequence[str] = DEFAULT_TRAIN_COMMAND,
) -> SweepPlan:
    """Expand the grid into runs. ``lambdas=None`` uses the preset's λ, ``steps=None`` its
    ``train.steps``. Reads the preset and the world-model plugins' variants; bad names, overrides
    or values raise a one-line :class:`ConfigError`."""
    variants = _unique(list(variants))
    if not variants or not seeds:
        raise ConfigError("a sweep needs at least one variant and one seed")
    for variant in variants:
        find_variant(variant)  # unknown names first, with a did-you-mean
    swept = [v for v in variants if takes_lambda(v)]
    lambda_keys = sorted({str(find_variant(v)[1].lambda_key) for v in swept})
    check_overrides(overrides, lambda_keys if lambdas is not None else ())
    if lambdas is not None and not swept:
        with_lambda = ", ".join(v for v in variant_names() if takes_lambda(v))
        raise ConfigError(f"--lambda applies only to the variants with a regulariser ({with_lambda}), "
                          "which --variants does not include")
    base = resolve_dict(preset, list(overrides))
    world_model = base.get("world_model") or {}
    if not isinstance(world_model, dict):
        raise ConfigError(f"preset '{preset}': world_model must be a mapping, got {world_model!r}")
    source = "--lambda"
    if lambdas is None:
        lambdas, source = ([_preset_lambda(preset, world_model, swept[0])] if swept else []), "preset"
    if not lambdas and swept:
        raise ConfigError("--lambda needs at least one value")
    if steps is None:
        train = base.get("train") or {}
        steps = train.get("steps", TrainConfig.model_fields["steps"].default) if isinstance(train, dict) else None
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ConfigError(f"steps must be a positive integer, got {steps!r}")
    preset_arg = _preset_argument(preset)
    sweep_dir = Path(sweep_dir)
    runs = tuple(
        RunSpec(
            point=point,
            sweep_dir=sweep_dir,
            preset=preset_arg,
            train_overrides=(*overrides, *variant_overrides(point.variant, point.lambda_mi, world_model)),
            steps=int(steps),
            train_command=tuple(train_command),
        )
        for point in expand_grid(variants, list(lambdas), list(seeds))
    )
    return SweepPlan(sweep_dir, preset_arg, tuple(variants), tuple(float(x) for x in lambdas), source,
                     tuple(int(s) for s in seeds), int(steps), tuple(overrides), runs)


def validate_plan(plan: SweepPlan, loader: ConfigLoader | None = None) -> dict[str, LoadedConfig]:
    """Resolve and validate every run's config (``load_config`` by default); the first bad one
    raises a :class:`ConfigError` naming the run, before anything is written or launched."""
    load: ConfigLoader = loader or load_config
    configs: dict[str, LoadedConfig] = {}
    for run in plan.runs:
        try:
            configs[run.name] = load(plan.preset, run.config_overrides)
        except CsdreamError as exc:
            raise ConfigError(f"run {run.name}: {exc}") from None
    return configs


def check_existing_runs(plan: SweepPlan, configs: dict[str, LoadedConfig]) -> None:
    """Refuse to resume a run folder trained with other settings (only ``train.*``/``device`` may
    change on resume, as ``csdream train`` enforces): fail before launching, not in a log."""
    for run in plan.runs:
        if not RunDir.is_run(run.dir):
            continue
        saved = validate(RunDir(run.dir).config_dict(), source=str(run.dir))
        wanted = validate(configs[run.name].raw, source=f"run {run.name}")  # both with the schema's defaults
        _, refused = resume_changes(saved, wanted)
        if refused:
            raise RunDirError(
                describe_refusal(str(run.dir), refused, "this sweep") + "; use a new --out (or the sweep's original options)"
            )


# --------------------------------------------------------------------------- manifest


def manifest_dict(plan: SweepPlan, launch: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``sweep.yaml`` content: the sweep's options, how this invocation launches the runs
    (``launch``: launcher, parallelism, retries, resources; informative only, since a sweep may be
    resumed elsewhere) and every run's folder, overrides and command."""
    return {
        "format": 1,
        "written": datetime.now(UTC).isoformat(timespec="seconds"),
        **({"launch": launch} if launch else {}),
        "preset": plan.preset,
        "variants": list(plan.variants),
        "lambdas": list(plan.lambdas),
        "lambdas_from": plan.lambda_source,
        "seeds": list(plan.seeds),
        "steps": plan.steps,
        "overrides": list(plan.overrides),
        "runs": [
            {
                "name": run.name,
                "variant": run.point.variant,
                "lambda_mi": run.point.lambda_mi,
                "seed": run.point.seed,
                "dir": run.name,
                "config": f"{CONFIGS}/{run.name}.yaml",
                "log": f"{run.name}/{TRAIN_LOG}",
                "overrides": run.config_overrides,
                "command": run.command,
                "command_line": shlex.join(run.command),
            }
            for run in plan.runs
        ],
    }


def write_sweep_files(plan: SweepPlan, configs: dict[str, LoadedConfig],
                      launch: dict[str, Any] | None = None) -> None:
    """Write ``configs/<run>.yaml`` (each run's resolved config) and then ``sweep.yaml``, atomically."""
    for run in plan.runs:
        atomic_write_text(run.config_path, configs[run.name].to_yaml())
    text = yaml.safe_dump(manifest_dict(plan, launch), sort_keys=False, width=1 << 30)
    atomic_write_text(plan.manifest_path, text)


def read_manifest(sweep_dir: Path) -> dict[str, Any] | None:
    """The ``sweep.yaml`` of a sweep folder, or ``None`` if it has none."""
    path = Path(sweep_dir) / MANIFEST
    if not path.is_file():
        return None
    data = read_yaml(path)  # (not UTF-8, not valid YAML: one line naming the file)
    if not isinstance(data.get("runs"), list):
        raise ConfigError(f"{path} is not a csdream sweep manifest (no 'runs' list)")
    return data


# --------------------------------------------------------------------------- run state


@dataclass(frozen=True)
class RunState:
    """Where one run folder stands.

    ``status`` is ``new`` (no run yet), ``finished`` (``run.json`` says finished and its final
    step reached the sweep's steps: skipped) or ``unfinished`` (stopped, crashed, or asked to train
    longer: the same train command resumes it). ``last_step`` is -1 before anything was logged.
    """

    status: str
    recorded_status: str | None
    last_step: int
    last_return: float | None


def _last_number(rows: list[dict[str, Any]], key: str) -> float | None:
    for row in reversed(rows):
        value = row.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
    return None


def run_state(run_dir: Path, steps: int) -> RunState:
    """Read ``run.json`` and ``metrics.jsonl`` of ``run_dir`` (absent files mean a new run)."""
    run_dir = Path(run_dir)
    rows = read_metrics(run_dir / "metrics.jsonl")
    logged = max((int(r["step"]) for r in rows if isinstance(r.get("step"), int)), default=-1)
    last_return = _last_number(rows, "eval/return_mean")
    if last_return is None:
        last_return = _last_number(rows, "episode/return")
    if not RunDir.is_run(run_dir):
        return RunState("new", None, logged, last_return)
    info = RunDir(run_dir).info()
    recorded = info.get("status") if isinstance(info.get("status"), str) else None
    env_steps = info.get("env_steps")
    last_step = max(logged, env_steps if isinstance(env_steps, int) else -1)
    status = "finished" if recorded == "finished" and last_step >= steps else "unfinished"
    return RunState(status, recorded, last_step, last_return)
