"""Validating a config imports no torch: the built-in world models' configs and ``PLUGIN`` s live in
torch-free modules (:mod:`csdream_cli.world_models.plugins`) whose factories import the model when
one is built, so a config error, a bad ``--set`` value or an output path that cannot be used is one
line in about a second instead of after torch's import (seconds on a 2-core machine).

What is asked of a fresh interpreter runs in a subprocess (this one has torch imported already).
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium
import pytest

from csdream_cli import registry
from csdream_cli.config import load_config
from csdream_cli.errors import PluginError
from csdream_cli.rundir import RunDir
from csdream_cli.world_models.lazy_factory import LazyWorldModelFactory

TINY = str(Path(__file__).parent / "fixtures" / "tiny_reach2d.yaml")
BUILT_IN_WORLD_MODELS = ("csrssm", "rssm", "tia", "denoised_mdp", "iso_dream", "tssm", "cstssm")
#: what validating a config must not import: torch and the simulators' libraries (imported when a simulator is built)
HEAVY = ("torch", "dm_control", "mujoco", "pybullet", "ale_py", "carla")


def _fresh(script: str) -> dict:
    """Run ``script`` in a fresh interpreter; its last stdout line, as JSON."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True, check=False,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- (a) loading configs


@pytest.fixture(scope="module")
def loaded() -> dict:
    """Every built-in preset loaded, every built-in world model validated and every plugin listed,
    in one fresh interpreter: what it loaded, skipped (a plugin package not installed) and imported."""
    return _fresh(f"""
        import json, sys, warnings
        from csdream_cli import registry
        from csdream_cli.config import load_config, preset_names
        from csdream_cli.errors import PluginError

        loaded, skipped, failed = [], [], {{}}
        for name in preset_names():
            try:
                load_config(name)
                loaded.append(name)
            except PluginError as exc:  # a preset of a plugin package that is not installed
                (skipped.append(name) if "is provided by" in str(exc) else failed.update({{name: str(exc)}}))
            except Exception as exc:
                failed[name] = f"{{type(exc).__name__}}: {{exc}}"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # 'dropped world_model.c_deter...' when the model is switched
            models = {{m: type(load_config({TINY!r}, [f"world_model.name={{m}}"]).world_model.params).__name__
                      for m in {BUILT_IN_WORLD_MODELS!r}}}
        broken = [(i.kind, i.name, i.error) for i in registry.list_plugins() if i.broken]
        print(json.dumps({{"loaded": loaded, "skipped": skipped, "failed": failed, "models": models, "broken": broken,
                          "heavy": [m for m in {HEAVY!r} if m in sys.modules],
                          "model_modules": sorted(m for m in sys.modules if m.startswith("csdream_cli.world_models.")
                                                  and not m.startswith("csdream_cli.world_models.plugins"))}}))
    """)


def test_every_built_in_preset_loads_without_importing_torch(loaded):
    assert not loaded["failed"], loaded["failed"]
    assert "quickstart" in loaded["loaded"] and "walker_run_gb" in loaded["loaded"]
    assert not loaded["heavy"], f"validating the presets imported {loaded['heavy']}"


def test_every_built_in_world_model_config_validates_and_plugins_list_without_torch(loaded):
    assert set(loaded["models"]) == set(BUILT_IN_WORLD_MODELS)
    assert loaded["models"]["cstssm"] == "CsTSSMConfig" and loaded["models"]["iso_dream"] == "IsoDreamConfig"
    assert not loaded["broken"]
    assert not loaded["heavy"]
    # only the torch-free config modules: no model module was imported
    assert loaded["model_modules"] == ["csdream_cli.world_models.config", "csdream_cli.world_models.lazy_factory"]


# --------------------------------------------------------------------------- (b) failing commands


def _run_dir_without_checkpoint(path: Path) -> Path:
    """A run folder (config.yaml, run.json) that has not trained yet."""
    return RunDir.create(path, load_config(TINY).to_yaml(), {"world_model": "csrssm"}).path


#: case -> (argv after 'csdream', with {here} for the test's folder; exit code; a fragment of the one line)
FAILURES: dict[str, tuple[list[str], int, str]] = {
    "simulate to a path under a file": (["simulate", "--preset", TINY, "--out", "{here}/FILE/sub"], 2,
                                        "a part of it is a file, not a folder"),
    "train with a bad --set value": (["train", "--preset", "quickstart", "--set", "world_model.s_deter=abc",
                                      "--run-dir", "{here}/new"], 2,
                                     "world_model.s_deter: expected an integer (int), got 'abc' (str)"),
    "train of a misspelt preset": (["train", "--preset", "quikstart"], 2,
                                   "unknown preset 'quikstart' (did you mean 'quickstart'?)"),
    "train into a file": (["train", "--preset", TINY, "--run-dir", "{here}/FILE"], 2, "exists and is not a folder"),
    "train of a world model typo": (["train", "--preset", TINY, "--set", "world_model.name=csrsm"], 2,
                                    "unknown world model 'csrsm' (did you mean 'csrssm'?)"),
    "ablate of an unknown config key": (["ablate", "--preset", TINY, "--variants", "dreamer", "--seeds", "0",
                                         "--set", "train.bogus=1", "--out", "{here}/sweep", "--dry-run"], 2,
                                        "unknown config key 'train.bogus'"),
    "bench of a folder preset": (["bench", "--preset", "{here}"], 2, "is a folder, not a YAML file"),
    "bench with a bad --set value": (["bench", "--preset", "quickstart", "--set", "world_model.s_deter=abc"], 2,
                                     "world_model.s_deter: expected an integer (int), got 'abc' (str)"),
    "bench of a world model typo": (["bench", "--preset", TINY, "--set", "world_model.name=csrsm"], 2,
                                    "unknown world model 'csrsm' (did you mean 'csrssm'?)"),
    "eval with an unknown policy": (["eval", "{here}/run", "--policy", "greedy"], 2,
                                    "--policy 'greedy' is not one of sample, mode"),
    "visualize into a file": (["visualize", "{here}/run_file"], 2, "visualize' exists and is not a folder"),
}


@pytest.fixture(scope="module")
def failures(tmp_path_factory) -> dict[str, dict]:
    """Each failing command run in-process in one fresh interpreter, in order: its exit code, its
    stderr and whether torch had been imported by the time it exited."""
    here = tmp_path_factory.mktemp("torch_free")
    (here / "FILE").write_text("a file, not a folder\n")
    _run_dir_without_checkpoint(here / "run")
    (_run_dir_without_checkpoint(here / "run_file") / "visualize").write_text("a file\n")
    argvs = {name: [a.format(here=here) for a in args] for name, (args, _, _) in FAILURES.items()}
    return _fresh(f"""
        import contextlib, io, json, sys
        from csdream_cli.cli.app import main

        out = {{}}
        for name, argv in {argvs!r}.items():
            sys.argv, err = ["csdream", *argv], io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                try:
                    main()
                    code = 0
                except SystemExit as exc:
                    code = exc.code
            out[name] = {{"code": code, "stderr": err.getvalue(), "torch": "torch" in sys.modules}}
        print(json.dumps(out))
    """)


@pytest.mark.parametrize("name", list(FAILURES))
def test_a_command_refusing_bad_input_says_so_in_one_line_without_importing_torch(name, failures):
    _, code, fragment = FAILURES[name]
    outcome = failures[name]
    lines = outcome["stderr"].strip().splitlines()
    assert outcome["code"] == code, outcome["stderr"]
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], outcome["stderr"]
    assert not outcome["torch"], f"'{name}' imported torch before it failed (or a command before it did)"


# --------------------------------------------------------------------------- (c) the old import paths


@pytest.mark.parametrize("model", BUILT_IN_WORLD_MODELS)
def test_the_model_module_exports_the_same_config_and_plugin_as_its_torch_free_module(model):
    old = importlib.import_module(f"csdream_cli.world_models.{model}")
    new = importlib.import_module(f"csdream_cli.world_models.plugins.{model}")
    assert old.PLUGIN is new.PLUGIN
    assert getattr(old, new.PLUGIN.config.__name__) is new.PLUGIN.config
    assert {"PLUGIN", new.PLUGIN.config.__name__, "factory"} <= set(old.__all__)


def test_the_shared_config_parts_are_the_same_objects_at_their_old_paths():
    from csdream_cli import world_models
    from csdream_cli.world_models import base, config, iso_dream_parts, transformer, tssm
    from csdream_cli.world_models.plugins import csrssm, iso_dream, rssm, transformer_fields

    assert base.WorldModelConfig is config.WorldModelConfig is world_models.WorldModelConfig
    assert transformer.width_problem is transformer_fields.width_problem
    assert tssm.TransformerFields is transformer_fields.TransformerFields
    assert iso_dream_parts.IsoDreamConfig is iso_dream.IsoDreamConfig
    assert world_models.CsRSSMConfig is csrssm.CsRSSMConfig and world_models.RSSMConfig is rssm.RSSMConfig
    assert world_models.WorldModel is base.WorldModel


# --------------------------------------------------------------------------- (d) entry points and factories


@pytest.mark.filterwarnings("ignore:--set world_model.name=")  # the csrssm keys the other model does not have
@pytest.mark.parametrize("model", BUILT_IN_WORLD_MODELS)
def test_the_entry_point_names_the_torch_free_plugin_whose_factory_builds_the_model(model):
    (entry,) = [ep for ep in md.entry_points(group="csdream.world_models") if ep.name == model]
    assert entry.value == f"csdream_cli.world_models.plugins.{model}:PLUGIN"
    plugin = registry.get("world_model", model)
    assert plugin is importlib.import_module(f"csdream_cli.world_models.plugins.{model}").PLUGIN
    assert plugin.factory == LazyWorldModelFactory(f"csdream_cli.world_models.{model}:factory")
    module = importlib.import_module(f"csdream_cli.world_models.{model}")
    assert plugin.factory.load() is module.factory
    # the tiny fixture's csrssm sizes, carried over to this model by its size_keys
    params = load_config(TINY, [f"world_model.name={model}"]).world_model.params
    wm = plugin.factory(params, obs_shape=(16, 16, 3), action_space=gymnasium.spaces.Box(-1.0, 1.0, (2,)))
    assert type(wm).__module__ == module.__name__ and wm.config is params


def test_a_lazy_factory_whose_module_is_missing_is_a_one_line_plugin_error():
    factory = LazyWorldModelFactory("csdream_no_such_module.model:factory")
    with pytest.raises(PluginError, match=r"world model factory csdream_no_such_module\.model:factory failed to "
                                          r"import: ModuleNotFoundError"):
        factory(None, obs_shape=(16, 16, 3), action_space=None)
    with pytest.raises(PluginError, match="AttributeError"):
        LazyWorldModelFactory("csdream_cli.world_models.rssm:no_such_factory").load()
