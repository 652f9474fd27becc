"""eval, probe, visualize and ablate on real (tiny) training runs, checking the numbers they write."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

TINY = str(Path(__file__).parent / "fixtures" / "tiny.yaml")


def _csdream(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["csdream", *args], capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"csdream {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "tiny"
    _csdream("train", "--preset", TINY, "--run-dir", str(run), "--steps", "400", "--no-progress")
    return run


def test_training_wrote_checkpoints_replay_and_falling_world_model_loss(tiny_run):
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    losses = [r["wm/loss"] for r in rows if "wm/loss" in r]
    assert len(losses) >= 2 and losses[-1] < losses[0]
    assert "wm/mi_upper_bound" in rows[-1]
    assert sorted(p.name for p in (tiny_run / "checkpoints").iterdir())[-1] == "ckpt_0000000400.pt"
    assert len(list((tiny_run / "replay").glob("ep_*.npz"))) == 4  # 100-step episodes
    assert json.loads((tiny_run / "run.json").read_text())["status"] == "finished"


def test_eval_writes_mean_and_std_of_the_episode_returns(tiny_run):
    proc = _csdream("eval", str(tiny_run), "--episodes", "2", "--video")
    result = json.loads((tiny_run / "eval" / "400.json").read_text())
    assert len(result["returns"]) == 2 and result["policy"] == "sample"  # the run's train.eval_policy
    assert result["return_mean"] == pytest.approx(np.mean(result["returns"]))
    assert result["return_std"] == pytest.approx(np.std(result["returns"]))
    assert (tiny_run / "eval" / "400.mp4").stat().st_size > 1000
    assert "±" in proc.stdout


def test_eval_policy_mode_is_recorded_and_the_same_seed_gives_the_same_returns(tiny_run):
    results = []
    _csdream("eval", str(tiny_run), "--episodes", "1")  # the run's own policy (sample): eval/400.json
    default = (tiny_run / "eval" / "400.json").read_bytes()
    for _ in range(2):
        proc = _csdream("eval", str(tiny_run), "--episodes", "1", "--policy", "mode")
        results.append(json.loads((tiny_run / "eval" / "400-mode.json").read_text()))
        assert "mode" in proc.stdout
    assert [r["policy"] for r in results] == ["mode", "mode"] and results[0]["returns"] == results[1]["returns"]
    # the run's own (sampled) evaluation of the same checkpoint is not overwritten
    assert (tiny_run / "eval" / "400.json").read_bytes() == default
    bad = _csdream("eval", str(tiny_run), "--policy", "mod", check=False)
    assert bad.returncode == 2 and "did you mean 'mode'" in bad.stderr and "Traceback" not in bad.stderr


def test_each_way_of_evaluating_a_checkpoint_has_its_own_result_file():
    from csdream_cli.cli.evaluate import result_stem

    names = {result_stem(400, policy, "sample", split) for policy in ("sample", "mode") for split in ("train", "eval")}
    assert names == {"400", "400-mode", "400-eval-split", "400-mode-eval-split"}
    assert result_stem(400, "mode", "mode", "train") == "400"  # a run that evaluates with the mode


def test_training_episodes_are_saved_with_the_true_state(tiny_run):
    from csdream_cli.training.replay import Replay

    for path in Replay.episode_files(tiny_run / "replay"):
        episode = Replay.read_episode(path)
        assert episode["true_state"].shape == (len(episode["reward"]), 4)  # cartpole: 2 qpos + 2 qvel
        assert list(episode["true_state_names"]) == ["qpos/slider", "qpos/hinge_1", "qvel/slider", "qvel/hinge_1"]


def test_probe_on_another_runs_last_training_episodes(tiny_run, tmp_path):
    proc = _csdream("probe", str(tiny_run), "--data", str(tiny_run), "--last", "2", "--k", "3")
    result = json.loads((tiny_run / "probe" / "r2_400.json").read_text())
    assert result["data"] == {"source": "replay", "run": str(tiny_run), "last": 2} and result["episodes"] == 2
    by_state = result["results"][0]["s_r2_by_state"]  # the R² of each true-state variable, by name
    assert set(by_state) <= {"qpos/slider", "qpos/hinge_1", "qvel/slider", "qvel/hinge_1"} and by_state
    assert result["results"][0]["s_r2"] == pytest.approx(np.mean(list(by_state.values())))
    assert "last 2 training episodes" in proc.stdout
    missing = _csdream("probe", str(tiny_run), "--data", str(tmp_path), "--episodes-from", "replay", check=False)
    assert missing.returncode != 0 and "Traceback" not in missing.stderr


def test_eval_on_held_out_videos_needs_a_split(tiny_run):
    proc = _csdream("eval", str(tiny_run), "--distractor-split", "eval", check=False)
    assert proc.returncode == 2 and "no train/eval split" in proc.stderr and "Traceback" not in proc.stderr


def test_probe_reports_r2_from_s_and_c_for_every_checkpoint_on_one_fixed_data_set(tiny_run):
    _csdream("probe", str(tiny_run), "--k", "3", "--all-checkpoints", "--last", "3")
    curve = json.loads((tiny_run / "probe" / "r2_curve.json").read_text())
    steps = [r["step"] for r in curve["results"]]
    assert steps == sorted(steps) and len(steps) >= 2
    for row in curve["results"]:
        assert -10 < row["s_r2"] <= 1 and -10 < row["c_r2"] <= 1
    assert curve["data"]["source"] == "replay" and curve["episodes"] == 3  # the default with --all-checkpoints
    assert (tiny_run / "probe" / "r2_curve.png").stat().st_size > 5000


def test_probe_rollout_mode_collects_episodes_of_the_checkpoints_policy(tiny_run):
    _csdream("probe", str(tiny_run), "--episodes", "3", "--k", "3", "--episodes-from", "rollout")
    result = json.loads((tiny_run / "probe" / "r2_400.json").read_text())
    assert result["data"]["source"] == "rollout" and result["episodes"] == 3
    assert (tiny_run / "probe" / "episodes.npz").is_file()


def test_visualize_rows_from_s_only_and_c_only_differ_from_the_joint_reconstruction(tiny_run):
    import cv2

    _csdream("visualize", str(tiny_run), "--length", "20", "--timesteps", "0,5,10,15")
    meta = json.loads((tiny_run / "visualize" / "400.json").read_text())
    assert meta["rows"][0] == "ground truth" and len(meta["rows"]) == 5
    image = cv2.imread(str(tiny_run / "visualize" / "400.png")).astype(int)
    grid = image[meta["label_margin"]["top"]:, meta["label_margin"]["left"]:]  # past the row and column labels
    assert (image[:, : meta["label_margin"]["left"]] < 128).any()  # the row labels are drawn
    side = 16 * 2  # 16x16 frames drawn at scale 2 with 2 pixels of padding (media.image_grid)
    rows = [grid[2 + i * (side + 2): 2 + i * (side + 2) + side] for i in range(5)]
    truth, joint, c_only, s_only, imagined = rows
    assert np.abs(c_only - joint).mean() > 0.5 and np.abs(s_only - joint).mean() > 0.5
    assert np.abs(truth - joint).mean() > 0
    assert (tiny_run / "visualize" / "400.mp4").stat().st_size > 1000


def test_analysis_commands_on_a_folder_that_is_not_a_run(tmp_path):
    for command in ("eval", "probe", "visualize"):
        proc = _csdream(command, str(tmp_path), check=False)
        assert proc.returncode == 2 and "not a csdream run" in proc.stderr and "Traceback" not in proc.stderr


def test_ablate_runs_a_two_run_sweep_and_reports_it(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["ablate", "--preset", TINY, "--variants", "csdreamer,dreamer", "--seeds", "0", "--steps", "200",
            "--jobs", "2", "--out", str(sweep)]
    _csdream(*args)
    summary = json.loads((sweep / "report" / "summary.json").read_text())
    variants = sorted(group["variant"] for group in summary["groups"])
    assert variants == ["csdreamer", "dreamer"]
    assert {group["eval_policy"] for group in summary["groups"]} == {"sample"}  # how the returns were evaluated
    assert (sweep / "report" / "learning_curves.png").stat().st_size > 5000
    again = _csdream(*args)  # finished runs are skipped, not re-run
    assert "2 finished, 0 to resume, 0 new" in again.stdout
