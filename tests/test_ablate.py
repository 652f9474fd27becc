"""``csdream ablate``: the grid, the manifest, skip/resume, the local launcher and the report's numbers.

No real training: configs come from a stand-in loader (the merged preset dict, checked a little),
runs are hand-written ``metrics.jsonl``/``run.json`` files, a recording launcher, or a stand-in
``train`` script run by the real local launcher.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic
import pytest
import typer
import yaml
from pydantic import create_model
from typer.testing import CliRunner

from csdream_cli import sweep, sweep_grid
from csdream_cli.analysis import aggregate, rl_statistics, run_records, seed_statistics
from csdream_cli.cli import ablate as ablate_cli
from csdream_cli.config import resolve_dict
from csdream_cli.config.base import PluginConfig
from csdream_cli.config.loader import parse_override
from csdream_cli.config.schema import TrainConfig
from csdream_cli.errors import ConfigError, PluginError, RunDirError
from csdream_cli.launchers import JobState, JobStatus, LocalLauncher, get_launcher
from csdream_cli.locking import exclusive_lock

T3 = 3.182446305284263  # t(0.975, df=3)
T1 = 12.706204736174698  # t(0.975, df=1)


# --------------------------------------------------------------------------- stand-ins


@dataclass
class FakeConfig:
    raw: dict[str, Any]

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.raw, sort_keys=False)


def fake_load_config(preset: str, overrides: list[str]) -> FakeConfig:
    """The merged preset dict; unknown ``train`` keys fail as the real validation does."""
    raw = resolve_dict(preset, overrides)
    unknown = sorted(set(raw.get("train", {})) - set(TrainConfig.model_fields))
    if unknown:
        raise ConfigError(f"unknown config key 'train.{unknown[0]}'")
    return FakeConfig(raw)


class FakeRSSMConfig(PluginConfig):
    variant: Literal["dreamer"] = "dreamer"
    mlp_layers: int = 2
    lr: float = 1e-4
    stoch: int = 32


#: CsRSSM's schema: every world-model key of the DMC presets, and ``lr``.
FakeCsRSSMConfig = create_model(
    "FakeCsRSSMConfig", __base__=PluginConfig, lr=(float, 1e-4),
    **{k: (type(v), v) for k, v in resolve_dict("dmc_base")["world_model"].items() if k != "name"},
)


@pytest.fixture(autouse=True)
def few_bootstrap_reps(monkeypatch):
    """Every report here bootstraps with 200 replications instead of 2000: the numbers checked do
    not depend on it, and the reports stay quick."""
    monkeypatch.setattr(rl_statistics, "REPS", 200)


@pytest.fixture
def fakes(monkeypatch):
    monkeypatch.setattr(sweep, "load_config", fake_load_config)
    # the other installed world models (tia, tssm, ...) take part with no settings of their own
    fake_schemas = {"rssm": FakeRSSMConfig, "csrssm": FakeCsRSSMConfig}
    monkeypatch.setattr(sweep, "world_model_schema", lambda name: fake_schemas.get(name, pydantic.BaseModel))


def ablate_app() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def root() -> None:
        """test root"""

    app.command("ablate")(ablate_cli.ablate)
    return app


def invoke(*args: str):
    return CliRunner().invoke(ablate_app(), ["ablate", *args], catch_exceptions=False)


def write_run(path: Path, rows: list[dict[str, Any]], status: str | None = "finished", env_steps: int | None = None,
              config: str = "seed: 0\n") -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.yaml").write_text(config)
    info: dict[str, Any] = {} if status is None else {"status": status}
    if env_steps is not None:
        info["env_steps"] = env_steps
    (path / "run.json").write_text(json.dumps(info))
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def finish_like_train(command: list[str]) -> None:
    """What a finished ``csdream train`` leaves: the run's config, run.json finished, metrics."""
    run_dir = Path(command[command.index("--run-dir") + 1])
    steps = int(command[command.index("--steps") + 1])
    config = (run_dir.parent / "configs" / f"{run_dir.name}.yaml").read_text()
    write_run(run_dir, [{"step": steps, "eval/return_mean": 1.0}], "finished", steps, config)


class RecordingLauncher:
    """Records what it is asked to launch and finishes each run as ``csdream train`` would
    (unless ``finish`` is off: then the job exits 0 without finishing its run)."""

    name = "recording"

    def __init__(self) -> None:
        self.launched: list[str] = []
        self.finish = True

    def run(self, jobs, on_update=None) -> list[JobStatus]:
        statuses = []
        for job in jobs:
            self.launched.append(job.name)
            if self.finish:
                finish_like_train(list(job.command))
            statuses.append(JobStatus(job, JobState.DONE, 0))
        if on_update:
            on_update(statuses)
        return statuses


@pytest.fixture
def recorder(monkeypatch, fakes):
    launcher = RecordingLauncher()
    monkeypatch.setattr(ablate_cli, "get_launcher", lambda name, jobs, options=None: launcher)
    return launcher


# --------------------------------------------------------------------------- the grid


def test_lambda_expands_only_the_regularised_variant():
    grid = sweep_grid.expand_grid(sweep.VARIANTS, [0.1, 1.0, 10.0], [0, 1])
    assert [p.name for p in grid] == [
        "csdreamer-lambda0.1-seed0", "csdreamer-lambda0.1-seed1", "csdreamer-lambda1-seed0", "csdreamer-lambda1-seed1",
        "csdreamer-lambda10-seed0", "csdreamer-lambda10-seed1",
        "no_mi-seed0", "no_mi-seed1", "no_cd-seed0", "no_cd-seed1", "dreamer-seed0", "dreamer-seed1",
    ]
    by_name = {p.name: p for p in grid}
    assert by_name["no_mi-seed0"].lambda_mi == 0.0 and by_name["no_cd-seed1"].lambda_mi == 0.0
    assert by_name["dreamer-seed0"].lambda_mi is None and by_name["csdreamer-lambda10-seed1"].lambda_mi == 10.0
    assert sweep_grid.run_name("csdreamer", 1e-5, 3) == "csdreamer-lambda1e-05-seed3"


def test_variant_overrides_switch_the_world_model(fakes):
    base = resolve_dict("walker_run_gb")["world_model"]
    assert sweep.variant_overrides("no_mi", 0.0, base) == [
        "world_model.name=csrssm", "world_model.variant=no_mi", "world_model.lambda_mi=0.0"]
    assert sweep.variant_overrides("csdreamer", 1e-5, base)[-1] == "world_model.lambda_mi=1.0e-05"
    (dreamer,) = sweep.variant_overrides("dreamer", None, {**base, "lr": 3e-4})
    keys, section = parse_override(dreamer)
    # the c-branch and λ are dropped, the s-branch becomes the single latent, shared keys are kept
    assert keys == ["world_model"] and section == {
        "name": "rssm", "stoch": 32, "classes": 32, "deter": 512, "hidden": 512, "mlp_layers": 2,
        "beta_dyn": 0.5, "beta_rep": 0.1, "lr": 3e-4, "variant": "dreamer"}
    # a key only rssm knows reaches only dreamer; a key neither knows is kept (validation names it)
    mixed = {**base, "stoch": 4, "lamda_mi": 1}
    assert parse_override(sweep.variant_overrides("dreamer", None, mixed)[0])[1]["stoch"] == 4
    (no_cd,) = sweep.variant_overrides("no_cd", 0.0, mixed)
    section = parse_override(no_cd)[1]
    assert "stoch" not in section and section["lamda_mi"] == 1 and section["c_stoch"] == 32
    assert section["name"] == "csrssm" and section["variant"] == "no_cd" and section["lambda_mi"] == 0.0


def test_plan_sweep_builds_each_runs_overrides_and_exact_command(tmp_path, fakes):
    plan = sweep.plan_sweep("walker_run_gb", tmp_path / "sw", variants=["csdreamer", "dreamer"], lambdas=[0.1],
                            seeds=[2], steps=3000, overrides=["train.eval_every=1000"], train_command=("TRAIN",))
    run = {r.name: r for r in plan.runs}
    cs = run["csdreamer-lambda0.1-seed2"]
    assert cs.config_overrides == ["train.eval_every=1000", "world_model.name=csrssm", "world_model.variant=csdreamer",
                                   "world_model.lambda_mi=0.1", "seed=2", "train.steps=3000"]
    assert cs.command == ["TRAIN", "--preset", "walker_run_gb", "--set", "train.eval_every=1000",
                          "--set", "world_model.name=csrssm", "--set", "world_model.variant=csdreamer",
                          "--set", "world_model.lambda_mi=0.1", "--steps", "3000", "--seed", "2",
                          "--run-dir", str((tmp_path / "sw" / "csdreamer-lambda0.1-seed2").absolute()), "--no-progress"]
    assert cs.log_path == tmp_path / "sw" / "csdreamer-lambda0.1-seed2" / "train.log"
    assert run["dreamer-seed2"].train_overrides[-1].startswith("world_model={name: rssm")


@pytest.mark.parametrize("preset, sets, expected", [
    ("walker_run_gb", [], 1.0), ("hopper_hop_gb", [], 10.0), ("walker_run_gb", ["world_model.lambda_mi=0.3"], 0.3)])
def test_without_lambda_the_presets_lambda_is_used(tmp_path, fakes, preset, sets, expected):
    plan = sweep.plan_sweep(preset, tmp_path, variants=["csdreamer"], seeds=[0], steps=10, overrides=sets)
    assert plan.lambdas == (expected,) and plan.lambda_source == "preset"
    assert plan.runs[0].name == f"csdreamer-lambda{expected:g}-seed0"


def test_steps_default_to_the_presets(tmp_path, fakes):
    assert sweep.plan_sweep("walker_run_gb", tmp_path, seeds=[0]).steps == 500_000


@pytest.mark.parametrize("parse, text, fragment", [
    (ablate_cli.parse_variants, "csdreamer,no_md", "unknown variant 'no_md' (did you mean 'no_mi'?)"),
    (ablate_cli.parse_lambdas, "0.1,,x", "entry 2 is empty"),
    (ablate_cli.parse_lambdas, "0.1,x", "'x' is not a number"),
    (ablate_cli.parse_lambdas, "0.1,-1", "-1 is out of range"),
    (ablate_cli.parse_lambdas, "nan", "out of range"),
    (ablate_cli.parse_seeds, "0,-1", "'-1' is not a non-negative integer"),
    (ablate_cli.parse_seeds, "1.5", "'1.5' is not a non-negative integer"),
])
def test_bad_option_values_are_one_line_errors(parse, text, fragment):
    with pytest.raises(ConfigError) as info:
        parse(text)
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_options_parse():
    assert ablate_cli.parse_lambdas("0.1, 1,10,1") == [0.1, 1.0, 10.0]
    assert ablate_cli.parse_seeds("3,0,3") == [3, 0]
    assert ablate_cli.parse_variants("dreamer,no_cd") == ["dreamer", "no_cd"]


@pytest.mark.parametrize("args, fragment", [
    (["--variants", "csdreamer,no_md"], "did you mean 'no_mi'"),
    (["--lambda", "0.1,,x"], "entry 2 is empty"),
    (["--set", "seed=3"], "set it with --seeds"),
    (["--set", "world_model.name=rssm"], "set it with --variants"),
    (["--lambda", "1", "--set", "world_model.lambda_mi=2"], "conflicts with --lambda"),
    (["--variants", "no_mi", "--lambda", "1"],
     "--lambda applies only to the variants with a regulariser (csdreamer, cstransdreamer), which --variants does not include"),
    (["--set", "train.nope=1"], "run csdreamer-lambda1-seed0: unknown config key 'train.nope'"),
])
def test_bad_input_exits_2_with_one_line_and_launches_nothing(tmp_path, recorder, args, fragment):
    out = tmp_path / "sw"
    result = invoke("--preset", "walker_run_gb", "--steps", "100", "--out", str(out), *args)
    assert result.exit_code == 2, result.output
    assert fragment in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.output
    assert recorder.launched == [] and not (out / "sweep.yaml").exists()


def test_dry_run_prints_the_grid_and_writes_nothing(tmp_path, recorder):
    out = tmp_path / "sw"
    result = invoke("--preset", "walker_run_gb", "--lambda", "0.1,10", "--seeds", "0,1", "--steps", "100",
                    "--out", str(out), "--dry-run")
    assert result.exit_code == 0, result.output
    for name in ("csdreamer-lambda0.1-seed1", "csdreamer-lambda10-seed0", "no_mi-seed1", "no_cd-seed0", "dreamer-seed1"):
        assert name in result.output
    assert "10 runs" in result.output and "csdream train" in result.output
    assert not out.exists() and recorder.launched == []


# --------------------------------------------------------------------------- manifest, skip and resume


def test_manifest_and_resolved_configs_are_written_before_launching(tmp_path, recorder):
    out = tmp_path / "sw"
    result = invoke("--preset", "walker_run_gb", "--variants", "csdreamer,no_mi,dreamer", "--lambda", "0.1,10",
                    "--seeds", "0,1", "--steps", "200", "--out", str(out), "--set", "train.eval_every=100")
    assert result.exit_code == 0, result.output
    manifest = yaml.safe_load((out / "sweep.yaml").read_text())
    assert manifest["preset"] == "walker_run_gb" and manifest["variants"] == ["csdreamer", "no_mi", "dreamer"]
    assert manifest["lambdas"] == [0.1, 10.0] and manifest["seeds"] == [0, 1] and manifest["steps"] == 200
    assert manifest["overrides"] == ["train.eval_every=100"]
    runs = {r["name"]: r for r in manifest["runs"]}
    assert len(runs) == 8 and recorder.launched == list(runs)
    entry = runs["csdreamer-lambda10-seed1"]
    assert entry["dir"] == "csdreamer-lambda10-seed1" and entry["lambda_mi"] == 10.0 and entry["seed"] == 1
    assert entry["overrides"][-3:] == ["world_model.lambda_mi=10.0", "seed=1", "train.steps=200"]
    assert entry["command"][entry["command"].index("--run-dir") + 1] == str((out / entry["dir"]).absolute())
    config = yaml.safe_load((out / "configs" / "csdreamer-lambda10-seed1.yaml").read_text())
    assert config["world_model"]["lambda_mi"] == 10.0 and config["seed"] == 1 and config["train"]["steps"] == 200
    assert config["train"]["eval_every"] == 100
    dreamer = yaml.safe_load((out / "configs" / "dreamer-seed0.yaml").read_text())["world_model"]
    assert dreamer["name"] == "rssm" and "lambda_mi" not in dreamer and "c_stoch" not in dreamer
    assert (out / "report" / "summary.json").is_file()


def test_rerun_skips_finished_runs_and_resumes_the_rest(tmp_path, recorder):
    out = tmp_path / "sw"
    args = ("--preset", "walker_run_gb", "--variants", "csdreamer,no_mi", "--lambda", "1", "--seeds", "0,1,2",
            "--steps", "500", "--out", str(out))
    plan = sweep.plan_sweep("walker_run_gb", out, variants=["csdreamer", "no_mi"], lambdas=[1.0], seeds=[0, 1, 2], steps=500)
    configs = sweep.validate_plan(plan)
    row = [{"step": 500, "eval/return_mean": 3.0}]
    write_run(out / "no_mi-seed0", row, "finished", 500, configs["no_mi-seed0"].to_yaml())
    write_run(out / "no_mi-seed1", row[:0], "stopped", 200, configs["no_mi-seed1"].to_yaml())
    write_run(out / "csdreamer-lambda1-seed0", row[:0], "finished", 300, configs["csdreamer-lambda1-seed0"].to_yaml())
    write_run(out / "csdreamer-lambda1-seed1", row[:0], "running", None, configs["csdreamer-lambda1-seed1"].to_yaml())
    assert sweep.run_state(out / "no_mi-seed0", 500).status == "finished"
    assert sweep.run_state(out / "no_mi-seed1", 500).status == "unfinished"
    assert sweep.run_state(out / "csdreamer-lambda1-seed0", 500).status == "unfinished"  # finished, but too short
    assert sweep.run_state(out / "no_mi-seed2", 500) == sweep.RunState("new", None, -1, None)

    dry = invoke(*args, "--dry-run")
    assert "finished (skip)" in dry.output and "resume @ 300" in dry.output
    assert invoke(*args).exit_code == 0
    assert sorted(recorder.launched) == sorted(set(r.name for r in plan.runs) - {"no_mi-seed0"})
    recorder.launched.clear()
    assert invoke(*args).exit_code == 0
    assert recorder.launched == []  # everything finished: nothing relaunched


def test_a_job_that_exits_0_without_finishing_its_run_is_a_failure(tmp_path, recorder):
    recorder.finish = False
    result = invoke("--preset", "walker_run_gb", "--variants", "no_mi", "--seeds", "0", "--steps", "50", "--out", str(tmp_path))
    assert result.exit_code == 1 and "failed no_mi-seed0 (exited 0 but did not finish" in result.output


def test_a_run_trained_with_other_settings_is_refused_before_launching(tmp_path, recorder):
    out = tmp_path / "sw"
    other = fake_load_config("walker_run_gb", ["world_model.lambda_mi=5.0", "seed=0"]).to_yaml()
    write_run(out / "csdreamer-lambda1-seed0", [], "stopped", 10, other)
    result = invoke("--preset", "walker_run_gb", "--variants", "csdreamer", "--lambda", "1", "--seeds", "0", "--out", str(out))
    assert result.exit_code == 2 and "world_model.lambda_mi=5.0, this sweep asks for 1.0" in result.stderr
    assert recorder.launched == []


def test_a_run_saved_before_a_config_key_existed_resumes_as_if_it_had_the_default(tmp_path):
    # a run made by an older csdream lacks keys added to the schema since (here mi_estimator):
    # it compares as the key's default, so the sweep resumes it; a real difference is still refused
    out = tmp_path / "sw"
    plan = sweep.plan_sweep("quickstart", out, variants=["csdreamer"], lambdas=[1.0], seeds=[0], steps=500)
    configs = sweep.validate_plan(plan)
    old = dict(configs["csdreamer-lambda1-seed0"].raw)
    old["world_model"] = {k: v for k, v in old["world_model"].items() if k != "mi_estimator"}
    write_run(out / "csdreamer-lambda1-seed0", [], "stopped", 10, yaml.safe_dump(old, sort_keys=False))
    sweep.check_existing_runs(plan, configs)
    old["world_model"]["lambda_mi"] = 5.0
    write_run(out / "csdreamer-lambda1-seed0", [], "stopped", 10, yaml.safe_dump(old, sort_keys=False))
    with pytest.raises(RunDirError, match="world_model.lambda_mi=5.0, this sweep asks for 1.0"):
        sweep.check_existing_runs(plan, configs)


FAKE_TRAIN = textwrap.dedent("""
    import argparse, json, pathlib, shutil, sys
    p = argparse.ArgumentParser()
    for flag in ("--preset", "--steps", "--seed", "--run-dir"):
        p.add_argument(flag)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args()
    run = pathlib.Path(a.run_dir)
    with open(run.parent / "launches.txt", "a") as f:
        f.write(run.name + "\\n")
    print("training", run.name)
    if a.seed == "1" and not (run.parent / "fixed").exists():
        print("simulated crash in", run.name)
        sys.exit(3)
    shutil.copy(run.parent / "configs" / (run.name + ".yaml"), run / "config.yaml")
    steps, seed = int(a.steps), int(a.seed)
    rows = [{"step": s, "eval/return_mean": 10.0 * seed + s / 100} for s in range(100, steps + 1, 100)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\\n" for r in rows))
    (run / "run.json").write_text(json.dumps({"status": "finished", "env_steps": steps}))
""")


def test_local_launcher_runs_processes_reports_failures_and_retries_only_them(tmp_path, fakes, monkeypatch):
    script = tmp_path / "fake_train.py"
    script.write_text(FAKE_TRAIN)
    monkeypatch.setattr(ablate_cli, "TRAIN_COMMAND", (sys.executable, str(script)))
    out = tmp_path / "sw"
    args = ("--preset", "walker_run_gb", "--variants", "no_mi,dreamer", "--seeds", "0,1,2", "--steps", "300",
            "--jobs", "2", "--out", str(out))
    result = invoke(*args)
    assert result.exit_code == 1, result.output
    assert "failed no_mi-seed1 (exit code 3)" in result.output and "simulated crash" in result.output
    assert str(out / "dreamer-seed1" / "train.log") in result.output.replace("\n", "")
    assert "simulated crash in dreamer-seed1" in (out / "dreamer-seed1" / "train.log").read_text()
    assert sorted((out / "launches.txt").read_text().split()) == sorted(
        f"{v}-seed{s}" for v in ("no_mi", "dreamer") for s in range(3))
    summary = json.loads((out / "report" / "summary.json").read_text())
    no_mi = next(g for g in summary["groups"] if g["variant"] == "no_mi")
    assert no_mi["return_n"] == 2 and no_mi["return_mean"] == pytest.approx((3 + 23) / 2)  # seeds 0 and 2 at 300 steps

    (out / "fixed").touch()
    (out / "launches.txt").unlink()
    result = invoke(*args)
    assert result.exit_code == 0, result.output
    assert sorted((out / "launches.txt").read_text().split()) == ["dreamer-seed1", "no_mi-seed1"]


def test_local_launcher_limits_parallel_jobs_and_logs(tmp_path):
    from csdream_cli.launchers import Job

    code = "import time, pathlib, sys; p = pathlib.Path(sys.argv[1]); p.touch(); time.sleep(0.3); print('ok')"
    jobs = [Job(f"j{i}", [sys.executable, "-c", code, str(tmp_path / f"j{i}")], tmp_path / f"j{i}.log") for i in range(3)]
    seen: list[int] = []
    launcher = LocalLauncher(2, poll_interval=0.05)
    statuses = launcher.run(jobs, on_update=lambda ss: seen.append(sum(s.state is JobState.RUNNING for s in ss)))
    assert [s.state for s in statuses] == [JobState.DONE] * 3 and max(seen) == 2
    assert "ok" in (tmp_path / "j0.log").read_text() and "=== " in (tmp_path / "j0.log").read_text()
    assert launcher.job_environment(jobs[0])["OMP_NUM_THREADS"].isdigit()
    missing = LocalLauncher(1).run([Job("x", [str(tmp_path / "no-such-program")], tmp_path / "x.log")])
    assert missing[0].state is JobState.FAILED and "cannot start" in (missing[0].error or "")


def test_launcher_choice_and_the_sweep_lock(tmp_path):
    assert get_launcher("local", 3).max_parallel == 3
    with pytest.raises(PluginError, match=r"unknown launcher 'pbs'; choose from: local, ray, slurm"):
        get_launcher("pbs", 1)
    with pytest.raises(PluginError, match=r"unknown launcher 'locl' \(did you mean 'local'\?\)"):
        get_launcher("locl", 1)
    with exclusive_lock(tmp_path / ".sweep.lock", "the sweep"):
        with pytest.raises(RunDirError, match="already running the sweep"):
            with exclusive_lock(tmp_path / ".sweep.lock", "the sweep"):
                pass
    with exclusive_lock(tmp_path / ".sweep.lock", "the sweep"):
        pass  # released


def test_real_configs_validate_for_every_variant(tmp_path):
    """With the real plugins: dreamer becomes a valid rssm config, λ lands where it should."""
    try:
        sweep.world_model_schema("rssm"), sweep.world_model_schema("csrssm")
    except Exception as exc:  # plugins not importable in this environment
        pytest.skip(f"world-model plugins unavailable: {exc}")
    plan = sweep.plan_sweep("walker_run_gb", tmp_path, lambdas=[0.1, 10.0], seeds=[0], steps=100,
                            overrides=["world_model.stoch=4", "world_model.c_stoch=8"])
    configs = sweep.validate_plan(plan)
    wm = {name: cfg.raw["world_model"] for name, cfg in configs.items()}
    assert wm["dreamer-seed0"]["stoch"] == 4 and wm["no_mi-seed0"]["c_stoch"] == 8 and "stoch" not in wm["no_mi-seed0"]
    assert wm["dreamer-seed0"]["name"] == "rssm" and wm["dreamer-seed0"]["variant"] == "dreamer"
    assert "lambda_mi" not in wm["dreamer-seed0"]
    assert wm["csdreamer-lambda10-seed0"]["lambda_mi"] == 10.0 and wm["no_mi-seed0"]["lambda_mi"] == 0.0
    assert wm["no_cd-seed0"]["variant"] == "no_cd" and configs["no_cd-seed0"].raw["train"]["steps"] == 100


# --------------------------------------------------------------------------- statistics


def test_t_interval_matches_scipy_and_the_table():
    assert seed_statistics.t_critical(3) == pytest.approx(T3)
    for df in (1, 2, 5, 10, 29, 30):
        assert seed_statistics.t_critical(df, use_scipy=False) == pytest.approx(seed_statistics.t_critical(df), abs=1e-3)
    assert seed_statistics.t_critical(45, use_scipy=False) == 2.021  # the wider interval between rows
    stats = seed_statistics.describe([100.0, 200.0, 300.0, 400.0])
    std = math.sqrt((150**2 + 50**2 + 50**2 + 150**2) / 3)
    assert stats.mean == 250.0 and stats.std == pytest.approx(std)
    assert stats.ci_low == pytest.approx(250 - T3 * std / 2) and stats.ci_high == pytest.approx(250 + T3 * std / 2)
    one = seed_statistics.describe([7.0])
    assert one.n == 1 and one.mean == 7.0 and math.isnan(one.std) and math.isnan(one.ci_low)


def test_carried_forward_values_count_once():
    rows = [{"step": 1000}, {"step": 2000, "eval/return_mean": 5.0, "eval/return_std": 1.0},
            {"step": 3000, "eval/return_mean": 5.0, "eval/return_std": 1.0}, {"step": 4000, "eval/return_mean": "nan"},
            {"step": 5000, "eval/return_mean": 7.0, "eval/return_std": 1.0}]
    steps, values = run_records.metric_series(rows, "eval/return_mean", ("eval/return_std",))
    assert steps.tolist() == [2000, 5000] and values.tolist() == [5.0, 7.0]
    assert run_records.final_return(rows) == (7.0, "eval/return_mean")


def test_curve_interpolation_stays_inside_each_runs_range():
    grid = np.array([0.0, 25.0, 50.0, 75.0])
    out = seed_statistics.on_grid(np.array([0.0, 50.0]), np.array([0.0, 1.0]), grid)
    assert out[:3].tolist() == [0.0, 0.5, 1.0] and math.isnan(out[3])


def episodes(scale: float, count: int = 12) -> list[dict[str, Any]]:
    """Training-episode rows, each episode's return carried forward into a second row."""
    rows = []
    for c in range(1, count + 1):
        rows += [{"step": 1000 * (2 * c - 1), "episode/return": scale * c, "episode/count": c},
                 {"step": 1000 * 2 * c, "episode/return": scale * c, "episode/count": c}]
    return rows


def csdreamer_rows(final: float, mi: list[float]) -> list[dict[str, Any]]:
    rows = []
    for k in range(1, 13):
        row: dict[str, Any] = {"step": 1000 * k, "wm/mi_upper_bound": mi[k - 1]}
        if k >= 6:
            row["eval/return_mean"] = final / 2 if k < 12 else final
            row["eval/return_std"] = 1.0 if k < 12 else 2.0
        rows.append(row)
    return rows


@pytest.fixture
def fake_sweep(tmp_path) -> Path:
    """A sweep with known numbers, written by hand (no manifest: runs are found by name)."""
    root = tmp_path / "sweep"
    for seed, final in enumerate([100.0, 200.0, 300.0, 400.0]):
        mi = [float(12 - k + 1 + seed) for k in range(1, 13)]  # 12+s ... 1+s: last 10 average 5.5 + s
        write_run(root / f"csdreamer-lambda0.1-seed{seed}", csdreamer_rows(final, mi), env_steps=12000)
    for seed, (final, mi) in enumerate([(150.0, 0.2), (170.0, 0.4)]):
        write_run(root / f"csdreamer-lambda10-seed{seed}", csdreamer_rows(final, [mi] * 12), env_steps=12000)
    write_run(root / "no_mi-seed0", episodes(10.0))
    write_run(root / "no_mi-seed1", episodes(20.0))
    write_run(root / "dreamer-seed0", [{"step": 12000, "eval/return_mean": 50.0}])
    write_run(root / "no_cd-seed0", [], status="running")
    (root / "not-a-run").mkdir()
    return root


def test_report_numbers(fake_sweep):
    summary = aggregate.report(fake_sweep)
    groups = {(g["variant"], g["lambda_mi"]): g for g in summary["groups"]}
    assert list(groups) == [("csdreamer", 0.1), ("csdreamer", 10.0), ("no_mi", 0.0), ("no_cd", 0.0), ("dreamer", None)]
    low = groups[("csdreamer", 0.1)]
    std = math.sqrt(50000 / 3)
    assert low["return_n"] == 4 and low["return_mean"] == 250.0 and low["return_std"] == pytest.approx(std)
    assert low["return_ci_low"] == pytest.approx(250 - T3 * std / 2)
    assert low["return_ci_high"] == pytest.approx(250 + T3 * std / 2)
    assert low["mi_upper_bound_mean"] == pytest.approx(7.0)  # seeds: 5.5, 6.5, 7.5, 8.5
    assert low["mi_upper_bound_std"] == pytest.approx(std / 100)
    high = groups[("csdreamer", 10.0)]
    assert high["return_mean"] == 160.0 and high["mi_upper_bound_mean"] == pytest.approx(0.3)
    assert high["mi_upper_bound_ci_high"] - 0.3 == pytest.approx(T1 * 0.1)  # std 0.1414 / sqrt(2) = 0.1
    no_mi = groups[("no_mi", 0.0)]
    # the mean of the last 10 *episodes* (3..12), not of the last 10 rows: 75 and 150
    assert no_mi["return_mean"] == pytest.approx(112.5) and no_mi["mi_upper_bound_mean"] is None
    dreamer = groups[("dreamer", None)]
    assert dreamer["return_n"] == 1 and dreamer["return_mean"] == 50.0 and dreamer["return_std"] is None
    assert dreamer["return_ci_low"] is None and dreamer["label"] == "Dreamer"
    queued = groups[("no_cd", 0.0)]
    assert queued["runs"] == 1 and queued["return_n"] == 0 and queued["finished"] == 0
    runs = {r["name"]: r for r in summary["runs"]}
    assert runs["no_mi-seed1"]["return_source"] == "mean of last 10 episode/return"
    assert "not-a-run" not in runs and len(runs) == 10


def test_report_files(fake_sweep):
    aggregate.report(fake_sweep)
    report = fake_sweep / "report"
    rows = list(csv.DictReader((report / "summary.csv").open()))
    assert [r["label"] for r in rows] == ["CsDreamer (λ=0.1)", "CsDreamer (λ=10)", "CsDreamer w/o MI",
                                          "CsDreamer w/o CD", "Dreamer"]
    assert float(rows[0]["return_mean"]) == 250.0 and rows[0]["seeds"] == "0 1 2 3" and rows[4]["return_std"] == ""
    saved = json.loads((report / "summary.json").read_text())
    assert saved["groups"][1]["return_mean"] == 160.0 and "Student-t" in saved["method"]["confidence_interval"]
    assert set(saved["files"]) == {"summary_csv", "curves_csv", "summary_json", "learning_curves_png",
                                   "lambda_sweep_png", "aggregates_csv", "probability_of_improvement_csv",
                                   "performance_profile_csv", "aggregates_png", "probability_of_improvement_png"}
    curves = list(csv.DictReader((report / "curves.csv").open()))
    assert {r["label"] for r in curves} == {"CsDreamer (λ=0.1)", "CsDreamer (λ=10)", "CsDreamer w/o MI", "Dreamer"}
    for name in ("learning_curves.png", "lambda_sweep.png"):
        data = (report / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, (name, len(data))


def test_report_writes_rliables_aggregates_profiles_and_improvement_probabilities(fake_sweep):
    pytest.importorskip("rliable", reason="rliable (csdream[stats]) is not installed")
    summary = aggregate.report(fake_sweep)
    report = fake_sweep / "report"
    with (report / "aggregates.csv").open() as f:
        assert f.readline().strip() == "label,variant,lambda_mi,metric,point,ci_low,ci_high,runs"
    rows = {(r["label"], r["metric"]): r for r in csv.DictReader((report / "aggregates.csv").open())}
    # every group with a final return (w/o CD has none yet), IQM and mean each
    assert {label for label, _ in rows} == {"CsDreamer (λ=0.1)", "CsDreamer (λ=10)", "CsDreamer w/o MI", "Dreamer"}
    iqm = rows[("CsDreamer (λ=0.1)", "iqm")]  # 100..400: the middle two runs, 200 and 300
    assert float(iqm["point"]) == 250.0 and iqm["runs"] == "4" and iqm["lambda_mi"] == "0.1"
    assert 100 <= float(iqm["ci_low"]) < 250 < float(iqm["ci_high"]) <= 400
    assert rows[("Dreamer", "mean")]["point"] == "50.0" and rows[("Dreamer", "mean")]["ci_low"] == ""
    poi = {(r["x"], r["y"]): r for r in csv.DictReader((report / "probability_of_improvement.csv").open())}
    assert set(poi) == {("CsDreamer (λ=0.1)", y) for y in ("CsDreamer (λ=10)", "CsDreamer w/o MI", "Dreamer")} | {
        ("CsDreamer (λ=10)", y) for y in ("CsDreamer (λ=0.1)", "CsDreamer w/o MI", "Dreamer")}
    low_vs_high = poi[("CsDreamer (λ=0.1)", "CsDreamer (λ=10)")]  # 6 of the 4 x 2 pairs: 200, 300, 400 > 150, 170
    assert float(low_vs_high["point"]) == 0.75 and (low_vs_high["runs_x"], low_vs_high["runs_y"]) == ("4", "2")
    assert poi[("CsDreamer (λ=0.1)", "Dreamer")]["ci_low"] == ""  # Dreamer has one run
    profile = list(csv.DictReader((report / "performance_profile.csv").open()))
    assert list(profile[0]) == ["label", "tau", "fraction", "ci_low", "ci_high"]
    taus = [float(r["tau"]) for r in profile if r["label"] == "Dreamer"]
    assert taus[0] == 0.0 and taus[-1] == 400.0 and len(taus) == 101  # 0 .. the best final return
    for name in ("aggregates.png", "probability_of_improvement.png"):
        data = (report / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, (name, len(data))
    saved = json.loads((report / "summary.json").read_text())
    assert saved["aggregates"] == summary["aggregates"] and len(saved["performance_profile"]) == 4
    assert len(saved["probability_of_improvement"]) == 6 and saved["warnings"] == []
    assert "stratified-bootstrap" in saved["method"]["aggregates"] and "Dreamer (1)" in saved["method"]["small_groups"]


def test_report_without_rliable_writes_the_rest_and_says_why(fake_sweep, monkeypatch):
    pytest.importorskip("rliable", reason="rliable (csdream[stats]) is not installed")
    aggregate.report(fake_sweep)  # an earlier report with rliable: its files must not go stale
    for name in ("rliable", "rliable.library", "rliable.metrics"):
        monkeypatch.setitem(sys.modules, name, None)
    result = invoke("--report", str(fake_sweep))
    assert result.exit_code == 0, result.output
    assert rl_statistics.INSTALL_HINT in result.output and "CsDreamer (λ=0.1)" in result.output
    report = fake_sweep / "report"
    saved = json.loads((report / "summary.json").read_text())
    assert saved["warnings"] == [rl_statistics.INSTALL_HINT] == [saved["method"]["rliable"]]
    assert saved["aggregates"] is saved["probability_of_improvement"] is saved["performance_profile"] is None
    assert saved["groups"][0]["return_mean"] == 250.0 and (report / "learning_curves.png").is_file()
    for name in ("aggregates.csv", "probability_of_improvement.csv", "performance_profile.csv", "aggregates.png",
                 "probability_of_improvement.png"):
        assert not (report / name).exists(), name


def test_report_option_prints_iqm_and_improvement_probabilities(fake_sweep):
    pytest.importorskip("rliable", reason="rliable (csdream[stats]) is not installed")
    result = invoke("--report", str(fake_sweep))
    assert result.exit_code == 0, result.output
    assert "IQM [CI]" in result.output and "P(X > Y) [CI]" in result.output
    iqm_line = next(line for line in result.output.splitlines() if "CsDreamer (λ=0.1)" in line and "250.0 [" in line)
    assert iqm_line.count("250.0") == 2  # IQM and mean
    assert "50.0 (no CI: 1 run)" in result.output  # Dreamer
    assert any("CsDreamer (λ=0.1)" in line and "CsDreamer (λ=10)" in line and "0.75 [" in line
               for line in result.output.splitlines())


def test_curves_are_interpolated_onto_a_common_grid(tmp_path):
    root = tmp_path / "sweep"
    write_run(root / "no_mi-seed0", [{"step": 0, "eval/return_mean": 0.0}, {"step": 100, "eval/return_mean": 100.0}])
    write_run(root / "no_mi-seed1", [{"step": 0, "eval/return_mean": 10.0}, {"step": 50, "eval/return_mean": 20.0},
                                     {"step": 100, "eval/return_mean": 30.0}])
    write_run(root / "dreamer-seed0", [{"step": 0, "eval/return_mean": 1.0}, {"step": 50, "eval/return_mean": 3.0}])
    summary = aggregate.report(root, grid_points=5)
    no_mi, dreamer = (c for c in summary["curves"] if c["variant"] in ("no_mi", "dreamer"))
    assert no_mi["step"] == [0, 25, 50, 75, 100] and no_mi["n"] == [2] * 5
    assert no_mi["mean"] == pytest.approx([5, 20, 35, 50, 65])
    gaps = np.array([10, 10, 30, 50, 70])  # |run 0 - run 1| at each grid step; half-width = t(1) * gap / 2
    assert np.array(no_mi["ci_high"]) - np.array(no_mi["mean"]) == pytest.approx(T1 * gaps / 2)
    assert dreamer["step"] == [0, 25, 50] and dreamer["mean"] == pytest.approx([1, 2, 3])  # no extrapolation
    rows = [r for r in csv.DictReader((root / "report" / "curves.csv").open()) if r["variant"] == "no_mi"]
    assert [float(r["mean"]) for r in rows] == pytest.approx([5, 20, 35, 50, 65])
    assert "lambda_sweep_png" not in summary["files"]  # no CsDreamer λ > 0: no Figure 6


def test_report_option_aggregates_mid_sweep_from_the_manifest(tmp_path, recorder):
    out = tmp_path / "sw"
    assert invoke("--preset", "walker_run_gb", "--variants", "csdreamer,no_mi", "--lambda", "0.5", "--seeds", "0",
                  "--steps", "100", "--out", str(out), "--dry-run").exit_code == 0
    plan = sweep.plan_sweep("walker_run_gb", out, variants=["csdreamer", "no_mi"], lambdas=[0.5], seeds=[0], steps=100)
    sweep.write_sweep_files(plan, sweep.validate_plan(plan))
    write_run(out / "csdreamer-lambda0.5-seed0", [{"step": 40, "eval/return_mean": 12.5, "wm/mi_upper_bound": 0.7}], "running")
    result = invoke("--report", str(out))
    assert result.exit_code == 0, result.output
    assert "CsDreamer (λ=0.5)" in result.output and "12.5" in result.output
    summary = json.loads((out / "report" / "summary.json").read_text())
    assert summary["preset"] == "walker_run_gb" and summary["steps"] == 100
    assert [g["return_n"] for g in summary["groups"]] == [1, 0] and summary["groups"][0]["mi_upper_bound_mean"] == 0.7


def test_report_of_a_folder_that_is_not_a_sweep(tmp_path):
    result = invoke("--report", str(tmp_path))
    assert result.exit_code == 2 and "is not a sweep" in result.stderr


def test_a_run_stopped_while_exiting_after_it_finished_shows_done(tmp_path, monkeypatch):
    """The sweep is stopped (SIGTERM) just as a run has written ``finished`` and is exiting: its
    job ends "stopped", but the table reads the run's own record and shows it done."""
    from csdream_cli.cli import ablate_report
    from csdream_cli.launchers.base import Job, JobState, JobStatus

    plan = sweep.plan_sweep(str(Path(__file__).parent / "fixtures" / "tiny_reach2d.yaml"), tmp_path / "sw",
                            variants=["dreamer"], seeds=[0, 1], steps=10)
    records = {0: sweep.RunState("finished", "finished", 10, 80.0), 1: sweep.RunState("unfinished", "stopped", 4, 30.0)}
    monkeypatch.setattr(ablate_report, "run_state", lambda run_dir, steps: records[int(str(run_dir)[-1])])
    progress = ablate_report.SweepProgress(plan, {run.name: sweep.RunState("new", None, -1, None) for run in plan.runs})
    progress.update([JobStatus(Job(run.name, ["true"], tmp_path / f"{run.name}.log"), state=JobState.STOPPED)
                     for run in plan.runs])
    table = progress.render()
    states = list(table.columns[1].cells)
    assert "done" in states[0] and "stopped" in states[1] and table.title == "1 done, 1 stopped"
