"""A planar MJCF robot on a ground plane in one PyBullet client: loading, torques, state.

``pybullet.loadMJCF`` turns a ``pybullet_data/mjcf`` locomotion model into one multibody whose
base is a fixed, massless world link; the torso hangs on the root joints (x slide, z slide, pitch
hinge) and every MJCF body is a link behind a fixed joint. :class:`PlanarRobot` finds the joints
by their MJCF names, reads each actuator's ``gear`` from the file, and gives the state that
rewards, termination and the true state are computed from.

The world is built once; each episode starts with ``restoreState`` of the freshly built world,
which PyBullet documents as restoring everything a deterministic continuation needs (contact
points and warm-starting data included), so an episode depends only on its seed and actions,
never on the episodes before it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from .tasks import LocomotionTask

#: DeepMind Control's body colour (its ``self`` material), so frames look like the DMC tasks'.
BODY_RGBA: tuple[float, float, float, float] = (0.7, 0.5, 0.3, 1.0)
#: Tint of ``plane.urdf``'s checker texture: a dark blue DMC-like floor (blue-dominant, so the
#: colour-threshold compositors see it as background, as they do DMC's floor).
FLOOR_RGBA: tuple[float, float, float, float] = (0.35, 0.5, 0.65, 1.0)
GRAVITY = -9.8
SOLVER_ITERATIONS = 5  # pybullet_envs' setting for these robots
CONTACT_ERP = 0.9
_MOVABLE = (pybullet.JOINT_REVOLUTE, pybullet.JOINT_PRISMATIC)


def actuator_gears(model_path: Path) -> dict[str, float]:
    """``{joint name: gear}`` of every ``<motor>`` in an MJCF file, in actuator order."""
    root = ET.parse(model_path).getroot()
    gears: dict[str, float] = {}
    for motor in root.iter("motor"):
        joint = motor.get("joint")
        if joint is not None:
            gears[joint] = float(motor.get("gear", "1"))
    if not gears:
        raise ValueError(f"{model_path} declares no <motor> actuators")
    return gears


@dataclass(frozen=True)
class TorsoState:
    """The torso link's world pose and velocity (centre of mass)."""

    position: np.ndarray  # x, y, z
    orientation: np.ndarray  # quaternion x, y, z, w (PyBullet's order)
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray


class PlanarRobot:
    """The robot of one task and its ground plane, in a PyBullet client of their own."""

    def __init__(self, client: BulletClient, task: LocomotionTask, *, control_timestep: float, substeps: int) -> None:
        self.client = client
        self.task = task
        self.control_timestep = control_timestep
        self.substeps = substeps
        self.model_path = Path(pybullet_data.getDataPath()) / task.model_file
        self.gears = actuator_gears(self.model_path)
        self.build_world()
        self._initial_state = client.saveState()
        joints = [client.getJointInfo(self.body, j) for j in range(client.getNumJoints(self.body))]
        self.joint_index = {info[1].decode(): j for j, info in enumerate(joints)}
        self.movable = [j for j, info in enumerate(joints) if info[2] in _MOVABLE]
        self.joint_names = [joints[j][1].decode() for j in self.movable]
        self.link_index = {info[12].decode(): j for j, info in enumerate(joints)}
        missing = [name for name in (*task.root_joints, *self.gears) if name not in self.joint_index]
        if missing or "torso" not in self.link_index:
            raise RuntimeError(f"{self.model_path.name} has no joint(s) {missing} or no 'torso' link")
        if tuple(self.joint_names[:3]) != task.root_joints:
            raise RuntimeError(f"{self.model_path.name}: the first joints are {self.joint_names[:3]}, "
                               f"not the root joints {task.root_joints}")
        self.torso = self.link_index["torso"]
        self.actuated = [self.joint_index[name] for name in self.gears]
        self.gear = np.array(list(self.gears.values()), np.float64)
        self._root_pitch = self.joint_index[task.root_joints[2]]

    @property
    def action_size(self) -> int:
        return len(self.actuated)

    def build_world(self) -> None:
        """Create the plane and the robot at the MJCF pose, with motors off and DMC colours."""
        c = self.client
        c.resetSimulation()
        c.setGravity(0.0, 0.0, GRAVITY)
        c.setDefaultContactERP(CONTACT_ERP)
        c.setPhysicsEngineParameter(fixedTimeStep=self.control_timestep, numSubSteps=self.substeps,
                                    numSolverIterations=SOLVER_ITERATIONS, deterministicOverlappingPairs=1)
        self.plane = c.loadURDF(str(Path(pybullet_data.getDataPath()) / "plane.urdf"))
        c.changeVisualShape(self.plane, -1, rgbaColor=list(FLOOR_RGBA))
        flags = pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
        (self.body,) = c.loadMJCF(str(self.model_path), flags=flags)
        for link in range(-1, c.getNumJoints(self.body)):
            c.changeVisualShape(self.body, link, rgbaColor=list(BODY_RGBA))
        for joint in range(c.getNumJoints(self.body)):
            # PyBullet's default velocity motors would hold every joint still: switch them off
            c.setJointMotorControl2(self.body, joint, pybullet.VELOCITY_CONTROL, force=0.0)

    def reset(self, rng: np.random.Generator, noise_scale: float) -> None:
        """The freshly built world with ``U(-noise, noise)`` added to every joint position and velocity."""
        self.client.restoreState(stateId=self._initial_state)
        n = len(self.movable)
        positions = rng.uniform(-noise_scale, noise_scale, n)
        velocities = rng.uniform(-noise_scale, noise_scale, n)
        for joint, q, qd in zip(self.movable, positions, velocities, strict=True):
            self.client.resetJointState(self.body, joint, float(q), float(qd))

    def step(self, action: np.ndarray, torque_scale: float) -> None:
        """One env step (``control_timestep`` seconds) with torques ``action * gear * torque_scale``."""
        forces = (np.clip(action, -1.0, 1.0) * self.gear * torque_scale).tolist()
        self.client.setJointMotorControlArray(self.body, self.actuated, pybullet.TORQUE_CONTROL, forces=forces)
        self.client.stepSimulation()

    def joint_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of the movable joints (root joints first), named by ``joint_names``."""
        states = self.client.getJointStates(self.body, self.movable)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def torso_state(self) -> TorsoState:
        link = self.client.getLinkState(self.body, self.torso, computeLinkVelocity=1)
        return TorsoState(np.array(link[0]), np.array(link[1]), np.array(link[6]), np.array(link[7]))

    def torso_x(self) -> float:
        """x of the torso's centre of mass: how far the robot has travelled.

        (Not the root x slide: the MJCF root hinge of hopper and walker sits at ground level, so
        pitching the torso moves the slide as well.)
        """
        return float(self.client.getLinkState(self.body, self.torso)[0][0])

    def pitch(self) -> float:
        """Angle of the root hinge: the torso's pitch."""
        return float(self.client.getJointState(self.body, self._root_pitch)[0])
