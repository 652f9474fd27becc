"""Config: presets with ``extends``, ``--set`` overrides, and one-line validation errors."""

from __future__ import annotations

import pytest
import yaml

from csdream_cli.config import load_config, preset_names, validate
from csdream_cli.config.loader import parse_override
from csdream_cli.errors import ConfigError

PAPER_TASKS = ["walker_run", "cheetah_run", "finger_spin", "hopper_hop"]


def test_extends_merges_the_parent_preset():
    cfg = load_config("cheetah_run_gb")
    assert cfg.simulator.name == "dmc"
    assert cfg.simulator.params.task == "cheetah-run"  # from the child
    assert cfg.simulator.params.action_repeat == 2  # from dmc_base
    assert cfg.distractor.name == "kinetics" and cfg.distractor.params.grayscale is True
    assert cfg.world_model.params.s_deter == 512


def test_table_1_values_are_the_defaults():
    for task in PAPER_TASKS:
        for suffix in ("gb", "cb", "clean"):
            cfg = load_config(f"{task}_{suffix}")
            wm = cfg.world_model.params
            expected = 10.0 if (task, suffix) == ("hopper_hop", "gb") else 1.0
            assert wm.lambda_mi == expected, (task, suffix)
            assert (wm.beta_dyn_s, wm.beta_rep_s, wm.beta_dyn_c, wm.beta_rep_c) == (0.5, 0.1, 0.5, 0.1)
            assert (wm.s_stoch, wm.s_classes, wm.s_deter, wm.s_hidden) == (32, 32, 512, 512)
            assert (wm.c_stoch, wm.c_classes, wm.c_deter) == (32, 32, 512)
            assert wm.mlp_layers == 2
            assert cfg.simulator.params.action_repeat == 2
            assert cfg.train.batch_size == 16 and cfg.train.batch_length == 64
            assert cfg.train.train_ratio == 512


def test_carla_and_atari_presets_carry_their_table_1_settings():
    from csdream_cli.config import resolve_dict

    carla = resolve_dict("carla")
    assert carla["world_model"]["lambda_mi"] == 0.2 and carla["simulator"]["action_repeat"] == 4
    assert (carla["world_model"]["c_stoch"], carla["world_model"]["c_deter"]) == (16, 256)
    atari = resolve_dict("atari100k_base")
    assert atari["world_model"]["lambda_mi"] == 0.2 and atari["simulator"]["action_repeat"] == 4
    assert (atari["world_model"]["c_stoch"], atari["world_model"]["c_classes"], atari["world_model"]["c_deter"]) == (8, 8, 128)


@pytest.mark.parametrize("name", preset_names())
def test_every_shipped_preset_resolves_and_validates(name):
    try:
        cfg = load_config(name)
    except ConfigError as exc:
        # Presets for simulators that come from plugin packages say which package to install.
        assert name in ("carla", "atari100k_base") or name.startswith(("atari100k_", "bullet_")), exc
        assert "unknown simulator" in str(exc) and ("csdream-" in str(exc) or "plugin" in str(exc))
        return
    assert validate(yaml.safe_load(cfg.to_yaml())).raw == cfg.raw  # config.yaml rebuilds the same run


def test_overrides_are_dotted_and_yaml_typed():
    cfg = load_config("walker_run_gb", ["world_model.lambda_mi=0.2", "train.steps=1000", "simulator.render_quality=fast"])
    assert cfg.world_model.params.lambda_mi == 0.2
    assert cfg.train.steps == 1000 and isinstance(cfg.train.steps, int)
    assert cfg.simulator.params.render_quality == "fast"
    assert parse_override("a.b=[1, 2]") == (["a", "b"], [1, 2])
    assert parse_override("a=null") == (["a"], None)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["world_model.lamda_mi=0.2"], r"unknown config key 'world_model.lamda_mi' \(did you mean 'lambda_mi'\?\)"),
        (["trian.steps=5"], r"unknown config key 'trian' \(did you mean 'train'\?\)"),
        (["train.stepz=5"], r"unknown config key 'train.stepz' \(did you mean 'steps'\?\)"),
        (["train.steps=-5"], r"train.steps: -5 is out of range: must be >= 1"),
        (["train.steps=abc"], r"train.steps: expected an integer \(int\), got 'abc' \(str\)"),
        (["world_model.lambda_mi=-1"], r"world_model.lambda_mi: -1 is out of range: must be >= 0"),
        (["world_model.lambda_mi=lots"], r"world_model.lambda_mi: expected a number \(float\), got 'lots' \(str\)"),
        (["world_model.variant=no_md"], r"world_model.variant: 'no_md' is not one of .*\(did you mean 'no_mi'\?\)"),
        (["simulator.distractor.name=kinetcs"], r"unknown distractor 'kinetcs' \(did you mean 'kinetics'\?\)"),
        (["world_model.name=rsm"], r"unknown world model 'rsm' \(did you mean 'rssm'\?\)"),
        (["device=gpu"], r"device: 'gpu' is not a device"),
        (["train=5"], r"train: expected a mapping"),
        (["lambda"], r"--set 'lambda' is not KEY=VALUE"),
        (["train.steps.x=1"], r"'train.steps' is .*not a section"),
    ],
)
def test_every_validation_error_is_one_clear_line(overrides, message):
    with pytest.raises(ConfigError, match=message) as info:
        load_config("walker_run_gb", overrides)
    assert "\n" not in str(info.value)


def test_unknown_preset_suggests_the_closest_name():
    with pytest.raises(ConfigError, match=r"unknown preset 'waker_run_gb' \(did you mean 'walker_run_gb'\?\)"):
        load_config("waker_run_gb")
    with pytest.raises(ConfigError, match=r"config file 'nope/missing.yaml' does not exist"):
        load_config("nope/missing.yaml")


def test_yaml_syntax_error_names_line_and_column(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: dmc_base\ntrain:\n  steps: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:\d+:\d+: invalid YAML"):
        load_config(str(bad))


def test_exponent_numbers_are_floats_in_overrides_and_files_as_in_yaml_1_2(tmp_path):
    # PyYAML alone (YAML 1.1) reads 1e-3 as the string '1e-3', which validation then rejects
    assert parse_override("agent.entropy=1e-3") == (["agent", "entropy"], 0.001)
    assert parse_override("a=-2E+2") == (["a"], -200.0) and parse_override("a=1e") == (["a"], "1e")
    cfg = load_config("quickstart", ["agent.entropy=1e-3"])
    assert cfg.agent.entropy == 0.001
    mine = tmp_path / "mine.yaml"
    mine.write_text("extends: quickstart\nworld_model:\n  lr: 3e-4\n")
    assert load_config(str(mine)).world_model.params.lr == 3e-4


def test_a_user_file_can_extend_a_shipped_preset(tmp_path):
    mine = tmp_path / "mine.yaml"
    mine.write_text("extends: walker_run_clean\nworld_model:\n  lambda_mi: 3.0\n")
    cfg = load_config(str(mine))
    assert cfg.world_model.params.lambda_mi == 3.0 and cfg.simulator.params.task == "walker-run"


def test_extends_cycles_are_reported(tmp_path):
    (tmp_path / "a.yaml").write_text("extends: b\n")
    (tmp_path / "b.yaml").write_text("extends: a\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(str(tmp_path / "a.yaml"))


def test_a_set_lambda_that_no_mi_or_no_cd_ignores_is_warned_about_and_one_that_counts_is_not():
    import warnings

    from csdream_cli.config import load_config

    for variant in ("no_mi", "no_cd"):
        with pytest.warns(UserWarning, match=rf"--set world_model.lambda_mi has no effect: variant '{variant}' has no L_MI"):
            load_config("quickstart", [f"world_model.variant={variant}", "world_model.lambda_mi=5"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # csdreamer uses λ; λ = 0 is what no_mi runs with anyway
        assert load_config("quickstart", ["world_model.lambda_mi=5"]).raw["world_model"]["lambda_mi"] == 5.0
        load_config("quickstart", ["world_model.variant=no_mi", "world_model.lambda_mi=0"])
