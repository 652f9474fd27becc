"""What ``csdream ablate`` shows: the dry-run grid, the live table of a running sweep, and the
tables of its report (final return per model across seeds, rliable's IQM and mean, the
probability of improvement), printed as ``SWEEP_DIR/report/`` is written."""

from __future__ import annotations

import math
import shlex
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich import box
from rich.markup import escape
from rich.table import Table

from ..launchers import JobStatus
from ..rundir import check_writable, inside
from ..sweep import DEFAULT_TRAIN_COMMAND, RunSpec, RunState, SweepPlan, run_state
from .common import console

#: What a sweep's folder is called in messages about the paths inside it.
SWEEP_FOLDER = "sweep folder"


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
            info = self._refresh(run, state)
            if state == "stopped" and info.status == "finished":
                state = "done"  # stopped while exiting after its last write: its run.json says finished
            counts[state] = counts.get(state, 0) + 1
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
    from ..analysis import aggregate  # (numpy, statistics: imported when a report is made)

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

