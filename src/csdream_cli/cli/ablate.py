"""``csdream ablate``: the ablations of paper Sec. 5.3 / App. E.5 as one command.

Expands variants x λ x seeds (λ only for ``csdreamer``), validates every run's config, writes them
and a ``sweep.yaml`` manifest, trains each run as its own ``csdream train`` process, ``--jobs`` at a
time, on this machine, a Ray cluster or Slurm (``--launcher``), and aggregates the runs into
``SWEEP_DIR/report/``. The sweep's state is its folder, not the launcher: re-running the same
command skips finished runs and resumes the others; ``--max-retries`` re-runs failed runs within
one invocation; ``--report SWEEP_DIR`` aggregates at any time.
"""

from __future__ import annotations

import math
import re
import shlex
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import typer
from rich import box
from rich.live import Live
from rich.markup import escape
from rich.table import Table

from ..analysis import aggregate
from ..config.variants import find_variant
from ..errors import ConfigError, non_negative_number
from ..launchers import (
    JobState,
    JobStatus,
    Launcher,
    LauncherOptions,
    close_launcher,
    exclusive_lock,
    get_launcher,
    launcher_names,
    parse_resources,
    run_with_retries,
)
from ..rundir import check_inside, check_writable, inside
from ..sweep import (
    CONFIGS,
    DEFAULT_TRAIN_COMMAND,
    MANIFEST,
    TRAIN_LOG,
    VARIANTS,
    RunSpec,
    RunState,
    SweepPlan,
    check_existing_runs,
    plan_sweep,
    run_state,
    validate_plan,
    write_sweep_files,
)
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


# --------------------------------------------------------------------------- tables


def _lam(value: float | None) -> str:
    return "-" if value is None else format(value, "g")


def _state_text(state: RunState) -> str:
    if state.status == "finished":
        return "[green]finished (skip)[/]"
    if state.status == "unfinished":
        return f"resume @ {max(state.last_step, 0)}"
    return "new"


def shown_command(run: RunSpec) -> str:
    """The run's command as a user would type it: ``csdream train ...`` and a run folder relative
    to the current one where possible (the manifest keeps the exact command)."""
    args = list(run.command)
    if tuple(args[: len(DEFAULT_TRAIN_COMMAND)]) == DEFAULT_TRAIN_COMMAND:
        args = ["csdream", "train", *args[len(DEFAULT_TRAIN_COMMAND):]]
    if "--run-dir" in args:
        at = args.index("--run-dir") + 1
        try:
            args[at] = str(Path(args[at]).relative_to(Path.cwd()))
        except ValueError:
            pass
    return shlex.join(args)


def grid_table(plan: SweepPlan, states: dict[str, RunState]) -> Table:
    """The dry-run table: one row per run with its state and exact command."""
    table = Table(title=f"{len(plan.runs)} runs in {plan.sweep_dir}")
    for column in ("run", "variant", "λ", "seed", "state"):
        table.add_column(column, no_wrap=True)
    table.add_column("command", overflow="fold")
    for run in plan.runs:
        table.add_row(run.name, run.point.variant, _lam(run.point.lambda_mi), str(run.point.seed),
                      _state_text(states[run.name]), shown_command(run))
    return table


class SweepProgress:
    """The live table of a running sweep: state, last step and last return of every run."""

    STYLES = {"queued": "dim", "running": "cyan", "done": "green", "skipped": "green", "failed": "red",
              "stopped": "yellow"}

    def __init__(self, plan: SweepPlan, states: dict[str, RunState], read_every_s: float = 2.0,
                 attempts: int = 1) -> None:
        self.plan = plan
        self.attempts = attempts
        self.states = dict(states)
        self.statuses: dict[str, JobStatus] = {}
        self.read_every_s = read_every_s
        self._read_at: dict[str, float] = {}
        self._final: set[str] = set()

    def update(self, statuses: Sequence[JobStatus]) -> None:
        self.statuses = {s.job.name: s for s in statuses}

    def _state(self, run: RunSpec) -> str:
        status = self.statuses.get(run.name)
        if status is None:
            return "skipped" if self.states[run.name].status == "finished" else "queued"
        return status.state.value

    def _label(self, run: RunSpec, state: str) -> str:
        status = self.statuses.get(run.name)
        text = f"[{self.STYLES[state]}]{state}[/]"
        if status is not None and status.attempt > 1:
            text += f" (try {status.attempt}/{self.attempts})"
        if status is not None and status.node and state == "running":
            text += f" on {status.node}"
        return text

    def _refresh(self, run: RunSpec, state: str) -> RunState:
        """Re-read a running run every ``read_every_s``, and an ended one once more (per try)."""
        now = time.monotonic()
        status = self.statuses.get(run.name)
        final_key = f"{run.name}#{status.attempt if status else 0}"
        if state == "running":
            if now - self._read_at.get(run.name, -math.inf) >= self.read_every_s:
                self.states[run.name] = run_state(run.dir, run.steps)
                self._read_at[run.name] = now
        elif state != "queued" and final_key not in self._final:
            self.states[run.name] = run_state(run.dir, run.steps)
            self._final.add(final_key)
        return self.states[run.name]

    def render(self) -> Table:
        counts: dict[str, int] = {}
        table = Table(show_edge=False, pad_edge=False)
        for column in ("run", "state", "step", "return"):
            table.add_column(column, no_wrap=True, justify="right" if column in ("step", "return") else "left")
        for run in self.plan.runs:
            state = self._state(run)
            counts[state] = counts.get(state, 0) + 1
            info = self._refresh(run, state)
            step = f"{max(info.last_step, 0)}/{run.steps}"
            ret = "" if info.last_return is None else f"{info.last_return:.1f}"
            table.add_row(run.name, self._label(run, state), step, ret)
        table.title = ", ".join(f"{n} {s}" for s, n in counts.items())
        return table


def summary_table(summary: dict[str, Any]) -> Table:
    """Final mean return ± std and 95% CI per (variant, λ) across seeds, and the MI upper bound."""
    table = Table(title=f"final return across seeds ({summary['sweep_dir']})", box=box.SIMPLE_HEAD)
    for column in ("model", "seeds", "return mean ± std", "95% CI", "MI bound"):
        table.add_column(column, justify="left" if column == "model" else "right", no_wrap=True)

    def spread(mean: float | None, std: float | None, spec: str, std_spec: str) -> str:
        if mean is None:
            return "-"
        return format(mean, spec) + ("" if std is None else f" ± {std:{std_spec}}")

    unfinished = 0
    for g in summary["groups"]:
        ci = "-" if g["return_ci_low"] is None else f"[{g['return_ci_low']:.1f}, {g['return_ci_high']:.1f}]"
        table.add_row(g["label"], f"{g['return_n']}/{g['runs']}", spread(g["return_mean"], g["return_std"], ".1f", ".1f"),
                      ci, spread(g["mi_upper_bound_mean"], g["mi_upper_bound_std"], ".3g", ".2g"))
        unfinished += g["runs"] - g["finished"]
    policies = sorted({p for g in summary["groups"] for p in (g.get("eval_policy") or "").split()})
    notes = [f"evaluation actions: {' and '.join(policies)}"] if policies else []
    if unfinished:
        notes.append(f"{unfinished} run(s) not finished yet: their latest values are included")
    table.caption = "; ".join(notes) or None
    return table


def _interval(row: dict[str, Any], spec: str) -> str:
    if row["point"] is None:
        return "-"
    if row["ci_low"] is None or row["ci_high"] is None:
        return f"{row['point']:{spec}} (no CI: 1 run)"
    return f"{row['point']:{spec}} [{row['ci_low']:{spec}}, {row['ci_high']:{spec}}]"


def aggregates_table(summary: dict[str, Any]) -> Table | None:
    """IQM and mean of the final return per group with 95% stratified-bootstrap CIs (rliable)."""
    rows = summary.get("aggregates")
    if not rows:
        return None
    table = Table(title="final return, rliable: IQM and mean [95% stratified-bootstrap CI]", box=box.SIMPLE_HEAD)
    for column in ("model", "runs", "IQM [CI]", "mean [CI]"):
        table.add_column(column, justify="left" if column == "model" else "right", no_wrap=True)
    by_group: dict[str, dict[str, dict[str, Any]]] = {}
    for row in rows:
        by_group.setdefault(row["label"], {})[row["metric"]] = row
    for label, metrics in by_group.items():
        iqm, mean = metrics["iqm"], metrics["mean"]
        table.add_row(label, str(iqm["runs"]), _interval(iqm, ".1f"), _interval(mean, ".1f"))
    return table


def improvement_table(summary: dict[str, Any]) -> Table | None:
    """P(CsDreamer > X) of each CsDreamer group over each other group, with its bootstrap CI."""
    rows = summary.get("probability_of_improvement")
    if not rows:
        return None
    table = Table(title="probability of improvement P(X > Y) [95% CI]", box=box.SIMPLE_HEAD)
    for column in ("X", "Y", "P(X > Y) [CI]"):
        table.add_column(column, justify="right" if column.startswith("P") else "left", no_wrap=True)
    for row in rows:
        table.add_row(row["x"], row["y"], _interval(row, ".2f"))
    return table


def print_report(sweep_dir: Path) -> dict[str, Any]:
    """Aggregate ``sweep_dir`` into its ``report/`` folder and print the tables and the files."""
    check_writable(inside(sweep_dir, aggregate.REPORT, SWEEP_FOLDER))  # before the statistics are computed
    summary = aggregate.report(sweep_dir)
    console.print(summary_table(summary))
    for table in (aggregates_table(summary), improvement_table(summary)):
        if table is not None:
            console.print(table)
    for line in summary.get("warnings", []):
        console.print(f"[yellow]note:[/] {escape(line)}", highlight=False, soft_wrap=True)
    for path in summary["files"].values():
        console.print(f"  wrote {path}", highlight=False, soft_wrap=True)
    return summary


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
    launcher: str = typer.Option("local", "--launcher", help="where runs are trained: " + " | ".join(launcher_names())),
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
    for option, value in (("--resources", resources), ("--address", address)):
        if value is not None and not value.strip():
            raise ConfigError(f"{option} '{value}' is empty: give a value or leave the option out")
    options = LauncherOptions(
        address=address, resources=parse_resources(resources), slurm_partition=slurm_partition,
        slurm_time_min=slurm_time, slurm_options=parse_pairs(slurm_option, "--slurm-option"),
        slurm_setup=tuple(slurm_setup), slurm_cluster=slurm_cluster, state_dir=plan.sweep_dir.absolute(),
    )
    configs = validate_plan(plan)
    if dry_run:
        check_existing_runs(plan, configs)
        console.print(grid_table(plan, {run.name: run_state(run.dir, plan.steps) for run in plan.runs}))
        console.print("dry run: nothing was written or launched", highlight=False)
        return
    check_sweep_folder(plan)
    on_this_machine = launcher == "local" or (launcher == "slurm" and slurm_cluster == "local")
    parallel = jobs if jobs is not None else (1 if on_this_machine else len(plan.runs))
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


SWEEP_FOLDER = "sweep folder"


def check_sweep_folder(plan: SweepPlan) -> None:
    """Refuse, before anything is written, a sweep folder that cannot be written (a file in its
    place, a read-only place) or whose files and folders lead outside it (a symlinked ``configs/``,
    run folder or ``train.log``)."""
    check_writable(plan.sweep_dir)
    names = [CONFIGS, MANIFEST, LOCK, aggregate.REPORT, ".submitit", ".ray"]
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
