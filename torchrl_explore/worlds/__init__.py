"""World files (JSON): format, validation, built-ins and the route geometry."""

from .route import Route, RoutePoint
from .world import Obstacle, Wall, World, WorldError, builtin_worlds, clearance, load_world, parse_world

__all__ = [
    "Obstacle",
    "Route",
    "RoutePoint",
    "Wall",
    "World",
    "WorldError",
    "builtin_worlds",
    "clearance",
    "load_world",
    "parse_world",
]
