"""MuJoCo rendering for the DMC simulator: a reusable renderer and the skybox texture.

:class:`SceneRenderer` keeps one ``MjvScene``/camera per environment and renders with the
physics' own GL and MuJoCo contexts (so a texture uploaded there is the one drawn). One scene
update serves both passes of a step: the RGB pass and, when asked, the segmentation pass that
labels every pixel with the model geom it shows (``-1``: nothing, i.e. the skybox).

``render_quality``:

* ``faithful``: the stock suite, pixel for pixel what ``physics.render`` draws (4x multisampling,
  shadows, floor reflections, skybox);
* ``fast``: no multisampling, shadows or reflections and coarser capsule/sphere tessellation,
  several times faster on software GL; the skybox is not drawn when every sky pixel is replaced
  anyway (segmentation compositing), which changes nothing in the observation.

This module imports ``mujoco`` at import time; import it only after
:func:`csdream_cli.simulators.gl.configure_mujoco_gl`.
"""

from __future__ import annotations

from typing import Any, Literal

import mujoco
import numpy as np

from ..errors import ConfigError
from .gl import rendering_error

RenderQuality = Literal["faithful", "fast"]

#: Tessellation of capsules/spheres/cylinders under ``render_quality: fast`` (stock: 28 x 16).
FAST_SLICES, FAST_STACKS = 12, 8


def apply_fast_quality(model: Any) -> None:
    """Model settings of ``render_quality: fast``; must precede the physics' GL contexts."""
    quality = model.vis.quality
    quality.offsamples = 0
    quality.numslices = min(int(quality.numslices), FAST_SLICES)
    quality.numstacks = min(int(quality.numstacks), FAST_STACKS)
    model.mat_reflectance[:] = 0.0


class SceneRenderer:
    """Renders one camera of a dm_control ``Physics`` into RGB frames and geom-id maps."""

    def __init__(
        self,
        physics: Any,
        *,
        height: int,
        width: int,
        camera_id: int,
        quality: RenderQuality = "faithful",
        draw_skybox: bool = True,
        backend: str = "egl",
    ) -> None:
        model = physics.model
        offwidth, offheight = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if width > offwidth or height > offheight:
            raise ConfigError(f"image {height}x{width} exceeds the model's offscreen buffer {offheight}x{offwidth}")
        if not -1 <= camera_id < model.ncam:
            raise ConfigError(
                f"simulator.camera={camera_id} does not exist: this model has cameras 0..{model.ncam - 1} (or -1, free)"
            )
        if quality == "fast":
            apply_fast_quality(model)
        self._physics = physics
        try:
            self._contexts = physics.contexts
        except Exception as exc:  # GL errors come in many types
            raise rendering_error(backend, exc) from exc
        self._model, self._data = model.ptr, physics.data.ptr
        max_geom = 2000 + 2 * (model.ngeom + model.nsite + model.njnt + model.ntendon + model.nbody)
        self.scene = mujoco.MjvScene(self._model, maxgeom=max_geom)
        self._option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()
        self._camera = mujoco.MjvCamera()
        if camera_id == -1:
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
            mujoco.mjv_defaultFreeCamera(self._model, self._camera)
        else:
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._camera.fixedcamid = camera_id
        flags = self.scene.flags
        if quality == "fast":
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(draw_skybox)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._seg = np.empty((height, width, 3), np.uint8)
        self.height, self.width, self.camera_id, self.quality = height, width, camera_id, quality
        self._call(lambda: mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._contexts.mujoco.ptr))

    def _call(self, fn: Any) -> Any:
        with self._contexts.gl.make_current() as ctx:
            return ctx.call(fn)

    def _draw(self, segmentation: bool) -> None:
        context = self._contexts.mujoco.ptr
        mujoco.mjr_render(self._rect, self.scene, context)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, context)
        if segmentation:
            flags = self.scene.flags
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
            flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
            try:
                mujoco.mjr_render(self._rect, self.scene, context)
                mujoco.mjr_readPixels(self._seg, None, self._rect, context)
            finally:
                flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
                flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0

    def render(self, segmentation: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """A fresh RGB frame ``(H, W, 3) uint8`` and, if asked, its geom-id map ``(H, W) int32``.

        In the id map, ``-1`` is nothing (the skybox), ``-2`` an object that is not a model geom
        (a skin, a flex, a decoration), anything else the index of the model geom drawn there.
        """
        mujoco.mjv_updateScene(self._model, self._data, self._option, self._perturb, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        self._call(lambda: self._draw(segmentation))
        rgb = self._rgb[::-1].copy()  # GL's first row is the bottom one
        if not segmentation:
            return rgb, None
        return rgb, self._geom_ids(self._seg[::-1])

    def _geom_ids(self, seg: np.ndarray) -> np.ndarray:
        ngeom = self.scene.ngeom
        segid_to_geom = np.full(ngeom + 1, -1, np.int32)  # colour 0 is the clear colour
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for i in range(ngeom):
            geom = self.scene.geoms[i]
            if geom.segid >= 0:
                segid_to_geom[geom.segid + 1] = geom.objid if geom.objtype == geom_type else -2
        colour = seg.astype(np.int32)
        raw = colour[..., 0] | (colour[..., 1] << 8) | (colour[..., 2] << 16)
        return np.take(segid_to_geom, raw, mode="clip")

    def upload_texture(self, texture_id: int) -> None:
        """Re-upload ``model.tex_data`` of texture ``texture_id`` in this renderer's GL context."""
        self._call(lambda: mujoco.mjr_uploadTexture(self._model, self._contexts.mujoco.ptr, texture_id))


class SkyboxTexture:
    """The model's skybox texture, made one square face repeated on all six, to write frames into.

    This is the Distracting Control Suite's method on current MuJoCo (``tex_data``, not the removed
    ``tex_rgb``): the face is shrunk to ``face`` pixels (DCS: 800) so each step writes and uploads
    ``face * face * 3`` bytes. Frames are written mirrored left-right so that side-view cameras
    (walker, cheetah, finger, hopper) show them the right way round.
    """

    def __init__(self, physics: Any, face: int) -> None:
        model = physics.model
        skyboxes = np.flatnonzero(np.asarray(model.tex_type) == int(mujoco.mjtTexture.mjTEXTURE_SKYBOX))
        if len(skyboxes) == 0:
            raise ConfigError("this task has no skybox texture: use simulator.distractor.compositor=segmentation")
        self.texture_id = int(skyboxes[0])
        channels = int(model.tex_nchannel[self.texture_id])
        capacity = int(model.tex_width[self.texture_id]) * int(model.tex_height[self.texture_id])
        if channels != 3 or face * face > capacity:
            raise ConfigError(f"the skybox texture ({channels} channels) cannot hold a {face}x{face} RGB face")
        model.tex_width[self.texture_id] = face
        model.tex_height[self.texture_id] = face
        start = int(model.tex_adr[self.texture_id])
        self._pixels = model.tex_data[start : start + face * face * 3].reshape(face, face, 3)
        self.face = face

    def write(self, frame: np.ndarray, renderer: SceneRenderer) -> None:
        """Put ``frame`` (``face x face x 3``) on the skybox and upload it for the next render."""
        self._pixels[...] = frame[:, ::-1]
        renderer.upload_texture(self.texture_id)


def set_ground_alpha(physics: Any, alpha: float, materials: list[int]) -> None:
    """Make the floor material(s) ``alpha`` opaque (DCS: ``mat_rgba['grid', 'a']``)."""
    for material in materials:
        physics.model.mat_rgba[material, 3] = alpha
