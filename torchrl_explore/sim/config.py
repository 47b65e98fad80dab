"""Robot, camera and physics settings: one dataclass per concern, every field read somewhere.

Defaults follow the Turtlebot 2 (Kobuki base) with a Kinect v1, except where noted.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class RobotConfig:
    """Differential-drive Turtlebot 2-like base."""

    base_radius: float = 0.176
    """Kobuki base radius, metres (its URDF collision cylinder)."""
    wheel_radius: float = 0.035
    """Drive wheel radius, metres."""
    wheel_separation: float = 0.230
    """Distance between the drive wheels, metres."""
    linear_speed: float = 0.25
    """Constant forward speed of every command, m/s. Half the Turtlebot teleop default (0.5 m/s):
    with a 0.5 s control period one step is 0.125 m, so the straight corridor takes ~30 steps."""
    angular_speed: float = 0.6
    """Turn rate of the left / right commands, rad/s (0.3 rad = 17 degrees per 0.5 s step)."""
    wheel_max_torque: float = 5.0
    """Torque limit of the wheel velocity motors, N m."""

    def wheel_velocities(self, linear: float, angular: float) -> tuple[float, float]:
        """(left, right) wheel angular velocities, rad/s, for a body twist; +angular turns left."""
        half = angular * self.wheel_separation / 2
        return (linear - half) / self.wheel_radius, (linear + half) / self.wheel_radius


@dataclass(frozen=True)
class CameraConfig:
    """Kinect-like depth camera, level, looking along the robot's heading."""

    width: int = 160
    """Output image width, pixels."""
    height: int = 120
    """Output image height, pixels."""
    horizontal_fov_deg: float = 57.0
    """Kinect v1 horizontal field of view, degrees (pybullet's fov argument is the vertical one)."""
    mount_forward: float = 0.10
    """Eye position ahead of the base centre, metres: in front of every visual of the URDF."""
    mount_height: float = 0.30
    """Eye height above the ground, metres. Below ~0.25 m the floor itself reads < 0.6 m."""
    near: float = 0.02
    """Near clip plane, metres; must stay well below the 0.6 m collision threshold."""
    far: float = 10.0
    """Far clip plane, metres (readings beyond ``max_range`` are clamped anyway)."""
    max_range: float = 4.5
    """Readings farther than this are clamped to it, metres (Kinect v1's useful range)."""
    native_downsample: int = 1
    """1 renders at width x height; 4 renders 640 x 480 and block-averages, as the paper did."""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SimConfig:
    """Physics and control rates (separate, as in gym-pybullet-drones)."""

    control_period: float = 0.5
    """Seconds of simulated time per env step (one command)."""
    sim_hz: int = 60
    """Physics rate, Hz; a step runs control_period * sim_hz physics sub-steps."""
    solver_iterations: int = 10
    """pybullet constraint solver iterations (default 50): enough for a wheeled base on a floor."""

    def __post_init__(self):
        substeps = self.control_period * self.sim_hz
        if self.control_period <= 0 or self.sim_hz <= 0 or abs(substeps - round(substeps)) > 1e-9:
            raise ValueError(
                f"control_period * sim_hz must be a positive whole number of physics steps, "
                f"got {self.control_period} * {self.sim_hz} = {substeps}"
            )

    @property
    def substeps(self) -> int:
        return round(self.control_period * self.sim_hz)
