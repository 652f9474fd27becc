"""Putting a background frame behind the agent: masks and compositors (vectorised NumPy).

Mask compositors work on the rendered frame at output resolution:

* :func:`segmentation_mask`: exact; background = pixels showing nothing (the skybox) or one of
  the background geoms (the arena's floor/ground/wall planes; see :func:`background_geoms`).
  Some cameras (reacher, point_mass: top-down) see no sky at all, so the floor must count.
* :func:`color_threshold_mask`: DBC/TIA's ``(B > G) & (B > R)`` (``inclusive=False``) or Denoised
  MDP's ``(B >= G) & (B >= R)`` (``inclusive=True``): it works because DMC's sky and checker floor
  are blue-dominant and the bodies are not; shading and reflections make it approximate.

The ``skybox`` compositor instead writes the frame into the skybox texture before rendering
(:class:`~csdream_cli.simulators.rendering.SkyboxTexture`), so MuJoCo itself draws it behind
the agent.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

#: Names of geoms that are part of the arena even when they are not planes.
BACKGROUND_GEOM_WORDS: tuple[str, ...] = ("floor", "ground")
_PLANE, _HFIELD = 0, 1  # mjtGeom values of mjGEOM_PLANE and mjGEOM_HFIELD


def background_geoms(geom_types: Sequence[int], geom_names: Sequence[str | None]) -> np.ndarray:
    """Which model geoms are background: planes and height fields (floor, ground, arena walls)
    and any geom whose name contains 'floor' or 'ground'. Returns a bool array of length ngeom."""
    types = np.asarray(geom_types, np.int64)
    named = np.array([any(w in (name or "").lower() for w in BACKGROUND_GEOM_WORDS) for name in geom_names], bool)
    return (types == _PLANE) | (types == _HFIELD) | named.reshape(types.shape)


def segmentation_mask(geom_ids: np.ndarray, is_background_geom: np.ndarray) -> np.ndarray:
    """Background pixels of a geom-id map (``-1``: nothing/skybox, ``-2``: non-geom object).

    ``is_background_geom`` is the bool array of :func:`background_geoms`.
    """
    lookup = np.concatenate([[False, True], np.asarray(is_background_geom, bool)])  # ids -2, -1, 0, 1, ...
    return lookup[geom_ids + 2]


def color_threshold_mask(rgb: np.ndarray, inclusive: bool = False) -> np.ndarray:
    """DBC's ``(B > G) & (B > R)`` mask of an RGB frame, or Denoised MDP's ``>=`` if ``inclusive``."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    if inclusive:
        return (b >= g) & (b >= r)
    return (b > g) & (b > r)


def replace_background(rgb: np.ndarray, background: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """A new frame: ``background`` where ``mask`` is true, ``rgb`` elsewhere (all ``uint8``)."""
    return np.where(mask[..., None], background, rgb)


class Compositor(ABC):
    """How one simulator puts background frames into its observations."""

    #: the config name of this compositor
    name: str
    #: whether :meth:`compose` needs the geom-id map of the rendered frame
    needs_segmentation: bool = False

    def before_render(self, background: np.ndarray) -> None:  # noqa: B027  (a hook: most compositors need none)
        """Called with the current background frame before the scene is rendered."""

    @abstractmethod
    def compose(self, rgb: np.ndarray, background: np.ndarray, geom_ids: np.ndarray | None) -> np.ndarray:
        """The observation: the rendered ``rgb`` with ``background`` composited in."""


class SegmentationCompositor(Compositor):
    """Replace the pixels of the skybox and of the background geoms (exact)."""

    name = "segmentation"
    needs_segmentation = True

    def __init__(self, is_background_geom: np.ndarray) -> None:
        self.is_background_geom = np.asarray(is_background_geom, bool)

    def compose(self, rgb: np.ndarray, background: np.ndarray, geom_ids: np.ndarray | None) -> np.ndarray:
        if geom_ids is None:
            raise ValueError("the segmentation compositor needs the geom-id map of the frame")
        return replace_background(rgb, background, segmentation_mask(geom_ids, self.is_background_geom))


class ColorThresholdCompositor(Compositor):
    """Replace blue-dominant pixels (DBC/TIA; ``inclusive`` for Denoised MDP's ``>=``)."""

    def __init__(self, inclusive: bool = False) -> None:
        self.inclusive = inclusive
        self.name = "color_threshold_ge" if inclusive else "color_threshold"

    def compose(self, rgb: np.ndarray, background: np.ndarray, geom_ids: np.ndarray | None) -> np.ndarray:
        return replace_background(rgb, background, color_threshold_mask(rgb, self.inclusive))


class SkyboxCompositor(Compositor):
    """Write the frame into the skybox texture before rendering; the render is the observation."""

    name = "skybox"

    def __init__(self, texture: object, renderer: object) -> None:
        self.texture = texture  # a rendering.SkyboxTexture
        self.renderer = renderer  # the rendering.SceneRenderer that draws it

    def before_render(self, background: np.ndarray) -> None:
        self.texture.write(background, self.renderer)  # type: ignore[attr-defined]

    def compose(self, rgb: np.ndarray, background: np.ndarray, geom_ids: np.ndarray | None) -> np.ndarray:
        return rgb
