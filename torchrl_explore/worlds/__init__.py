"""World files (JSON): format, validation, built-ins and the route geometry."""

from .route import Route, RoutePoint, wrap_angle
from .world import (
    RANDOM_WORLDS, Obstacle, Wall, World, WorldError, builtin_worlds, clearance, load_world, mirror_world, parse_world,
    save_world, world_specs,
)

__all__ = [
    "RANDOM_WORLDS",
    "Obstacle",
    "Route",
    "RoutePoint",
    "Wall",
    "World",
    "WorldError",
    "builtin_worlds",
    "clearance",
    "load_world",
    "mirror_world",
    "parse_world",
    "save_world",
    "world_specs",
    "wrap_angle",
]
