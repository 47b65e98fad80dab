"""One pybullet client holding a world, a robot and its depth camera.

Every pybullet call names its client, so several simulations can live in one process.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np
import pybullet as p

from ..worlds import World
from .builder import build_world
from .camera import DepthCamera
from .config import CameraConfig, RobotConfig, SimConfig
from .robot import Turtlebot


@dataclass(frozen=True)
class Contact:
    """What the robot's body touches, if anything: "wall" or "obstacle"."""

    kind: str
    body: int


class Simulation:
    """Physics and sensing of one robot in one world.

    Args:
        world: the world to build.
        robot: robot geometry and speeds.
        camera: depth camera settings.
        sim: physics and control rates.
        gui: open pybullet's GUI instead of a headless (DIRECT) client.
    """

    def __init__(
        self,
        world: World,
        robot: RobotConfig = RobotConfig(),
        camera: CameraConfig = CameraConfig(),
        sim: SimConfig = SimConfig(),
        gui: bool = False,
    ):
        self.world = world
        self.sim_config = sim
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        c = self.client
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        # One stepSimulation call runs the whole control period as `substeps` fixed physics steps.
        p.setPhysicsEngineParameter(
            fixedTimeStep=sim.control_period,
            numSubSteps=sim.substeps,
            numSolverIterations=sim.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self.bodies = build_world(c, world)
        self.robot = Turtlebot(c, robot)
        self.camera = DepthCamera(c, camera)
        self._kind = {b: "wall" for b in self.bodies["walls"]} | {b: "obstacle" for b in self.bodies["obstacles"]}
        # Snapshot of the freshly built scene: every reset restores it (contact caches included),
        # so an episode's physics depends only on its start pose and actions, never on history.
        self._initial_state = p.saveState(physicsClientId=c)

    def reset(self, x: float, y: float, yaw: float) -> None:
        """Put the robot at rest at a pose, from the freshly built scene state."""
        p.restoreState(self._initial_state, physicsClientId=self.client)
        self.robot.place(x, y, yaw)

    def step(self, linear: float, angular: float) -> None:
        """Command a body twist and advance one control period."""
        self.robot.drive(linear, angular)
        p.stepSimulation(physicsClientId=self.client)

    def pose(self) -> tuple[float, float, float]:
        return self.robot.pose()

    def depth(self) -> np.ndarray:
        """The depth frame from the robot's current pose, (H, W) float32 metres."""
        return self.camera.render(*self.robot.pose())

    def contact(self) -> Contact | None:
        """The first wall or obstacle the robot's body touches, or None."""
        for pt in p.getContactPoints(bodyA=self.robot.body, physicsClientId=self.client):
            kind = self._kind.get(pt[2])
            if kind is not None:
                return Contact(kind, pt[2])
        return None

    def snapshot(self) -> bytes:
        """The full physics state (poses, velocities, motor targets' effect, contact caches) as bytes.

        pybullet's ``saveBullet`` file, read back: unlike ``saveState`` it outlives the process, so a
        killed training run resumes with exactly the physics it had.
        """
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "state.bullet")
            p.saveBullet(path, physicsClientId=self.client)
            with open(path, "rb") as f:
                return f.read()

    def restore(self, snapshot: bytes, linear: float, angular: float) -> None:
        """Restore a :meth:`snapshot`; the wheel motors get the command that was running."""
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "state.bullet")
            with open(path, "wb") as f:
                f.write(snapshot)
            p.restoreState(fileName=path, physicsClientId=self.client)
        self.robot.drive(linear, angular)

    def close(self) -> None:
        if self.client >= 0 and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = -1
