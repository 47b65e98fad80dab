"""Simulation in pybullet: world builder, Turtlebot, Kinect-like depth camera. No torch here."""

from .camera import DepthCamera, vertical_fov
from .config import CameraConfig, RobotConfig, SimConfig
from .robot import URDF_PATH, Turtlebot
from .simulation import Contact, Simulation

__all__ = [
    "CameraConfig", "Contact", "DepthCamera", "RobotConfig", "SimConfig", "Simulation", "Turtlebot",
    "URDF_PATH", "vertical_fov",
]
