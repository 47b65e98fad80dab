"""World files: the JSON format (README, "World files"), validated into plain dataclasses.

A world is walls, obstacles, start poses and a route (the corridor's centre line). Loading is
strict: every malformed input raises one :class:`WorldError` that names the file, the key and the
problem, so a typo in a user's world never turns into a silent empty corridor.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..checks import is_number
from ..fileio import write_text

BUILTIN_DIR = Path(__file__).parent / "builtin"
KNOWN_KEYS = {"name", "walls", "obstacles", "start_poses", "route", "loop", "description"}
REQUIRED_KEYS = ("name", "walls", "start_poses", "route")
#: A start pose closer than this to a wall or obstacle (base radius plus a margin) is rejected.
START_CLEARANCE = 0.2
#: Every coordinate and size must lie within this many metres of the origin. pybullet's TinyRenderer
#: works in float32: a world moved 1 km off the origin renders depth within 0.3 mm (mean) of the same
#: world at it, 100 km off 4% of the pixels are off by more than 1 cm, and 1000 km off the depth is
#: garbage (readings of -1e6 m).
MAX_COORDINATE = 1000.0


class WorldError(ValueError):
    """A world file is malformed; the message names the file, the key and the problem."""


@dataclass(frozen=True)
class Wall:
    """A straight wall segment, ``thickness`` wide, centred on the line ``start``-``end``."""

    start: tuple[float, float]
    end: tuple[float, float]
    thickness: float = 0.1
    height: float = 1.0

    @property
    def length(self) -> float:
        return math.dist(self.start, self.end)


@dataclass(frozen=True)
class Obstacle:
    """A box (``size`` = full x/y extents, rotated by ``yaw``) or a cylinder (``radius``)."""

    type: str
    center: tuple[float, float]
    height: float = 0.5
    size: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    radius: float = 0.0


@dataclass(frozen=True)
class World:
    """A validated world. ``source`` is the file it came from (for error messages and provenance)."""

    name: str
    walls: tuple[Wall, ...]
    start_poses: tuple[tuple[float, float, float], ...]
    route: tuple[tuple[float, float], ...]
    loop: bool = False
    obstacles: tuple[Obstacle, ...] = ()
    description: str = ""
    source: str = field(default="<dict>", compare=False)

    def bounds(self, margin: float = 0.5) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of every wall, obstacle and route point, plus ``margin``."""
        xs, ys = [], []
        for w in self.walls:
            xs += [w.start[0], w.end[0]]
            ys += [w.start[1], w.end[1]]
        for o in self.obstacles:
            r = o.radius if o.type == "cylinder" else math.hypot(*o.size) / 2
            xs += [o.center[0] - r, o.center[0] + r]
            ys += [o.center[1] - r, o.center[1] + r]
        xs += [p[0] for p in self.route]
        ys += [p[1] for p in self.route]
        return min(xs) - margin, min(ys) - margin, max(xs) + margin, max(ys) + margin

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of the world (what :func:`parse_world` reads back)."""
        return {
            "name": self.name,
            "description": self.description,
            "walls": [
                {"from": list(w.start), "to": list(w.end), "thickness": w.thickness, "height": w.height}
                for w in self.walls
            ],
            "obstacles": [_obstacle_dict(o) for o in self.obstacles],
            "start_poses": [list(p) for p in self.start_poses],
            "route": [list(p) for p in self.route],
            "loop": self.loop,
        }


def _obstacle_dict(o: Obstacle) -> dict[str, Any]:
    if o.type == "box":
        return {"type": "box", "center": list(o.center), "size": list(o.size), "yaw": o.yaw, "height": o.height}
    return {"type": "cylinder", "center": list(o.center), "radius": o.radius, "height": o.height}


def builtin_worlds() -> list[str]:
    """Names of the worlds shipped with the package."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.json"))


def load_world(name_or_path: str | Path | World) -> World:
    """Load a built-in world by name, or any world file by path.

    Args:
        name_or_path: a built-in name (see :func:`builtin_worlds`), a path to a JSON world file,
            or an already loaded :class:`World` (returned as is).

    Raises:
        WorldError: the file is missing, is not JSON, or breaks the format.
    """
    if isinstance(name_or_path, World):
        return name_or_path
    text = str(name_or_path)
    path = Path(text)
    if not path.suffix and (BUILTIN_DIR / f"{text}.json").exists():
        path = BUILTIN_DIR / f"{text}.json"
    if not path.exists():
        raise WorldError(
            f"{text}: no such world file and no built-in world of that name "
            f"(built-ins: {', '.join(builtin_worlds())})"
        )
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise WorldError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise WorldError(f"{path}: not valid JSON (nested too deeply to be a world file)") from None
    return parse_world(data, source=str(path))


def save_world(world: World, path: str | Path) -> None:
    """Write ``world`` as a world file that :func:`load_world` reads back (atomically: a crash
    leaves the old file or none, never half of one)."""
    write_text(path, json.dumps(world.to_dict(), indent=1))


def mirror_world(world: World) -> World:
    """``world`` mirrored left-right (about the vertical line through the middle of its bounds):
    its rings are driven the other way round, every left-hand corner becomes a right-hand one.

    The route keeps its order and each start pose its place and heading in the mirror image, so
    the robot sees the left-right flip of every frame it would see in ``world``. A policy that
    meets the goal in a world but not in its mirror image has learnt one way round, not to drive.
    """
    xmin, _, xmax, _ = world.bounds(margin=0.0)

    def flip(p):
        return xmin + xmax - p[0], p[1]

    def heading(yaw):
        return math.remainder(math.pi - yaw, 2 * math.pi)

    return replace(
        world,
        name=f"{world.name}_mirrored",
        description=f"{world.description} (mirrored left-right)" if world.description else "mirrored left-right",
        walls=tuple(replace(w, start=flip(w.start), end=flip(w.end)) for w in world.walls),
        obstacles=tuple(replace(o, center=flip(o.center), yaw=-o.yaw) for o in world.obstacles),
        start_poses=tuple((*flip(p), heading(p[2])) for p in world.start_poses),
        route=tuple(flip(p) for p in world.route),
        source=f"{world.source} (mirrored)",  # an error about the image must not name the file as it is
    )


def parse_world(data: Any, source: str = "<dict>") -> World:
    """Validate the JSON object of a world file; see the module docstring for the format."""
    v = _Validator(source)
    if not isinstance(data, dict):
        v.fail("<top level>", f"must be a JSON object, got {type(data).__name__}")
    for key in REQUIRED_KEYS:
        if key not in data:
            v.fail(key, "required key is missing")
    unknown = sorted(set(data) - KNOWN_KEYS)
    if unknown:
        warnings.warn(f"{source}: unknown keys {unknown} ignored", stacklevel=2)

    name = data["name"]
    if not isinstance(name, str) or not name:
        v.fail("name", "must be a non-empty string")
    walls = tuple(v.wall(f"walls[{i}]", w) for i, w in enumerate(v.list("walls", data["walls"], 1)))
    obstacles = tuple(
        v.obstacle(f"obstacles[{i}]", o) for i, o in enumerate(v.list("obstacles", data.get("obstacles", []), 0))
    )
    route = tuple(v.point(f"route[{i}]", p) for i, p in enumerate(v.list("route", data["route"], 2)))
    for i in range(1, len(route)):
        if math.dist(route[i - 1], route[i]) == 0:
            v.fail(f"route[{i}]", "repeats the previous point (zero-length segment)")
    loop = data.get("loop", False)
    if not isinstance(loop, bool):
        v.fail("loop", f"must be true or false, got {loop!r}")
    if loop and len(route) > 2 and route[-1] == route[0]:
        route = route[:-1]  # a ring written closed: a loop's last point joins its first anyway
    if loop and len(route) < 3:
        v.fail("route", "a loop needs at least 3 points")
    description = data.get("description", "")
    if not isinstance(description, str):
        v.fail("description", "must be a string")
    starts = tuple(
        v.pose(f"start_poses[{i}]", p) for i, p in enumerate(v.list("start_poses", data["start_poses"], 1))
    )
    world = World(name, walls, starts, route, loop, obstacles, description, source)
    for i, pose in enumerate(starts):
        gap = clearance(world, pose[:2])
        if gap < START_CLEARANCE:
            v.fail(f"start_poses[{i}]", f"{list(pose)} is inside or within {START_CLEARANCE} m of a wall or obstacle "
                   f"(clearance {gap:.3f} m)")
    return world


def clearance(world: World, xy: tuple[float, float]) -> float:
    """Distance from point ``xy`` to the nearest wall or obstacle surface (negative inside one)."""
    best = math.inf
    for w in world.walls:
        best = min(best, _segment_distance(xy, w.start, w.end) - w.thickness / 2)
    for o in world.obstacles:
        if o.type == "cylinder":
            best = min(best, math.dist(xy, o.center) - o.radius)
        else:
            c, s = math.cos(-o.yaw), math.sin(-o.yaw)
            dx, dy = xy[0] - o.center[0], xy[1] - o.center[1]
            lx, ly = abs(c * dx - s * dy) - o.size[0] / 2, abs(s * dx + c * dy) - o.size[1] / 2
            outside = math.hypot(max(lx, 0.0), max(ly, 0.0))
            best = min(best, outside if outside > 0 else max(lx, ly))
    return best


def _segment_distance(p, a, b) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    t = ((p[0] - ax) * dx + (p[1] - ay) * dy) / (dx * dx + dy * dy)
    t = min(1.0, max(0.0, t))
    return math.dist(p, (ax + t * dx, ay + t * dy))


class _Validator:
    """Typed accessors that raise :class:`WorldError` naming ``source`` and the key path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, problem: str):
        raise WorldError(f"{self.source}: key '{key}': {problem}")

    def list(self, key: str, value: Any, min_len: int) -> list:
        if not isinstance(value, list):
            self.fail(key, f"must be a list, got {type(value).__name__}")
        if len(value) < min_len:
            self.fail(key, f"needs at least {min_len} entries, got {len(value)}")
        return value

    def number(self, key: str, value: Any, positive: bool = False, metres: bool = True) -> float:
        """A finite number; ``metres`` (coordinates and sizes) bounds it by :data:`MAX_COORDINATE`."""
        if not is_number(value):
            self.fail(key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            self.fail(key, f"must be finite, got {value!r}")
        if positive and value <= 0:
            self.fail(key, f"must be > 0, got {value!r}")
        if metres and abs(value) > MAX_COORDINATE:
            self.fail(key, f"{value!r} m is not within {MAX_COORDINATE:.0f} m of the origin (the renderer "
                           f"loses depth precision far from it: move the world nearer the origin)")
        return float(value)

    def vector(self, key: str, value: Any, n: int) -> tuple[float, ...]:
        """``n`` numbers: metres, except a third (a pose's yaw, radians)."""
        if not isinstance(value, list) or len(value) != n:
            self.fail(key, f"must be a list of {n} numbers, got {value!r}")
        return tuple(self.number(f"{key}[{i}]", x, metres=i < 2) for i, x in enumerate(value))

    def point(self, key: str, value: Any) -> tuple[float, float]:
        return self.vector(key, value, 2)  # type: ignore[return-value]

    def pose(self, key: str, value: Any) -> tuple[float, float, float]:
        return self.vector(key, value, 3)  # type: ignore[return-value]

    def mapping(self, key: str, value: Any, required: tuple[str, ...]) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"must be an object, got {type(value).__name__}")
        for r in required:
            if r not in value:
                self.fail(f"{key}.{r}", "required key is missing")
        return value

    def wall(self, key: str, value: Any) -> Wall:
        d = self.mapping(key, value, ("from", "to"))
        start, end = self.point(f"{key}.from", d["from"]), self.point(f"{key}.to", d["to"])
        if math.dist(start, end) == 0:
            self.fail(key, "wall has zero length ('from' equals 'to')")
        return Wall(
            start,
            end,
            self.number(f"{key}.thickness", d.get("thickness", 0.1), positive=True),
            self.number(f"{key}.height", d.get("height", 1.0), positive=True),
        )

    def obstacle(self, key: str, value: Any) -> Obstacle:
        d = self.mapping(key, value, ("type", "center"))
        kind = d["type"]
        center = self.point(f"{key}.center", d["center"])
        height = self.number(f"{key}.height", d.get("height", 0.5), positive=True)
        if kind == "box":
            if "size" not in d:
                self.fail(f"{key}.size", "required key is missing for a box")
            size = self.point(f"{key}.size", d["size"])
            for i, s in enumerate(size):
                self.number(f"{key}.size[{i}]", s, positive=True)
            yaw = self.number(f"{key}.yaw", d.get("yaw", 0.0), metres=False)
            return Obstacle("box", center, height, size=size, yaw=yaw)
        if kind == "cylinder":
            if "radius" not in d:
                self.fail(f"{key}.radius", "required key is missing for a cylinder")
            return Obstacle("cylinder", center, height, radius=self.number(f"{key}.radius", d["radius"], positive=True))
        self.fail(f"{key}.type", f"must be 'box' or 'cylinder', got {kind!r}")


RANDOM_WORLDS = "random"
"""The ``world`` value that draws a new random ring corridor at every reset (worlds/generate.py)."""


def world_specs(world) -> list:
    """A world argument (name, path, World, "random", or a list of them) as a list of World | "random"."""
    items = list(world) if isinstance(world, (list, tuple)) else [world]
    return [w if isinstance(w, str) and w == RANDOM_WORLDS else load_world(w) for w in items]
