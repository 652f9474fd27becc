"""Background sources: decoding, playback order, splits and bad input."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # must precede any dm_control import

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from csdream_cli import registry
from csdream_cli.distractors.base import BackgroundConfig, BackgroundSource
from csdream_cli.distractors.davis import DAVIS17_TRAINING_VIDEOS, DAVIS17_VALIDATION_VIDEOS, DavisConfig
from csdream_cli.distractors.davis import build as build_davis
from csdream_cli.distractors.kinetics import KineticsConfig
from csdream_cli.distractors.kinetics import build as build_kinetics
from csdream_cli.distractors.noise import NoiseConfig
from csdream_cli.distractors.noise import build as build_noise
from csdream_cli.distractors.split import split_videos
from csdream_cli.distractors.synthetic import SyntheticConfig
from csdream_cli.distractors.synthetic import build as build_synthetic
from csdream_cli.distractors.video_io import write_frame_folder
from csdream_cli.errors import ConfigError
from csdream_cli.media import write_mp4

SIZE = (24, 32)
# Fixtures hold a corrupt video on purpose; tests that are about it use pytest.warns.
pytestmark = pytest.mark.filterwarnings("ignore:skipping unreadable video:RuntimeWarning")


def constant_frames(color: tuple[int, int, int], count: int, shape=(40, 56)) -> list[np.ndarray]:
    return [np.full((*shape, 3), color, np.uint8) for _ in range(count)]


def numbered_frames(count: int, shape=(40, 56)) -> list[np.ndarray]:
    """Gray frames whose brightness says their index (20 * index + 10)."""
    return [np.full((*shape, 3), 20 * i + 10, np.uint8) for i in range(count)]


@pytest.fixture
def video_folder(tmp_path: Path) -> Path:
    """Three good mp4 videos (red, green, blue; 6, 8, 10 frames) and a corrupt one."""
    folder = tmp_path / "driving_car"
    write_mp4(constant_frames((255, 0, 0), 6), folder / "a_red.mp4")
    write_mp4(constant_frames((0, 255, 0), 8), folder / "b_green.mp4")
    (folder / "c_corrupt.mp4").write_bytes(b"this is not a video" * 50)
    write_mp4(constant_frames((0, 0, 255), 10), folder / "sub" / "d_blue.mp4")
    (folder / "notes.txt").write_text("not a video")
    return folder


def index_of(frame: np.ndarray) -> int:
    return int(round((float(frame.mean()) - 10) / 20))


# --------------------------------------------------------------------------- the registry


@pytest.mark.parametrize("name", registry.names("distractor"))
def test_every_distractor_plugin_has_a_documented_config_with_defaults(name):
    plugin = registry.get("distractor", name)
    config = plugin.config()  # every field has a default
    for field, info in plugin.config.model_fields.items():
        assert info.description, f"{name}.{field} has no description"
    assert (name == "none") != isinstance(config, BackgroundConfig)


def test_importing_plugin_modules_imports_neither_opencv_nor_dm_control():
    code = ("import sys; import csdream_cli.distractors.kinetics, csdream_cli.distractors.davis, "
            "csdream_cli.distractors.synthetic, csdream_cli.distractors.noise, csdream_cli.distractors.none, "
            "csdream_cli.simulators.dmc, csdream_cli.simulators; "
            "print([m for m in ('cv2', 'dm_control', 'mujoco') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------- kinetics


def test_kinetics_frames_are_gray_by_default(video_folder):
    source = build_kinetics(KineticsConfig(path=str(video_folder), playback="random_per_episode"),
                            size=SIZE, split="train")
    source.reset(np.random.default_rng(0))
    frame = source.frame()
    assert frame.shape == (*SIZE, 3) and frame.dtype == np.uint8
    assert np.all(frame[..., 0] == frame[..., 1]) and np.all(frame[..., 1] == frame[..., 2])
    expected = {"a_red.mp4": 76, "b_green.mp4": 150, "sub/d_blue.mp4": 29}  # ITU-R 601 luma of pure colours
    name = source.store.names[source.position()[0]]
    assert abs(int(frame[0, 0, 0]) - expected[name]) <= 4


def test_kinetics_colour_frames_are_rgb_not_bgr(video_folder):
    source = build_kinetics(KineticsConfig(path=str(video_folder), grayscale=False, max_videos=1),
                            size=SIZE, split="train")
    source.reset(np.random.default_rng(0))
    red = source.frame()[0, 0].astype(int)
    assert red[0] > 200 and red[1] < 40 and red[2] < 40


def test_corrupt_videos_are_skipped_with_a_warning_and_play_never_uses_them(video_folder):
    with pytest.warns(RuntimeWarning, match="c_corrupt.mp4"):
        source = build_kinetics(KineticsConfig(path=str(video_folder), total_frames=None), size=SIZE, split="train")
        source.reset(np.random.default_rng(1))
    assert source.run_info["videos"] == ["a_red.mp4", "b_green.mp4", "c_corrupt.mp4", "sub/d_blue.mp4"]
    clips = {source.store.names[c] for c in source._sequence[0]}
    assert clips == {"a_red.mp4", "b_green.mp4", "sub/d_blue.mp4"}
    assert len(source._sequence[0]) == 6 + 8 + 10  # total_frames: null is every frame once


def test_continuous_playback_is_one_buffer_that_plays_on_across_episodes(video_folder):
    source = build_kinetics(KineticsConfig(path=str(video_folder), total_frames=30), size=SIZE, split="train")
    rng = np.random.default_rng(3)
    source.reset(rng)
    assert len(source._sequence[0]) == 30  # DBC reads (cycling) until total_frames
    start = source._phase
    source.advance(5)
    source.reset(rng)  # a new episode does not restart the video; its first frame is the next one
    assert source._phase == (start + 6) % 30
    source.advance(30)
    assert source._phase == (start + 6) % 30  # wraps around the buffer
    source.rewind()
    source.reset(np.random.default_rng(3))
    assert source._phase == start


def test_missing_video_folder_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        build_kinetics(KineticsConfig(path=str(tmp_path / "nope")), size=SIZE, split="train")


def test_unset_video_folder_says_how_to_set_it():
    with pytest.raises(ConfigError, match=r"--set simulator\.distractor\.path=/data/kinetics/driving_car"):
        build_kinetics(KineticsConfig(), size=SIZE, split="train")


def test_folder_without_video_files_is_a_config_error(tmp_path):
    (tmp_path / "readme.txt").write_text("hello")
    with pytest.raises(ConfigError, match="no video files"):
        build_kinetics(KineticsConfig(path=str(tmp_path)), size=SIZE, split="train")


def test_folder_with_no_readable_video_is_a_config_error_naming_it(tmp_path):
    (tmp_path / "bad1.mp4").write_bytes(b"\x00" * 100)
    (tmp_path / "bad2.avi").write_bytes(b"garbage")
    with pytest.warns(RuntimeWarning), pytest.raises(ConfigError, match=f"none of the 2 video files under '{tmp_path}'"):
        build_kinetics(KineticsConfig(path=str(tmp_path)), size=SIZE, split="train")


# --------------------------------------------------------------------------- the split


def test_split_is_alphabetical_by_ratio_and_records_both_sides():
    names = [f"v{i:02d}" for i in reversed(range(10))]
    train, held_out = split_videos(names, 0.8, "train"), split_videos(names, 0.8, "eval")
    assert train.videos == [f"v{i:02d}" for i in range(8)]
    assert held_out.videos == ["v08", "v09"]
    assert train.run_info()["train_videos"] == 8 and train.run_info()["eval_videos"] == 2
    assert split_videos([f"k{i:03d}" for i in range(641)], 0.8, "train").train_count == 512  # paper: 512 : 129
    shared = split_videos(names, None, "eval")
    assert shared.videos == sorted(names) and shared.ratio is None  # DBC: train and eval share the videos


def test_eval_split_plays_only_the_held_out_videos(video_folder):
    params = KineticsConfig(path=str(video_folder), split_ratio=0.5, playback="random_per_episode")
    train = build_kinetics(params, size=SIZE, split="train")
    held_out = build_kinetics(params, size=SIZE, split="eval")
    assert train.run_info["videos"] == ["a_red.mp4", "b_green.mp4"]
    assert held_out.run_info["videos"] == ["c_corrupt.mp4", "sub/d_blue.mp4"]
    assert held_out.run_info["split"] == "eval" and held_out.run_info["split_ratio"] == 0.5
    json.dumps(held_out.run_info)


def test_a_split_of_a_single_video_is_a_config_error():
    with pytest.raises(ConfigError, match="at least 2"):
        split_videos(["only"], 0.8, "train")


# --------------------------------------------------------------------------- DAVIS


@pytest.fixture
def davis_folder(tmp_path: Path) -> Path:
    """Two DCS train videos and one val video; frames written out of name order."""
    root = tmp_path / "JPEGImages" / "480p"
    for name, count in (("bear", 5), ("boat", 4), ("camel", 3)):
        frames = numbered_frames(count)
        folder = root / name
        for index in reversed(range(count)):  # the filesystem order is not the frame order
            write_frame_folder(folder / "tmp", [frames[index]])
            (folder / "tmp" / "00000.jpg").rename(folder / f"{index:05d}.jpg")
        (folder / "tmp").rmdir()
    return root


def test_ping_pong_moves_one_frame_a_step_and_reverses_at_either_end(davis_folder):
    source = build_davis(DavisConfig(path=str(davis_folder), videos=["bear"]), size=SIZE, split="train")
    source.reset(np.random.default_rng(0))
    seen = []
    for _ in range(14):
        seen.append(index_of(source.frame()))
        assert seen[-1] == source.position()[1]  # frames are in name order
        source.advance(1)
    steps = np.diff(seen)
    assert set(np.abs(steps)) == {1}
    turns = [seen[i] for i in range(1, len(seen) - 1) if steps[i - 1] != steps[i]]
    assert set(turns) <= {0, 4} and len(turns) >= 2


def test_ping_pong_starts_at_a_random_frame_in_a_random_direction(davis_folder):
    source = build_davis(DavisConfig(path=str(davis_folder)), size=SIZE, split="train")
    starts = set()
    rng = np.random.default_rng(0)
    for _ in range(20):
        source.reset(rng)
        starts.add((source.position(), source.direction()))
    assert len({video for (video, _), _ in starts}) == 3
    assert {direction for _, direction in starts} == {-1, 1}


def test_static_davis_shows_one_frame_per_episode(davis_folder):
    source = build_davis(DavisConfig(path=str(davis_folder), dynamic=False), size=SIZE, split="train")
    source.reset(np.random.default_rng(0))
    first = source.frame().copy()
    source.advance(3)
    np.testing.assert_array_equal(source.frame(), first)


def test_davis_train_and_val_use_dcs_lists_and_skip_absent_names(davis_folder):
    assert len(DAVIS17_TRAINING_VIDEOS) == 60 and len(DAVIS17_VALIDATION_VIDEOS) == 30
    with pytest.warns(RuntimeWarning, match="58 of the 60"):
        train = build_davis(DavisConfig(path=str(davis_folder), videos="train"), size=SIZE, split="train")
    assert train.run_info["videos"] == ["bear", "boat"]
    with pytest.warns(RuntimeWarning):
        val = build_davis(DavisConfig(path=str(davis_folder), videos="val"), size=SIZE, split="train")
    assert val.run_info["videos"] == ["camel"]
    assert build_davis(DavisConfig(path=str(davis_folder)), size=SIZE, split="train").run_info["videos"] == [
        "bear", "boat", "camel"]


def test_davis_with_none_of_the_named_videos_is_a_config_error(tmp_path):
    write_frame_folder(tmp_path / "not-davis", numbered_frames(2))
    with pytest.raises(ConfigError, match="none of the 60 DAVIS videos"):
        build_davis(DavisConfig(path=str(tmp_path), videos="train"), size=SIZE, split="train")


def test_davis_frames_are_colour_by_default_and_gray_on_request(tmp_path):
    write_frame_folder(tmp_path / "red", constant_frames((230, 20, 20), 2))
    colour = build_davis(DavisConfig(path=str(tmp_path)), size=SIZE, split="train")
    colour.reset(np.random.default_rng(0))
    assert colour.frame()[0, 0, 0] > 200 and colour.frame()[0, 0, 2] < 60
    gray = build_davis(DavisConfig(path=str(tmp_path), grayscale=True), size=SIZE, split="train")
    gray.reset(np.random.default_rng(0))
    pixel = gray.frame()[0, 0]
    assert pixel[0] == pixel[1] == pixel[2] and 70 < pixel[0] < 100


# --------------------------------------------------------------------------- synthetic and noise


def frames_of(source: BackgroundSource, seed: int, count: int) -> np.ndarray:
    source.reset(np.random.default_rng(seed))
    out = []
    for _ in range(count):
        out.append(source.frame().copy())
        source.advance(1)
    return np.stack(out)


def test_synthetic_videos_are_deterministic_from_a_seed_and_labelled_synthetic():
    a = frames_of(build_synthetic(SyntheticConfig(), size=SIZE, split="train"), 0, 5)
    b = frames_of(build_synthetic(SyntheticConfig(), size=SIZE, split="train"), 0, 5)
    other = frames_of(build_synthetic(SyntheticConfig(dataset_seed=1), size=SIZE, split="train"), 0, 5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, other)
    info = build_synthetic(SyntheticConfig(), size=SIZE, split="train").run_info
    assert info["synthetic"] is True and info["kind"] == "synthetic"


def test_synthetic_motion_is_smooth_and_textured():
    clip = frames_of(build_synthetic(SyntheticConfig(), size=(48, 48), split="train"), 0, 20).astype(float)
    step_change = np.abs(np.diff(clip, axis=0)).mean()
    shuffled_change = np.abs(clip[0] - build_synthetic(SyntheticConfig(dataset_seed=5), size=(48, 48),
                                                        split="train").store.frame(0, 150).astype(float)).mean()
    assert 0 < step_change < 0.25 * shuffled_change
    assert clip[0].std() > 20  # texture, not a flat colour


def test_synthetic_contrast_scales_each_pixel_about_mid_gray():
    full = frames_of(build_synthetic(SyntheticConfig(), size=SIZE, split="train"), 0, 3).astype(float)
    half = build_synthetic(SyntheticConfig(contrast=0.5), size=SIZE, split="train")
    weak = frames_of(half, 0, 3).astype(float)
    np.testing.assert_allclose(weak, 127.5 + 0.5 * (full - 127.5), atol=1.0)
    assert weak.std() < 0.55 * full.std()
    assert half.run_info["contrast"] == 0.5
    flat = frames_of(build_synthetic(SyntheticConfig(contrast=0.0), size=SIZE, split="train"), 0, 1)
    assert np.all(flat == 128)


def test_synthetic_gray_frames_have_equal_channels():
    frame = frames_of(build_synthetic(SyntheticConfig(grayscale=True), size=SIZE, split="train"), 0, 1)[0]
    assert np.array_equal(frame[..., 0], frame[..., 2])


def test_noise_is_new_every_step_and_the_same_for_the_same_seed():
    a = frames_of(build_noise(NoiseConfig(), size=SIZE, split="train"), 7, 3)
    b = frames_of(build_noise(NoiseConfig(), size=SIZE, split="train"), 7, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], a[1])
    assert build_noise(NoiseConfig(), size=SIZE, split="train").run_info["synthetic"] is True


# --------------------------------------------------------------------------- the paper's GB selection


def test_select_keeps_the_videos_whose_file_name_matches_case_sensitively_before_the_split(video_folder):
    write_mp4(constant_frames((9, 9, 9), 6), video_folder / "sub" / "A_upper.mp4")
    write_mp4(constant_frames((9, 9, 9), 6), video_folder / "ab_second.mp4")
    source = build_kinetics(KineticsConfig(path=str(video_folder), select="a*", split_ratio=0.5), size=SIZE,
                            split="eval")
    info = source.run_info
    # 'a*' matches a_red and ab_second (the file name, not the folder 'sub'), not A_upper; then 1:1
    assert info["select"] == "a*" and info["train_videos"] == 1 and info["videos"] == ["ab_second.mp4"]
    assert info["video_bytes"] == {"ab_second.mp4": (video_folder / "ab_second.mp4").stat().st_size}
    json.dumps(info)


def test_max_videos_after_select_uses_the_first_names_and_says_when_there_are_fewer(video_folder):
    write_mp4(constant_frames((9, 9, 9), 6), video_folder / "A_one.mp4")
    write_mp4(constant_frames((9, 9, 9), 6), video_folder / "A_two.mp4")
    params = KineticsConfig(path=str(video_folder), select="A*", max_videos=16)
    with pytest.warns(RuntimeWarning, match="max_videos is 16, but the train split has only 2 video"):
        source = build_kinetics(params, size=SIZE, split="train")
    assert source.run_info["videos"] == ["A_one.mp4", "A_two.mp4"]
    first = build_kinetics(params.model_copy(update={"max_videos": 1}), size=SIZE, split="train")
    assert first.run_info["videos"] == ["A_one.mp4"]


def test_a_select_pattern_that_matches_nothing_is_one_config_error_naming_it(video_folder):
    with pytest.raises(ConfigError, match=r"matches simulator.distractor.select 'A\*' \(4 video files there"):
        build_kinetics(KineticsConfig(path=str(video_folder), select="A*"), size=SIZE, split="train")


def test_the_gb_presets_use_the_papers_16_a_videos_and_the_split_presets_every_video_80_20():
    from csdream_cli.config import load_config

    for task in ("walker_run", "cheetah_run", "finger_spin", "hopper_hop"):
        main = load_config(f"{task}_gb").distractor.params
        assert (main.select, main.max_videos, main.split_ratio) == ("A*", 16, None)
        split = load_config(f"{task}_gb_split").distractor.params
        assert (split.select, split.max_videos, split.split_ratio) == (None, None, 0.8)
