"""Replay: uint8 frames, episode-level eviction, episodes on disk the moment they finish."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from csdream_cli.training.replay import Replay


def _fill(replay: Replay, lengths: list[int], env_step0: int = 0) -> list[int]:
    """Add episodes whose frames carry (episode, t) so windows can be checked."""
    step = env_step0
    for ep, length in enumerate(lengths):
        for t in range(length):
            image = np.full((4, 4, 3), (ep * 10 + t) % 256, np.uint8)
            replay.add(image, np.full(2, t, np.float32), float(t), t == 0, t == length - 1)
        step += length
        replay.finish_episode(step)
    return lengths


def test_finished_episodes_are_saved_compressed_and_reload_identically(tmp_path):
    replay = Replay(100, (4, 4, 3), 2, tmp_path)
    _fill(replay, [5, 7])
    files = Replay.episode_files(tmp_path)
    assert [f.name for f in files] == ["ep_000000_0000000005_00005.npz", "ep_000001_0000000012_00007.npz"]
    again = Replay(100, (4, 4, 3), 2, tmp_path)
    assert again.load() == 2 and len(again) == 12
    for key in ("image", "action", "reward", "is_first", "is_terminal"):
        np.testing.assert_array_equal(getattr(again, key)[:12], getattr(replay, key)[:12])
    assert again.saved_episodes == 2  # the next episode gets index 2, never overwriting one


def test_frames_stay_uint8_and_batches_have_the_requested_shape():
    replay = Replay(50, (4, 4, 3), 2)
    _fill(replay, [20, 20])
    batch = replay.sample(3, 8, np.random.default_rng(0))
    assert batch["image"].dtype == np.uint8 and batch["image"].shape == (3, 8, 4, 4, 3)
    assert batch["action"].shape == (3, 8, 2) and batch["reward"].shape == (3, 8)
    assert batch["is_first"][:, 0].all()


def test_sampled_windows_are_consecutive_steps():
    replay = Replay(64, (4, 4, 3), 2)
    _fill(replay, [30, 30])
    batch = replay.sample(16, 10, np.random.default_rng(1))
    t = batch["action"][..., 0]
    diffs = np.diff(t, axis=1)
    # inside an episode t grows by one; across a boundary it restarts at 0 with is_first set
    assert np.all((diffs == 1) | ((t[:, 1:] == 0) & batch["is_first"][:, 1:]))


def test_when_full_the_oldest_whole_episodes_are_evicted():
    replay = Replay(25, (4, 4, 3), 2)
    _fill(replay, [10, 10, 10])
    assert len(replay) == 20  # the first episode went entirely, not a partial slice of it
    batch = replay.sample(64, 5, np.random.default_rng(2))
    episodes = batch["image"][:, :, 0, 0, 0] // 10
    assert episodes.min() >= 1


def test_memmap_option_stores_frames_on_disk(tmp_path):
    replay = Replay(30, (4, 4, 3), 2, memmap_path=tmp_path / "image.npy")
    _fill(replay, [10])
    assert isinstance(replay.image, np.memmap)
    assert (tmp_path / "image.npy").stat().st_size >= 30 * 4 * 4 * 3


def test_sampling_too_early_is_an_error():
    replay = Replay(30, (4, 4, 3), 2)
    _fill(replay, [3])
    with pytest.raises(ValueError, match="fewer than one sequence"):
        replay.sample(1, 8, np.random.default_rng(0))


def test_an_episode_must_start_with_is_first():
    replay = Replay(30, (4, 4, 3), 2)
    with pytest.raises(ValueError, match="is_first"):
        replay.add(np.zeros((4, 4, 3), np.uint8), np.zeros(2, np.float32), 0.0, False, False)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads RssAnon from /proc")
def test_an_empty_ring_costs_no_memory_until_frames_are_written():
    from csdream_cli.bench_data import current_memory_gib

    before = current_memory_gib()["anon"]
    replay = Replay(200_000, (64, 64, 3), 6)  # 2.46 GB of frames reserved
    reserved = current_memory_gib()["anon"] - before
    assert replay.image.nbytes == 200_000 * 64 * 64 * 3 and reserved < 0.05
    replay.image[:10_000] = 1  # 123 MB written
    written = current_memory_gib()["anon"] - before
    assert 0.10 < written < 0.20
