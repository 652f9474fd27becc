"""The side camera that follows the torso, rendered with PyBullet's CPU tiny renderer.

``getCameraImage`` with ``ER_TINY_RENDERER`` needs no OpenGL at all and returns, with the RGB
frame, a segmentation map holding the unique id of the body drawn at each pixel (``-1`` where
nothing is drawn). The tiny renderer clears to white; :func:`sky_gradient` paints those pixels
with a DMC-like blue sky instead, so that the colour-threshold compositors (which replace
blue-dominant pixels) see sky and floor as background, as they do in DeepMind Control.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

FIELD_OF_VIEW = 45.0  # degrees, vertical (MuJoCo's default camera fovy)
NEAR_PLANE, FAR_PLANE = 0.05, 100.0
SIDE_VIEW_YAW = 0.0  # looks along +y: the planar robots move along x across the frame
#: DMC's skybox gradient colours (``rgb1=".4 .6 .8"`` towards the horizon, darker above)
SKY_HORIZON = np.array([0.4, 0.6, 0.8]) * 255.0
SKY_ZENITH = np.array([0.2, 0.3, 0.4]) * 255.0


def sky_gradient(size: int) -> np.ndarray:
    """A ``(size, size, 3)`` ``uint8`` vertical gradient from zenith (top row) to horizon colour."""
    weight = np.linspace(0.0, 1.0, size)[:, None, None]
    rows = SKY_ZENITH * (1.0 - weight) + SKY_HORIZON * weight
    return np.broadcast_to(np.round(rows), (size, size, 3)).astype(np.uint8)


@dataclass(frozen=True)
class CameraSettings:
    """Where the tracking camera sits relative to the torso."""

    size: int
    distance: float
    pitch: float  # degrees; negative looks down
    height: float  # z of the point looked at


class TrackingCamera:
    """Renders the scene from the side, looking at ``(torso x, torso y, height)``."""

    def __init__(self, client: BulletClient, settings: CameraSettings) -> None:
        self.client = client
        self.settings = settings
        self.projection = client.computeProjectionMatrixFOV(
            fov=FIELD_OF_VIEW, aspect=1.0, nearVal=NEAR_PLANE, farVal=FAR_PLANE
        )
        self.sky = sky_gradient(settings.size)

    def render(self, target_x: float, target_y: float) -> tuple[np.ndarray, np.ndarray]:
        """The RGB frame ``(H, W, 3) uint8`` (sky painted in) and the body-id map ``(H, W) int32``."""
        s = self.settings
        view = self.client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[target_x, target_y, s.height], distance=s.distance,
            yaw=SIDE_VIEW_YAW, pitch=s.pitch, roll=0.0, upAxisIndex=2,
        )
        _, _, rgba, _, seg = self.client.getCameraImage(
            s.size, s.size, viewMatrix=view, projectionMatrix=self.projection, renderer=pybullet.ER_TINY_RENDERER
        )
        rgb = np.asarray(rgba, np.uint8).reshape(s.size, s.size, 4)[..., :3]
        body_ids = np.asarray(seg, np.int32).reshape(s.size, s.size)
        return np.where((body_ids == -1)[..., None], self.sky, rgb), body_ids
