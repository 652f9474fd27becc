"""The 26 games of the Atari 100K benchmark (Kaiser et al. 2020; the paper's Appendix E.2).

Names are ale-py's ROM ids (``ale_py.roms.get_rom_path(name)``), which are also the game part
of the ``atari100k_<game>`` presets.
"""

from __future__ import annotations

ATARI100K_GAMES: tuple[str, ...] = (
    "alien",
    "amidar",
    "assault",
    "asterix",
    "bank_heist",
    "battle_zone",
    "boxing",
    "breakout",
    "chopper_command",
    "crazy_climber",
    "demon_attack",
    "freeway",
    "frostbite",
    "gopher",
    "hero",
    "jamesbond",
    "kangaroo",
    "krull",
    "kung_fu_master",
    "ms_pacman",
    "pong",
    "private_eye",
    "qbert",
    "road_runner",
    "seaquest",
    "up_n_down",
)

#: Console RAM size of the Atari 2600 in bytes: the length of the true state.
RAM_BYTES = 128

#: Emulator frames of the standard episode limit (30 minutes at 60 Hz; Machado et al. 2018).
MAX_EPISODE_FRAMES = 108_000


def ram_names() -> list[str]:
    """``ram_000`` ... ``ram_127``: one name per byte of the console RAM."""
    return [f"ram_{i:03d}" for i in range(RAM_BYTES)]
