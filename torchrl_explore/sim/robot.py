"""The Turtlebot 2-like robot: our URDF, driven by wheel velocity motors."""

from __future__ import annotations

import math
from pathlib import Path

import pybullet as p

from .config import RobotConfig

URDF_PATH = Path(__file__).parent / "assets" / "turtlebot.urdf"


class Turtlebot:
    """Loads the URDF into ``client`` and drives it by (linear, angular) body velocity commands.

    Args:
        client: the pybullet client id every call is made on.
        config: geometry, speeds and motor limits.
    """

    def __init__(self, client: int, config: RobotConfig = RobotConfig()):
        self.client = client
        self.config = config
        self.body = p.loadURDF(str(URDF_PATH), [0, 0, 0.001], physicsClientId=client)
        names = {
            p.getJointInfo(self.body, j, physicsClientId=client)[1].decode(): j
            for j in range(p.getNumJoints(self.body, physicsClientId=client))
        }
        self.wheels = [names["wheel_left_joint"], names["wheel_right_joint"]]
        for link in (names["caster_front_joint"], names["caster_back_joint"]):
            p.changeDynamics(self.body, link, lateralFriction=0.0, rollingFriction=0.0,
                             spinningFriction=0.0, physicsClientId=client)
        for link in self.wheels:
            p.changeDynamics(self.body, link, lateralFriction=1.0, physicsClientId=client)

    def drive(self, linear: float, angular: float) -> None:
        """Set the wheel motors for a body twist (m/s, rad/s; +angular turns left)."""
        left, right = self.config.wheel_velocities(linear, angular)
        torque = self.config.wheel_max_torque
        p.setJointMotorControlArray(
            self.body, self.wheels, p.VELOCITY_CONTROL, targetVelocities=[left, right],
            forces=[torque, torque], physicsClientId=self.client,
        )

    def place(self, x: float, y: float, yaw: float) -> None:
        """Teleport the robot to a pose, at rest."""
        orn = p.getQuaternionFromEuler([0, 0, yaw])
        p.resetBasePositionAndOrientation(self.body, [x, y, 0.001], orn, physicsClientId=self.client)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        for j in self.wheels:
            p.resetJointState(self.body, j, 0.0, 0.0, physicsClientId=self.client)
        self.drive(0.0, 0.0)

    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the base on the ground plane."""
        (x, y, _), orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        qx, qy, qz, qw = orn
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        return x, y, yaw

    def velocity(self) -> tuple[float, float, float]:
        """(vx, vy, wz) of the base in the world frame."""
        (vx, vy, _), (_, _, wz) = p.getBaseVelocity(self.body, physicsClientId=self.client)
        return vx, vy, wz
