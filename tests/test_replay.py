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


def _fill_with_states(replay: Replay, lengths: list[int]) -> None:
    step = 0
    for ep, length in enumerate(lengths):
        for t in range(length):
            image = np.full((4, 4, 3), (ep * 10 + t) % 256, np.uint8)
            state = np.array([ep, t, ep * t], np.float32)
            replay.add(image, np.full(2, t, np.float32), float(t), t == 0, False, state)
        step += length
        replay.finish_episode(step)


def test_the_true_state_round_trips_through_saved_episodes_and_never_enters_a_batch(tmp_path):
    replay = Replay(100, (4, 4, 3), 2, tmp_path, true_state_names=["episode", "t", "product"])
    _fill_with_states(replay, [5, 7])
    saved = Replay.read_episode(Replay.episode_files(tmp_path)[1])
    np.testing.assert_array_equal(saved["true_state"], [[1, t, t] for t in range(7)])
    assert list(saved["true_state_names"]) == ["episode", "t", "product"]
    again = Replay(100, (4, 4, 3), 2, tmp_path)
    again.load()
    np.testing.assert_array_equal(again.true_state[:12], replay.true_state[:12])
    assert again.true_state_names == ["episode", "t", "product"]
    assert "true_state" not in again.sample(2, 3, np.random.default_rng(0))


def test_a_simulator_without_a_true_state_stores_none():
    replay = Replay(50, (4, 4, 3), 2)
    _fill(replay, [5])
    assert replay.true_state is None


def test_probe_data_from_replay_is_exactly_the_last_episodes(tmp_path):
    from csdream_cli.analysis.probe import ProbeData
    from csdream_cli.errors import CsdreamError

    replay = Replay(100, (4, 4, 3), 2, tmp_path, true_state_names=["episode", "t", "product"])
    _fill_with_states(replay, [6, 5, 8, 7])
    data = ProbeData.from_replay(tmp_path, last=2)
    files = Replay.episode_files(tmp_path)[-2:]
    episodes = [Replay.read_episode(f) for f in files]
    assert data.image.shape[:2] == (2, 7)  # cut to the shorter of the two
    for i, episode in enumerate(episodes):
        np.testing.assert_array_equal(data.image[i], episode["image"][:7])
        np.testing.assert_array_equal(data.true_state[i], episode["true_state"][:7])
        np.testing.assert_array_equal(data.action[i], episode["action"][:7])
    assert data.state_names == ["episode", "t", "product"]
    old = tmp_path / "old"
    _fill(Replay(50, (4, 4, 3), 2, old), [5])
    with pytest.raises(CsdreamError, match="true state"):
        ProbeData.from_replay(old, last=20)
