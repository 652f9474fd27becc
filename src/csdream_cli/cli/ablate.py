"""``csdream ablate``: the ablations of paper Sec. 5.3 / App. E.5 as one command.

Expands variants x λ x seeds (λ only for ``csdreamer``), validates every run's config, writes them
and a ``sweep.yaml`` manifest, trains each run as its own ``csdream train`` process, ``--jobs`` at a
time, on this machine, a Ray cluster or Slurm (``--launcher``), and aggregates the runs into
``SWEEP_DIR/report/``. The sweep's state is its folder, not the launcher: re-running the same
command skips finished runs and resumes the others; ``--max-retries`` re-runs failed runs within
one invocation; ``--report SWEEP_DIR`` aggregates at any time.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import typer
from rich.live import Live

from .. import registry
from ..config.variants import find_variant
from ..errors import ConfigError, non_negative_number
from ..launchers import (
    JobState,
    JobStatus,
    Launcher,
    LauncherOptions,
    close_launcher,
    get_launcher,
    parse_resources,
    run_with_retries,
)
from ..locking import exclusive_lock
from ..rundir import check_inside, check_writable
from ..sweep import (
    CONFIGS,
    DEFAULT_TRAIN_COMMAND,
    MANIFEST,
    TRAIN_LOG,
    VARIANTS,
    LoadedConfig,
    SweepPlan,
    check_existing_runs,
    plan_sweep,
    run_state,
    validate_plan,
    write_sweep_files,
)
from .ablate_report import SWEEP_FOLDER, SweepProgress, grid_table, print_report
from .common import PRESET_HELP, console, handle_errors, set_option

#: The ``csdream train`` command prefix each run uses (tests point it at a stand-in).
TRAIN_COMMAND: tuple[str, ...] = DEFAULT_TRAIN_COMMAND
LOCK = ".sweep.lock"


# --------------------------------------------------------------------------- parsing the options


def _entries(text: str, option: str) -> list[str]:
    parts = [p.strip() for p in str(text).split(",")]
    for index, part in enumerate(parts, 1):
        if not part:
            raise ConfigError(f"{option} '{text}': entry {index} is empty (use a comma-separated list, e.g. 0.1,1,10)")
    return parts


def parse_variants(text: str) -> list[str]:
    """``"csdreamer,no_mi"`` -> ``["csdreamer", "no_mi"]``; an unknown name gets a did-you-mean."""
    names = _entries(text, "--variants")
    for name in names:
        find_variant(name)
    return list(dict.fromkeys(names))


def parse_lambdas(text: str) -> list[float]:
    """``"0.1,1,10"`` -> ``[0.1, 1.0, 10.0]``; each λ must be a finite number >= 0."""
    values = [non_negative_number(part, f"--lambda '{text}': '{part}' is not a number",
                                  f"--lambda '{text}': {part} is out of range: λ must be a finite number >= 0")
              for part in _entries(text, "--lambda")]
    return list(dict.fromkeys(values))


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2,3"`` -> ``[0, 1, 2, 3]``; seeds are non-negative integers."""
    values = []
    for part in _entries(text, "--seeds"):
        if not re.fullmatch(r"\d+", part):
            raise ConfigError(f"--seeds '{text}': '{part}' is not a non-negative integer")
        values.append(int(part))
    return list(dict.fromkeys(values))


def parse_pairs(values: Sequence[str], option: str) -> dict[str, str]:
    """``["account=abc", "qos=high"]`` -> ``{"account": "abc", "qos": "high"}``."""
    out: dict[str, str] = {}
    for text in values:
        key, sep, value = str(text).partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{option} '{text}' is not NAME=VALUE (e.g. {option} account=my_lab)")
        out[key.strip()] = value.strip()
    return out


# --------------------------------------------------------------------------- the command


def _log_tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(line.strip() for line in text[-lines:])


@handle_errors
def ablate(
    preset: str | None = typer.Option(None, "--preset", "-p", help=f"{PRESET_HELP} (not needed with --report)"),
    variants: str = typer.Option(",".join(VARIANTS), "--variants",
                                 help="comma-separated variants of the installed world models (csdream plugins list); "
                                      "the paper's: " + ", ".join(VARIANTS)),
    lambdas: str | None = typer.Option(
        None, "--lambda", "--lambdas",
        help="comma-separated λ values for csdreamer, e.g. 0.1,1,10 (default: the preset's λ)",
    ),
    seeds: str = typer.Option("0,1,2,3", "--seeds", help="comma-separated non-negative seeds (the paper: four)"),
    steps: int | None = typer.Option(
        None, "--steps", min=1, help="environment steps per run (default: the preset's train.steps)"
    ),
    jobs: int | None = typer.Option(
        None, "--jobs", "-j", min=1,
        help="runs trained at the same time (default: 1 on this machine; on ray/slurm every run, as resources allow)",
    ),
    out: Path | None = typer.Option(None, "--out", "-o", help="sweep folder (default: runs/ablate-<preset>)"),
    overrides: list[str] = set_option(),
    launcher: str = typer.Option("local", "--launcher",
                                 help="where runs are trained: " + " | ".join(registry.names("launcher"))),
    max_retries: int = typer.Option(
        0, "--max-retries", min=0, help="re-run a failed run up to N more times (it resumes from its checkpoint)"
    ),
    address: str | None = typer.Option(
        None, "--address", help="ray: the cluster to use (ray://head:10001, head:6379 or auto; default: a local Ray)"
    ),
    resources: str | None = typer.Option(
        None, "--resources", metavar="NAME=N,...",
        help="ray/slurm: per run, e.g. num_cpus=4,num_gpus=1,memory_gb=16 (ray: also custom resources)",
    ),
    slurm_partition: str | None = typer.Option(None, "--slurm-partition", help="slurm: the partition to submit to"),
    slurm_time: int | None = typer.Option(
        None, "--slurm-time", min=1, metavar="MINUTES",
        help="slurm: time limit per run (default 1440); a run that reaches it checkpoints and is requeued",
    ),
    slurm_option: list[str] = typer.Option(
        [], "--slurm-option", metavar="NAME=VALUE", help="slurm: another sbatch option, e.g. account=lab (repeatable)"
    ),
    slurm_setup: list[str] = typer.Option(
        [], "--slurm-setup", metavar="COMMAND", help="slurm: a shell line run before each run, e.g. 'module load cuda'"
    ),
    slurm_cluster: str | None = typer.Option(
        None, "--slurm-cluster", help="slurm: 'slurm' (sbatch, the default) or 'local' (submitit's local executor)"
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="print the grid and the commands; write and launch nothing"),
    report_dir: Path | None = typer.Option(
        None, "--report", metavar="SWEEP_DIR", help="only aggregate SWEEP_DIR into SWEEP_DIR/report (even mid-sweep)"
    ),
) -> None:
    """Train CsDreamer, w/o MI, w/o CD and Dreamer over seeds and a λ sweep, then report (paper Sec. 5.3)."""
    if report_dir is not None:
        print_report(report_dir)
        return
    if preset is None:
        raise ConfigError("--preset is required (or --report SWEEP_DIR to aggregate an existing sweep)")
    sweep_dir = out if out is not None else Path("runs") / f"ablate-{Path(preset).stem}"
    plan = plan_sweep(
        preset, sweep_dir, variants=parse_variants(variants),
        lambdas=None if lambdas is None else parse_lambdas(lambdas), seeds=parse_seeds(seeds), steps=steps,
        overrides=list(overrides), train_command=TRAIN_COMMAND,
    )
    options = launcher_options(address, resources, slurm_partition, slurm_time, slurm_option, slurm_setup,
                               slurm_cluster, state_dir=plan.sweep_dir.absolute())
    configs = validate_plan(plan)
    if dry_run:
        check_existing_runs(plan, configs)
        console.print(grid_table(plan, {run.name: run_state(run.dir, plan.steps) for run in plan.runs}))
        console.print("dry run: nothing was written or launched", highlight=False)
        return
    check_sweep_folder(plan)
    on_this_machine = launcher == "local" or (launcher == "slurm" and slurm_cluster == "local")
    parallel = jobs if jobs is not None else (1 if on_this_machine else len(plan.runs))
    train_sweep(plan, configs, launcher, parallel, max_retries, options)


def launcher_options(address: str | None, resources: str | None, slurm_partition: str | None,
                     slurm_time: int | None, slurm_option: Sequence[str], slurm_setup: Sequence[str],
                     slurm_cluster: str | None, *, state_dir: Path) -> LauncherOptions:
    """The launcher options of the command line, parsed; an empty ``--resources`` or ``--address``
    is refused (one line), as is a ``--resources`` or ``--slurm-option`` that does not parse."""
    for option, value in (("--resources", resources), ("--address", address)):
        if value is not None and not value.strip():
            raise ConfigError(f"{option} '{value}' is empty: give a value or leave the option out")
    return LauncherOptions(
        address=address, resources=parse_resources(resources), slurm_partition=slurm_partition,
        slurm_time_min=slurm_time, slurm_options=parse_pairs(slurm_option, "--slurm-option"),
        slurm_setup=tuple(slurm_setup), slurm_cluster=slurm_cluster, state_dir=state_dir,
    )


def train_sweep(plan: SweepPlan, configs: dict[str, LoadedConfig], launcher: str, parallel: int, max_retries: int,
                options: LauncherOptions) -> None:
    """Train the sweep with the launcher named ``launcher`` while holding the sweep folder's lock
    (after checking the runs already there and writing the configs and ``sweep.yaml``), then
    report; each failed run is one line with its log's last lines, and the exit code 1."""
    pool = get_launcher(launcher, parallel, options)
    try:
        with exclusive_lock(plan.sweep_dir / LOCK, f"the sweep in {plan.sweep_dir}"):
            check_existing_runs(plan, configs)
            write_sweep_files(plan, configs, launch_record(launcher, parallel, max_retries, options))
            failures = launch_sweep(plan, pool, parallel, max_retries)
    finally:
        close_launcher(pool)
    print_report(plan.sweep_dir)
    for name, why, log in failures:
        console.print(f"[red]failed[/] {name} ({why}); log: {log}  {_log_tail(log)}", highlight=False, soft_wrap=True)
    if failures:
        raise typer.Exit(1)


def check_sweep_folder(plan: SweepPlan) -> None:
    """Refuse, before anything is written, a sweep folder that cannot be written (a file in its
    place, a read-only place) or whose files and folders lead outside it (a symlinked ``configs/``,
    run folder or ``train.log``)."""
    from ..analysis.aggregate import REPORT  # (numpy, statistics: imported when a sweep runs)

    check_writable(plan.sweep_dir)
    names = [CONFIGS, MANIFEST, LOCK, REPORT, ".submitit", ".ray"]
    for run in plan.runs:
        names += [f"{CONFIGS}/{run.name}.yaml", run.name, f"{run.name}/{TRAIN_LOG}"]
    check_inside(plan.sweep_dir, names, SWEEP_FOLDER)


def launch_record(launcher: str, jobs: int, max_retries: int, options: LauncherOptions) -> dict[str, Any]:
    """How this invocation launches the runs, for ``sweep.yaml`` (options left unset are omitted)."""
    record: dict[str, Any] = {"launcher": launcher, "jobs": jobs, "max_retries": max_retries}
    for name in ("address", "resources", "slurm_partition", "slurm_time_min", "slurm_options", "slurm_setup",
                 "slurm_cluster"):
        value = getattr(options, name)
        if value:
            record[name] = list(value) if isinstance(value, tuple) else value
    return record


def finished_check(plan: SweepPlan) -> Callable[[JobStatus], str | None]:
    """A job that exited 0 is a success only if its run reached the sweep's steps (else: why not)."""
    runs = {run.name: run for run in plan.runs}

    def check(status: JobStatus) -> str | None:
        run = runs[status.job.name]
        state = run_state(run.dir, run.steps)
        if state.status == "finished":
            return None
        return f"exited 0 but did not finish: status {state.recorded_status!r} at step {state.last_step}"

    return check


def launch_sweep(plan: SweepPlan, pool: Launcher, jobs: int, max_retries: int = 0) -> list[tuple[str, str, Path]]:
    """Launch every run that is not finished, with a live table, retrying failed runs up to
    ``max_retries`` times; returns (run, why, log) of each run that failed or ended without
    finishing. Ctrl-C stops the runs (resumable) and re-raises."""
    states = {run.name: run_state(run.dir, plan.steps) for run in plan.runs}
    pending = [run for run in plan.runs if states[run.name].status != "finished"]
    retries = f", up to {max_retries} {'retry' if max_retries == 1 else 'retries'} each" if max_retries else ""
    console.print(
        f"sweep [bold]{plan.sweep_dir}[/]: {len(plan.runs)} runs, {len(plan.runs) - len(pending)} finished, "
        f"{sum(states[r.name].status == 'unfinished' for r in pending)} to resume, "
        f"{sum(states[r.name].status == 'new' for r in pending)} new; {jobs} at a time ({pool.name}{retries}); "
        f"manifest {plan.manifest_path}", highlight=False, soft_wrap=True,
    )
    if not pending:
        return []
    progress = SweepProgress(plan, states, attempts=max_retries + 1)

    def on_retry(failed: Sequence[JobStatus], attempt: int) -> None:
        for status in failed:
            console.print(f"[yellow]retrying[/] {status.job.name} (try {attempt}/{max_retries + 1}) after: "
                          f"{status.reason}; log: {status.job.log_path}", highlight=False, soft_wrap=True)

    try:
        try:
            with Live(get_renderable=progress.render, console=console, refresh_per_second=1, transient=False):
                statuses = run_with_retries(pool, [run.job() for run in pending], max_retries=max_retries,
                                            on_update=progress.update, check=finished_check(plan), on_retry=on_retry)
        finally:
            if not console.is_terminal:
                console.print()  # off a terminal, the live table's one render ends without a newline
    except KeyboardInterrupt:
        console.print("sweep stopped; re-run the same command to resume it", highlight=False)
        raise
    by_name = {run.name: run for run in pending}
    return [(status.job.name, status.reason, by_name[status.job.name].log_path)
            for status in statuses if status.state is not JobState.DONE]
