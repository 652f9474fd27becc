"""Compositing puts the video where the background is and nowhere else."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # must precede any dm_control import

from pathlib import Path

import numpy as np
import pytest

from csdream_cli.distractors.video_io import write_frame_folder
from csdream_cli.simulators import build_simulator
from csdream_cli.simulators.compositing import (
    background_geoms,
    color_threshold_mask,
    replace_background,
    segmentation_mask,
)

MAGENTA = (255, 0, 255)
SIZE = 48
PAPER_TASKS = ["walker-run", "cheetah-run", "finger-spin", "hopper-hop"]
TOP_DOWN_TASK = "reacher-easy"


@pytest.fixture(scope="module")
def magenta_davis(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A DAVIS-layout folder with one constant-magenta video."""
    root = tmp_path_factory.mktemp("davis")
    write_frame_folder(root / "magenta", [np.full((60, 80, 3), MAGENTA, np.uint8)] * 3)
    return root


def dm_control_background(env) -> np.ndarray:
    """Background pixels by dm_control's own segmentation render: nothing drawn, or an arena geom."""
    seg = env.physics.render(SIZE, SIZE, camera_id=env.camera_id, segmentation=True)
    ids, kinds = seg[..., 0], seg[..., 1]
    is_geom = kinds == 5  # mjOBJ_GEOM
    return (ids == -1) | (is_geom & env.background_geoms[np.where(is_geom, ids, 0)])


# --------------------------------------------------------------------------- pure NumPy


def test_color_threshold_is_dbc_strict_and_denoised_mdp_inclusive():
    pixels = np.array([[[10, 20, 30], [30, 20, 30], [30, 30, 30], [200, 100, 50]]], np.uint8)
    assert color_threshold_mask(pixels).tolist() == [[True, False, False, False]]
    assert color_threshold_mask(pixels, inclusive=True).tolist() == [[True, True, True, False]]


def test_segmentation_mask_counts_sky_and_background_geoms_only():
    ids = np.array([[-1, -2, 0, 1, 2]])
    is_background = np.array([True, False, False])  # geom 0 is the floor
    assert segmentation_mask(ids, is_background).tolist() == [[True, False, True, False, False]]


def test_background_geoms_are_planes_height_fields_and_floor_names():
    types = [0, 3, 1, 6, 5]  # plane, capsule, hfield, box, cylinder
    names = ["ground", "torso", "terrain", "floor_tile", None]
    assert background_geoms(types, names).tolist() == [True, False, True, True, False]


def test_replace_background_takes_masked_pixels_from_the_frame_and_broadcasts_gray():
    rgb = np.zeros((2, 2, 3), np.uint8)
    gray = np.broadcast_to(np.full((2, 2, 1), 7, np.uint8), (2, 2, 3))
    mask = np.array([[True, False], [False, True]])
    out = replace_background(rgb, gray, mask)
    assert out.dtype == np.uint8 and out.shape == (2, 2, 3)
    assert out[..., 0].tolist() == [[7, 0], [0, 7]]


# --------------------------------------------------------------------------- rendered tasks


@pytest.mark.parametrize("task", [*PAPER_TASKS, TOP_DOWN_TASK])
def test_background_pixels_come_from_the_video_and_agent_pixels_do_not(task, magenta_davis):
    env = build_simulator("dmc", {"task": task, "image_size": SIZE, "render_quality": "fast"},
                          "davis", {"path": str(magenta_davis), "compositor": "segmentation"}, seed=1)
    try:
        env.reset(seed=1)
        for _ in range(3):
            obs, *_ = env.step(env.action_space.sample() * 0)
        frame = env.background.frame()
        clean, geom_ids = env.renderer.render(segmentation=True)
        background = dm_control_background(env)
        agent = ~background
        assert np.abs(frame.astype(int) - MAGENTA).max() <= 3  # the video is magenta
        assert background.sum() > 0.2 * SIZE * SIZE, "the floor and sky should be visible"
        assert agent.sum() > 10, "the agent should be visible"
        np.testing.assert_array_equal(obs[background], frame[background])
        np.testing.assert_array_equal(obs[agent], clean[agent])
        assert np.abs(obs[agent].astype(int) - MAGENTA).max(axis=-1).min() > 30, "no agent pixel is magenta"
        # our segmentation decoding agrees with dm_control's
        seg = env.physics.render(SIZE, SIZE, camera_id=env.camera_id, segmentation=True)
        expected = np.where(seg[..., 1] == 5, seg[..., 0], np.where(seg[..., 0] == -1, -1, -2))
        np.testing.assert_array_equal(geom_ids, expected)
    finally:
        env.close()


def test_the_top_down_floor_counts_as_background_though_no_sky_is_seen(magenta_davis):
    env = build_simulator("dmc", {"task": TOP_DOWN_TASK, "image_size": SIZE, "render_quality": "fast"},
                          "davis", {"path": str(magenta_davis)}, seed=0)
    try:
        obs, _ = env.reset(seed=0)
        _, geom_ids = env.renderer.render(segmentation=True)
        assert not np.any(geom_ids == -1), "the reacher camera sees no sky"
        magenta = np.all(np.abs(obs.astype(int) - MAGENTA) <= 3, axis=-1)
        assert magenta.mean() > 0.8
        assert env.run_info["background_geoms"][0] == "ground"
    finally:
        env.close()


def test_faithful_segmentation_keeps_the_stock_agent_pixels(magenta_davis):
    clean_env = build_simulator("dmc", {"task": "walker-run", "image_size": SIZE}, seed=3)
    env = build_simulator("dmc", {"task": "walker-run", "image_size": SIZE},
                          "davis", {"path": str(magenta_davis)}, seed=3)
    try:
        clean, _ = clean_env.reset(seed=3)
        obs, _ = env.reset(seed=3)
        agent = ~dm_control_background(env)
        np.testing.assert_array_equal(obs[agent], clean[agent])
        assert not np.array_equal(obs, clean)
    finally:
        env.close()
        clean_env.close()


@pytest.mark.parametrize("compositor", ["color_threshold", "color_threshold_ge"])
def test_color_threshold_compositor_replaces_blue_dominant_pixels(compositor, magenta_davis):
    env = build_simulator("dmc", {"task": "cheetah-run", "image_size": SIZE, "render_quality": "fast"},
                          "davis", {"path": str(magenta_davis), "compositor": compositor}, seed=0)
    try:
        obs, _ = env.reset(seed=0)
        clean, _ = env.renderer.render()
        mask = color_threshold_mask(clean, inclusive=compositor.endswith("_ge"))
        assert 0.3 < mask.mean() < 0.99
        np.testing.assert_array_equal(obs, np.where(mask[..., None], env.background.frame(), clean))
        assert env.run_info["compositor"] == compositor
    finally:
        env.close()


def test_skybox_compositor_draws_the_video_in_the_sky_behind_the_agent(magenta_davis):
    clean_env = build_simulator("dmc", {"task": "walker-run", "image_size": SIZE, "render_quality": "fast"}, seed=2)
    env = build_simulator("dmc", {"task": "walker-run", "image_size": SIZE, "render_quality": "fast"},
                          "davis", {"path": str(magenta_davis), "compositor": "skybox"}, seed=2)
    try:
        clean, _ = clean_env.reset(seed=2)
        obs, _ = env.reset(seed=2)
        _, geom_ids = env.renderer.render(segmentation=True)
        sky, agent = geom_ids == -1, ~env.background_geoms[np.maximum(geom_ids, 0)] & (geom_ids != -1)
        assert sky.sum() > 100 and agent.sum() > 10
        assert np.abs(obs[sky].astype(int) - MAGENTA).max() <= 3
        np.testing.assert_array_equal(obs[agent], clean[agent])
        info = env.run_info
        assert info["compositor"] == "skybox" and info["ground_plane_alpha"] == 1.0  # DCS: walker floor opaque
        assert info["skybox_face_size"] == 2 * SIZE
    finally:
        env.close()
        clean_env.close()


def test_skybox_ground_plane_alpha_follows_dcs_per_domain(magenta_davis):
    env = build_simulator("dmc", {"task": "reacher-easy", "image_size": 32, "render_quality": "fast"},
                          "davis", {"path": str(magenta_davis), "compositor": "skybox"})
    try:
        obs, _ = env.reset(seed=0)
        assert env.run_info["ground_plane_alpha"] == 0.0  # the reacher floor is see-through
        magenta = np.all(np.abs(obs.astype(int) - MAGENTA) <= 3, axis=-1)
        assert magenta.mean() > 0.5
    finally:
        env.close()
