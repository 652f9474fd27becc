"""Seeds are derived by name in one place (csdream_cli.seeding), and the commands that run on a
finished run keep the simulator seeds they always had, so earlier results reproduce."""

from __future__ import annotations

from csdream_cli import seeding


def test_eval_probe_and_visualize_simulators_keep_their_seeds_apart_from_training():
    seeds = {command: seeding.command_simulator_seed(5, command) for command in ("eval", "probe", "visualize")}
    assert seeds == {"eval": 6, "probe": 12, "visualize": 16}  # what `seed + 1/7/11` gave before
    assert 5 not in seeds.values()  # the training simulator's seed is the run's seed itself


def test_named_streams_and_episode_seeds_are_reproducible_and_distinct():
    assert seeding.stream(0, "explore").integers(1 << 30) == seeding.stream(0, "explore").integers(1 << 30)
    assert seeding.stream(0, "explore").integers(1 << 30) != seeding.stream(0, "sampler").integers(1 << 30)
    assert seeding.episode_seed(0, "train", 3) == seeding.episode_seed(0, "train", 3)
    assert len({seeding.episode_seed(0, split, i) for split in ("train", "eval", "random") for i in range(5)}) == 15
