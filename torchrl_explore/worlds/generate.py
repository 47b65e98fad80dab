"""Random ring-corridor worlds with what buildings have: training variety for policies that must
work in worlds they never saw.

A world is drawn as a layout, then built from the world format's primitives (wall segments,
boxes, cylinders):

- a closed centre line, driven counter-clockwise or clockwise, either rectilinear (every corner
  90 degrees) or free (corner angles from 60 to 150 degrees), with right-hand as well as
  left-hand corners (a non-convex ring);
- one corridor width, 1.4-2.6 m; one wall height, 0.3-2 m;
- dead-end side corridors opening off straight parts of the ring (T-junctions);
- obstacles (boxes and cylinders, 0.3-2 m high) against either wall or in mid-corridor, each
  leaving a free gap of at least 0.9 m that the route weaves through;
- on request, a wall across the ring at the end of one of its legs, so the ring becomes an open
  corridor whose route ends at a wall (as the straight corridor's does): a ring has no end, so a
  policy trained on rings alone takes every wall ahead for a corner and turns before it;
- on request, one more obstacle just past a corner, in view as the robot comes round it, which
  the slots along the legs never place (their nearest is 3.2 m past a 2.4 m ring's corner);
- on request, a run of two or three obstacles along one leg, 2.2-3 m apart and on alternate
  sides, from just past one corner to just short of the next: a slalom, as on the obstacle
  world's legs, where the slots never put two obstacles in a row;
- on request, tight bends: up to twelve corners on legs only just long enough for their bends,
  and steps (a corner, then one turning the other way a corridor's width further on) closer
  than two walls and their solid would allow beside each other: a turn that must start before
  the next corner is in view, as in a cross-shaped ring, which the usual rings (every leg with
  0.8 m of straight wall, no two legs nearer than that) never hold.

The route is the ring's centre line, stepping aside through each obstacle's free gap, so the
route keeps at least 0.45 m from every wall and obstacle. Any layout that breaks a rule (legs too
short for their corners, two parts of the ring or a dead end closer than a wall's width of solid
to each other) is drawn again.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .route import Route, wrap_angle
from .world import Obstacle, Wall, World, clearance, parse_world

WIDTH = (1.4, 2.6)
"""Range of the corridor width (wall face to wall face), metres."""
CORNER_ANGLE = (60.0, 150.0)
"""Range of the angle between a corner's two legs, degrees (180 would be straight on, 90 a
rectangle's corner); the robot turns by 180 minus it."""
HEIGHT = (0.3, 2.0)
"""Range of wall and obstacle heights, metres."""
MIN_GAP = 0.9
"""Narrowest free gap an obstacle leaves for the route, metres."""
WALL_THICKNESS = 0.1
SOLID_BETWEEN = 0.4
"""Least solid (beyond both walls) between two parts of the ring or a dead end, metres."""
SLOT = 3.2
"""Length of corridor, metres, that holds one obstacle or one dead-end opening."""
CORNER_STRAIGHT = 0.8
"""Least straight wall, metres, on every leg between its two corners (none on a tight ring's)."""
LEG_EXTRA = (0.5, 7.0)
"""Range of a leg's length beyond the least its corners need, metres, before the ring is closed."""
TIGHT_LEG_EXTRA = (0.0, 2.5)
"""The same on a tight ring (:func:`random_layout` ``tight``)."""
DETOUR = 1.0
"""The route reaches an obstacle's gap this far, metres, before the obstacle's centre and leaves
it as far after."""
PAST_CORNER = (0.5, 1.1)
"""How far past the end of a corner's bend (where the inner wall turns), metres, the obstacle of
:func:`obstacle_past_corner` stands: 1.8-2.4 m past a 90-degree corner's point in a 2.4 m ring,
as in the obstacle world, where the slots along the legs never put one."""
RUN_SPACING = (2.2, 3.0)
"""Range of the distance, metres, between the obstacles of :func:`slalom` (2.6 m on the
obstacle world's first leg; a slot's obstacles are never nearer than two slots, 6.4 m)."""
RUN_DETOUR = 0.7
"""The :data:`DETOUR` of a :func:`slalom`'s obstacles: shorter, so that the route is back on the
centre line of no gap before it steps aside for the next (the obstacle world's route does so)."""
END_SHORT = 0.7
"""An open route ends this far, metres, before its end wall's face: where a robot driving at the
wall stops (the 0.6 m min-depth rule, the camera 0.1 m ahead of the base's centre), as the
straight corridor's route does, so its end (90% of it, from the start) is within reach."""


@dataclass(frozen=True)
class DeadEnd:
    """A dead-end side corridor: it opens off leg ``leg`` at ``along`` metres from the leg's start,
    on the ``side`` (+1 left, -1 right of the direction of travel)."""

    leg: int
    along: float
    side: float
    width: float
    depth: float
    """From the ring's wall face to the dead end's end wall, metres."""


@dataclass(frozen=True)
class Layout:
    """A drawn ring before it is built into walls: what the properties of a random world are
    checked on."""

    centre: np.ndarray
    """(n, 2) corners of the closed centre line, in driving order."""
    width: float
    wall_height: float
    rectilinear: bool
    dead_ends: tuple[DeadEnd, ...]
    obstacles: tuple[Obstacle, ...]
    route: np.ndarray
    """(m, 2) the route: the centre line with the steps aside through the obstacles' gaps."""
    cut: np.ndarray | None = None
    """(2, 2) the wall across the ring that ends an open route (its centre line), or None: a loop."""
    tight: bool = False
    """Drawn as a tight ring (:func:`random_layout`)."""

    @property
    def turns(self) -> np.ndarray:
        """Signed turn at each corner, degrees (+ left, - right)."""
        return turns(self.centre)

    @property
    def clockwise(self) -> bool:
        return float(self.turns.sum()) < 0

    def corner_angles(self) -> np.ndarray:
        """The angle between the legs at each corner, degrees."""
        return 180.0 - np.abs(self.turns)


def turns(centre: np.ndarray) -> np.ndarray:
    """Signed turn at each corner of a closed polyline, degrees (+ left, - right)."""
    d = np.roll(centre, -1, axis=0) - centre  # leg i leaves corner i
    heading = np.arctan2(d[:, 1], d[:, 0])
    turn = heading - np.roll(heading, 1)  # at corner i: from leg i-1 to leg i
    return np.degrees(wrap_angle(turn))


def _corner_reach(width: float, turn):
    """How far along each leg, metres, a corner turning by ``turn`` degrees (either way) bends the
    wall on the inside of the turn (out to that wall's back face): the corner's part of the leg,
    which is not straight."""
    return (width / 2 + WALL_THICKNESS) * np.tan(np.radians(np.abs(turn)) / 2)


POOL_STREAM = 0x9001
"""Second word of a training pool's seed (``default_rng([seed, POOL_STREAM])``): a stream apart
from ``default_rng(seed)``, so no pool ever holds the world of ``worlds generate --seed``."""


OPEN_STREAM = 0x9002
"""Second word of the stream that picks which pool worlds are open routes and where they end: a
stream apart from the rings', so a pool with ``open_routes`` holds the same rings as one without."""


CORNER_STREAM = 0x9003
"""Second word of the stream that picks which pool worlds get an obstacle past a corner, and
draws it: apart from the rings' and the cuts', so neither changes with the share."""


TIGHT_STREAM = 0x9004
"""Second word of the stream that picks which pool worlds are tight rings, and draws them in
place of the pool's own ring (which is still drawn, so the other worlds stay as they are)."""

RUN_STREAM = 0x9005
"""Second word of the stream that picks which pool worlds get an obstacle run, and draws it."""


def training_pool(seed: int, count: int, open_routes: float = 0.0, corner_obstacles: float = 0.0,
                  tight_bends: float = 0.0, obstacle_runs: float = 0.0) -> list[World]:
    """The first ``count`` worlds of the pool of random worlds that a run seeded ``seed`` trains on
    (the batched backend's ``world="random"``; ``worlds pool`` writes them as files), a share
    ``tight_bends`` of them tight rings (:func:`random_layout` ``tight``), a share ``open_routes``
    cut into open routes (see :func:`open_route`), a share ``corner_obstacles`` with one more
    obstacle just past a corner (:func:`obstacle_past_corner`), a share ``obstacle_runs`` with a
    run of obstacles along a leg (:func:`slalom`).

    The pool is drawn in order, so the first ``count`` worlds of a larger pool are these. Driving
    a policy in the worlds it trained on beside unseen ones (``worlds generate``) tells a policy
    that has not learnt to drive from one that does not carry what it learnt to new worlds.
    """
    shares = (("open_routes", open_routes), ("corner_obstacles", corner_obstacles), ("tight_bends", tight_bends),
              ("obstacle_runs", obstacle_runs))
    for name, share in shares:
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"{name} is a share of the pool's worlds, from 0 to 1; got {share!r}")
    rng, cuts = np.random.default_rng([seed, POOL_STREAM]), np.random.default_rng([seed, OPEN_STREAM])
    near, tight = np.random.default_rng([seed, CORNER_STREAM]), np.random.default_rng([seed, TIGHT_STREAM])
    runs = np.random.default_rng([seed, RUN_STREAM])
    worlds = []
    for i in range(count):
        layout = random_layout(rng)
        if tight.random() < tight_bends:
            layout = random_layout(tight, tight=True)
        if near.random() < corner_obstacles:
            layout = obstacle_past_corner(layout, near)
        if cuts.random() < open_routes:
            layout = open_route(layout, cuts)
        if runs.random() < obstacle_runs:  # after the cut, which knows nothing of a slalom's detours
            layout = slalom(layout, runs)
        worlds.append(build_world(layout, f"random-{i}"))
    return worlds


def random_world(rng: np.random.Generator, obstacles: bool | None = None, name: str = "random",
                 dead_ends: bool | None = None, open_end: bool = False, corner_obstacle: bool = False,
                 tight: bool = False, obstacle_run: bool = False) -> World:
    """A random corridor world (see the module docstring for what it holds).

    Args:
        rng: the generator to draw from (the env's ``np_random`` keeps worlds seedable).
        obstacles: force obstacles on or off; ``None`` draws it (about 60% of worlds have some).
        name: the world's name.
        dead_ends: force dead-end side corridors on or off; ``None`` draws it (about half).
        open_end: cut the ring into an open route that ends at a wall (:func:`open_route`).
        corner_obstacle: one more obstacle just past a corner (:func:`obstacle_past_corner`).
        tight: a tight ring (:func:`random_layout`).
        obstacle_run: a run of obstacles along a leg (:func:`slalom`).
    """
    layout = random_layout(rng, obstacles, dead_ends, tight)
    if corner_obstacle:
        layout = obstacle_past_corner(layout, rng)
    if open_end:
        layout = open_route(layout, rng)
    if obstacle_run:  # after the cut, which knows nothing of a slalom's detours
        layout = slalom(layout, rng)
    return build_world(layout, name)


def obstacle_past_corner(layout: Layout, rng: np.random.Generator) -> Layout:
    """The layout with one more obstacle :data:`PAST_CORNER` past the bend of a random corner
    (not on the start's leg), against either wall or in mid-corridor as the slots' are, the route
    stepping aside through its gap: in view as the robot comes round the corner, where the slots
    never put one.

    Only on a leg whose first slot holds nothing and whose straight part is long enough; a draw
    whose route would pass nearer than ``MIN_GAP / 2`` to anything is not kept. The layout comes
    back unchanged where no leg takes one.
    """
    centre, n, width = layout.centre, len(layout.centre), layout.width
    reach = _corner_reach(width, layout.turns)
    for leg in rng.permutation(np.arange(1, n)):
        a, length, d, normal = _leg_axes(centre, leg)
        along = reach[leg] + float(rng.uniform(*PAST_CORNER))
        clear_to = along + DETOUR + SOLID_BETWEEN  # nothing else on the leg up to here
        if clear_to > length - reach[(leg + 1) % n] or _leg_holds_something(layout, leg, d, normal, clear_to):
            continue
        obstacle, lateral = _obstacle(rng, width, a + along * d, d, normal)
        gap = [a + max(along - DETOUR, 0.3) * d + lateral * normal, a + (along + DETOUR) * d + lateral * normal]
        drawn = _with_obstacles(layout, leg, (obstacle,), gap)
        if drawn is not None:
            return drawn
    return layout


def slalom(layout: Layout, rng: np.random.Generator) -> Layout:
    """The layout with a run of two or three obstacles along a random leg (not the start's),
    :data:`RUN_SPACING` apart (against a wall or in mid-corridor, as the slots' are), the route
    passing them on alternate sides, the first :data:`PAST_CORNER` past the leg's first bend
    and the last at least :data:`RUN_DETOUR` short of its second: the route weaves through their
    gaps, as on the obstacle world's legs, and comes into the next corner off the centre line
    when the last stands just short of it. The slots never put two obstacles in a row.

    Only on a leg whose straight part holds nothing else, and on an open route only on a leg it
    drives to its end (not the one it ends on); a draw whose route would pass nearer
    than ``MIN_GAP / 2`` to anything is not kept. The layout comes back unchanged where no leg
    takes one (a tight ring's legs never do: they have no straight part).
    """
    centre, n, width = layout.centre, len(layout.centre), layout.width
    reach = _corner_reach(width, layout.turns)
    for leg in rng.permutation(np.arange(1, n)):
        a, length, d, normal = _leg_axes(centre, leg)
        if layout.cut is not None and not _route_drives(layout, leg):
            continue
        first, spacing = reach[leg] + float(rng.uniform(*PAST_CORNER)), float(rng.uniform(*RUN_SPACING))
        straight_to = length - reach[(leg + 1) % n]
        count = min(3, int((straight_to - RUN_DETOUR - first) // spacing) + 1)
        if count < 2 or _leg_holds_something(layout, leg, d, normal, straight_to):
            continue
        first_side = float(rng.choice([1.0, -1.0]))
        obstacles, gaps = [], []
        for k in range(count):
            along = first + k * spacing
            obstacle, lateral = _obstacle(rng, width, a + along * d, d, normal, gap_side=first_side * (-1) ** k)
            obstacles.append(obstacle)
            gaps += [a + (along - RUN_DETOUR) * d + lateral * normal, a + (along + RUN_DETOUR) * d + lateral * normal]
        drawn = _with_obstacles(layout, leg, tuple(obstacles), gaps)
        if drawn is not None:
            return drawn
    return layout


def _route_drives(layout: Layout, leg: int) -> bool:
    """Whether the route holds leg ``leg``'s start corner and, after it, its end corner: the whole
    leg (on an open route, a leg before the one the route ends on)."""
    a, b = layout.centre[leg], layout.centre[(leg + 1) % len(layout.centre)]
    start = _route_index(layout.route, a)
    return start is not None and _route_index(layout.route, b, start + 1) is not None


def _route_index(route: np.ndarray, point: np.ndarray, start: int = 0) -> int | None:
    """Index of the first point of ``route`` from ``start`` on that is ``point`` (a corner), or None."""
    return next((j for j in range(start, len(route)) if np.array_equal(route[j], point)), None)


def _leg_axes(centre: np.ndarray, leg: int) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Leg ``leg``'s start corner, length, direction and left normal."""
    a, b = centre[leg], centre[(leg + 1) % len(centre)]
    length = float(np.linalg.norm(b - a))
    d = (b - a) / length
    return a, length, d, np.array([-d[1], d[0]])


def _with_obstacles(layout: Layout, leg: int, obstacles: tuple[Obstacle, ...], gaps: list) -> Layout | None:
    """The layout with ``obstacles`` added and the route stepping through ``gaps`` (points along
    leg ``leg``, in order) after the leg's start corner, or None where that route would pass
    nearer than ``MIN_GAP / 2`` to anything."""
    at = _route_index(layout.route, layout.centre[leg]) + 1
    drawn = dataclasses.replace(layout, obstacles=layout.obstacles + obstacles,
                                route=np.concatenate([layout.route[:at], gaps, layout.route[at:]]))
    return drawn if _keeps_clear(drawn) else None


def _leg_holds_something(layout: Layout, leg: int, d: np.ndarray, normal: np.ndarray, up_to: float) -> bool:
    """Whether an obstacle, a dead end's opening or a step of the route aside stands on ``leg``
    (direction ``d``, left ``normal``) within ``up_to`` metres of its start."""
    a = layout.centre[leg]

    def on_leg(xy) -> bool:
        rel = np.asarray(xy) - a
        return 0.0 <= float(np.dot(rel, d)) <= up_to and abs(float(np.dot(rel, normal))) < layout.width / 2

    return (any(e.leg == leg and e.along - e.width / 2 < up_to for e in layout.dead_ends)
            or any(on_leg(o.center) for o in layout.obstacles)
            or any(on_leg(p) and not np.array_equal(p, a) for p in layout.route))


def _keeps_clear(layout: Layout) -> bool:
    """Whether the layout's route keeps ``MIN_GAP / 2`` from every wall and obstacle (on the
    built world: what a drawn obstacle or cut is kept by)."""
    return route_clearance(build_world(layout)) >= MIN_GAP / 2 - 1e-3


def route_clearance(world: World, step: float = 0.05) -> float:
    """The least distance, metres, from the world's route (sampled every ``step``) to a wall or
    obstacle: at least ``MIN_GAP / 2`` on every generated route."""
    route = Route.of(world)
    return min(clearance(world, route.point_at(s)[:2]) for s in np.arange(0.0, route.length, step))


def open_route(layout: Layout, rng: np.random.Generator) -> Layout:
    """The layout with a wall across the ring where the straight part of a random leg ends, and
    its route cut there: an open corridor that ends at a wall, met straight on (on the first leg,
    the start's, a straight dead end like the straight corridor; on a later one, after corners).

    The wall stands where the leg's straight part ends, before the inner wall turns into the
    corner, so the corridor's walls close round it on both sides. The route runs to
    :data:`END_SHORT` before the wall's face. A leg is cut only where that end lies past
    everything the route does on the leg (its steps aside round obstacles: an obstacle just past
    a corner can stand near the end of a short leg, and a tight ring's leg can be shorter than its
    corners' reach) and the cut route keeps ``MIN_GAP / 2`` from everything; where the drawn leg
    does not take the cut, the next one that does is cut. The layout comes back unchanged where no
    leg takes one.
    """
    drawn = int(rng.integers(0, len(layout.centre)))
    for k in range(len(layout.centre)):
        cut = _cut_leg(layout, (drawn + k) % len(layout.centre))
        if cut is not None:
            return cut
    return layout


def _cut_leg(layout: Layout, leg: int) -> Layout | None:
    """The layout cut at the end of leg ``leg``'s straight part (:func:`open_route`), or None where
    the route's end would not lie past its last point on the leg or would pass too near anything."""
    centre, n = layout.centre, len(layout.centre)
    a, length, d, normal = _leg_axes(centre, leg)
    at = a + (length - _corner_reach(layout.width, layout.turns[(leg + 1) % n]) - 0.1) * d
    half = normal * (layout.width / 2 + WALL_THICKNESS)
    # the route up to the next corner (it holds every corner as it is, then the leg's detours)
    stop = _route_index(layout.route, centre[(leg + 1) % n]) if leg < n - 1 else len(layout.route)
    end = at - (WALL_THICKNESS / 2 + END_SHORT) * d
    if float(np.dot(end - layout.route[stop - 1], d)) <= 0.0:
        return None
    route = np.concatenate([layout.route[:stop], end[None]])
    cut = dataclasses.replace(layout, route=route, cut=np.stack([at - half, at + half]))
    return cut if _keeps_clear(cut) else None


def random_layout(rng: np.random.Generator, obstacles: bool | None = None,
                  dead_ends: bool | None = None, tight: bool = False) -> Layout:
    """Draw a :class:`Layout`; see :func:`random_world`.

    A ``tight`` ring has more corners (rectilinear: 6-12, free: 5-9, one to four of them turning
    against the ring) on legs with no straight wall between their bends and at most
    :data:`TIGHT_LEG_EXTRA` more, and may hold steps (two corners turning opposite ways, each by at
    most 90 degrees) whose outer legs are nearer than two walls and their solid: such legs are
    never side by side, so nothing lies between them to keep apart.
    """
    width = float(rng.uniform(*WIDTH))
    rectilinear = bool(rng.random() < 0.5)
    centre = _centre_line(rng, width, rectilinear, tight)
    if rng.random() < 0.5:  # drive it clockwise: every left-hand corner becomes a right-hand one
        centre = centre[::-1].copy()
    obstacles = bool(rng.random() < 0.6) if obstacles is None else obstacles
    dead_ends = bool(rng.random() < 0.5) if dead_ends is None else dead_ends
    ends, obs, route = _features(rng, centre, width, obstacles, dead_ends)
    return Layout(centre, width, float(rng.uniform(*HEIGHT)), rectilinear, ends, obs, route, tight=tight)


def build_world(layout: Layout, name: str = "random") -> World:
    """The world of a layout: its walls, obstacles, route and a start pose on the first leg."""
    route = layout.route
    heading = math.atan2(*(route[1] - route[0])[::-1])
    start = route[0] + 0.4 * (route[1] - route[0]) / np.linalg.norm(route[1] - route[0])
    if layout.cut is not None:  # an open route's progress counts from the start, as the straight corridor's
        route = np.concatenate([start[None], route[1:]])
    against = int((layout.turns * (-1 if layout.clockwise else 1) < 0).sum())  # right-hand corners of a CCW ring
    data = World(
        name=name,
        walls=tuple(_walls(layout)),
        start_poses=((float(start[0]), float(start[1]), heading),),
        route=tuple((float(x), float(y)) for x, y in route),
        loop=layout.cut is None,
        obstacles=layout.obstacles,
        description=(f"random {'tight ' if layout.tight else ''}{'rectilinear' if layout.rectilinear else 'free'} ring"
                     f"{'' if layout.cut is None else ' cut into an open route that ends at a wall'}, "
                     f"{'clockwise' if layout.clockwise else 'counter-clockwise'}, {len(layout.centre)} corners "
                     f"({against} turning against the ring), {layout.width:.2f} m wide, "
                     f"{len(layout.obstacles)} obstacles, {len(layout.dead_ends)} dead ends"),
    ).to_dict()
    return parse_world(data, source=f"<random world {name}>")  # the same validation as a file


# -- the centre line ------------------------------------------------------------------------------
def _centre_line(rng, width: float, rectilinear: bool, tight: bool = False) -> np.ndarray:
    """Counter-clockwise corners of a closed centre line that fits the rules (drawn until one does)."""
    for _ in range(10_000):
        turn = _draw_turns(rng, rectilinear, tight)
        if turn is None:
            continue
        heading = np.cumsum(np.radians(turn))
        legs = np.stack([np.cos(heading), np.sin(heading)], axis=1)  # leg i follows the turn at corner i
        # Each leg must hold both corners' wall offsets and (but on a tight ring) a straight part between them.
        reach = _corner_reach(width, turn)
        least = reach + np.roll(reach, -1) + (0.0 if tight else CORNER_STRAIGHT)
        length = least + rng.uniform(*(TIGHT_LEG_EXTRA if tight else LEG_EXTRA), len(turn))
        # Close the ring: the nearest lengths whose legs sum to zero (a least-squares projection).
        a = legs.T
        length = length - a.T @ np.linalg.solve(a @ a.T, a @ length)
        if (length < least).any():
            continue
        # Corner i starts leg i; the last leg ends back at corner 0.
        corners = np.concatenate([[np.zeros(2)], np.cumsum(legs * length[:, None], axis=0)])[:-1]
        if _fits(corners, width, steps=tight) and length.sum() <= 60.0 and (not tight or _walls_apart(corners, width)):
            return corners - corners.min(axis=0) + 1.0
    raise RuntimeError("no random ring fits the rules in 10,000 draws")  # never seen; a bug if it happens


def _draw_turns(rng, rectilinear: bool, tight: bool = False) -> np.ndarray | None:
    """Signed turns (degrees) that sum to one full left turn, or None if a draw missed the ranges."""
    if rectilinear:
        right = int(rng.integers(1, 5) if tight else rng.integers(0, 3))
        turn = np.array([90.0] * (4 + right) + [-90.0] * right)
    else:
        n = int(rng.integers(5, 10) if tight else rng.integers(4, 8))
        right = int(rng.integers(1, 4)) if tight else int(rng.integers(0, 3)) if n >= 5 else 0
        low, high = 180.0 - CORNER_ANGLE[1], 180.0 - CORNER_ANGLE[0]
        negative = rng.uniform(low, high, right)
        positive = rng.uniform(low, high, n - right)
        positive *= (360.0 + negative.sum()) / positive.sum()
        if positive.min() < low or positive.max() > high:
            return None
        turn = np.concatenate([positive, -negative])
    return rng.permutation(turn)


def _legs_apart(n: int):
    """The pairs ``(i, j)``, ``i < j``, of a closed ring's ``n`` legs that share no corner."""
    for i in range(n):
        for j in range(i + 2, n):
            if not (i == 0 and j == n - 1):  # legs 0 and n - 1 share corner 0
                yield i, j


def _fits(corners: np.ndarray, width: float, steps: bool = False) -> bool:
    """Whether legs that do not share a corner keep two walls and ``SOLID_BETWEEN`` apart; with
    ``steps``, but for the two legs either side of a step (a leg whose two corners turn opposite
    ways, neither by more than 90 degrees), which lie one beyond the other, never side by side."""
    n = len(corners)
    apart = width + 2 * WALL_THICKNESS + SOLID_BETWEEN
    turn = turns(corners) if steps else None
    for i, j in _legs_apart(n):
        middle = i + 1 if j == i + 2 else (j + 1) % n if i + n - j == 2 else None
        if (steps and middle is not None and turn[middle] * turn[(middle + 1) % n] < 0
                and max(abs(turn[middle]), abs(turn[(middle + 1) % n])) <= 90.0 + 1e-6):
            continue
        if _segment_gap(corners[i], corners[(i + 1) % n], corners[j], corners[(j + 1) % n]) < apart:
            return False
    return True


def _walls_apart(corners: np.ndarray, width: float) -> bool:
    """Whether neither wall's back face crosses itself: a wall's corners reach further from the
    centre line than :func:`_fits`'s gap between legs allows for (a sharp corner's outer side, two
    corners facing each other diagonally). Checked on tight rings only; the usual rings keep their
    draws (the shipped policies trained on them), about one in 150 with two walls touching there."""
    n = len(corners)
    faces = [_offset(corners, side * (width / 2 + WALL_THICKNESS)) for side in (1.0, -1.0)]
    return not any(_segment_gap(face[i], face[(i + 1) % n], face[j], face[(j + 1) % n]) <= 0.0
                   for face in faces for i, j in _legs_apart(n))


# -- dead ends, obstacles and the route -----------------------------------------------------------
def _features(rng, centre: np.ndarray, width: float, obstacles: bool, dead_ends: bool):
    """Dead ends and obstacles in slots along the straight parts of the legs; the route through them."""
    n = len(centre)
    reach = _corner_reach(width, turns(centre))
    ends: list[DeadEnd] = []
    obs: list[Obstacle] = []
    route: list[np.ndarray] = []
    for i in range(n):
        a, length, d, normal = _leg_axes(centre, i)
        route.append(a)
        straight_from, straight_to = reach[i] + 0.3, length - reach[(i + 1) % n] - 0.3
        slots = int((straight_to - straight_from) // SLOT)
        last_was_obstacle = False  # no two obstacles in a row: the route would have to slalom
        for k in range(slots):
            mid = straight_from + (k + 0.5) * SLOT + (straight_to - straight_from - slots * SLOT) / 2
            roll = rng.random()
            end = _dead_end(rng, centre, width, i, mid, ends) if dead_ends and roll < 0.3 and len(ends) < 2 else None
            if end is not None:
                ends.append(end)
            elif obstacles and 0.3 <= roll < 0.8 and not last_was_obstacle:
                obstacle, lateral = _obstacle(rng, width, a + mid * d, d, normal)
                obs.append(obstacle)
                route += [a + (mid - DETOUR) * d + lateral * normal, a + (mid + DETOUR) * d + lateral * normal]
                last_was_obstacle = True
                continue
            last_was_obstacle = False
    return tuple(ends), tuple(obs), np.asarray(route)


def _dead_end(rng, centre: np.ndarray, width: float, leg: int, along: float, others: list[DeadEnd]):
    """A dead end off ``leg`` at ``along`` that keeps clear of the rest of the ring, or None."""
    n = len(centre)
    side_width = float(rng.uniform(WIDTH[0], min(WIDTH[1], SLOT - 2 * WALL_THICKNESS - 0.6)))
    depth = float(rng.uniform(1.5, 4.0))
    for side in rng.permutation([1.0, -1.0]):
        end = DeadEnd(leg, along, float(side), side_width, depth)
        p, q = _dead_end_axis(centre, width, end)
        ok = all(
            _segment_gap(p, q, centre[j], centre[(j + 1) % n]) >= (side_width + width) / 2 + 2 * WALL_THICKNESS + SOLID_BETWEEN
            for j in range(n) if j != leg
        ) and all(
            _segment_gap(p, q, *_dead_end_axis(centre, width, o)) >= (side_width + o.width) / 2 + 2 * WALL_THICKNESS + SOLID_BETWEEN
            for o in others
        )
        if ok:
            return end
    return None


def _dead_end_axis(centre: np.ndarray, width: float, end: DeadEnd) -> tuple[np.ndarray, np.ndarray]:
    """The dead end's centre line, from the ring's wall face to its end wall's face."""
    a, b = centre[end.leg], centre[(end.leg + 1) % len(centre)]
    d = (b - a) / np.linalg.norm(b - a)
    normal = end.side * np.array([-d[1], d[0]])
    mouth = a + end.along * d + normal * width / 2
    return mouth, mouth + normal * end.depth


def _obstacle(rng, width: float, at: np.ndarray, d: np.ndarray, normal: np.ndarray,
              gap_side: float | None = None) -> tuple[Obstacle, float]:
    """An obstacle across the corridor at ``at``, and the route's lateral offset through its free
    gap; ``gap_side`` (+1 left, -1 right of ``d``) puts that gap on that side of the obstacle
    (drawn otherwise, with the same draws, so a layout drawn without it stays as it was)."""
    height = float(rng.uniform(*HEIGHT))
    heading = math.atan2(d[1], d[0])
    if rng.random() < 0.5:
        radius = float(rng.uniform(0.15, 0.3))
        half_across = radius
        shape = dict(type="cylinder", radius=radius)
    else:
        size = (float(rng.uniform(0.3, 0.6)), float(rng.uniform(0.3, 0.6)))
        yaw = float(rng.uniform(0, math.pi / 2))
        half_across = (size[0] * abs(math.sin(yaw)) + size[1] * abs(math.cos(yaw))) / 2  # yaw from the leg
        shape = dict(type="box", size=size, yaw=heading + yaw)
    room = width - 2 * half_across - MIN_GAP  # what the obstacle can leave besides the route's gap
    if room < 0.02:  # too big for this corridor: shrink it to leave exactly the least gap and a little
        scale = (width - MIN_GAP - 0.02) / (2 * half_across)
        half_across *= scale
        if shape["type"] == "cylinder":
            shape["radius"] *= scale
        else:
            shape["size"] = (shape["size"][0] * scale, shape["size"][1] * scale)
        room = 0.02
    side = float(rng.choice([1.0, -1.0]))  # + left of the direction of travel
    mid = room >= 0.6 and rng.random() < 1 / 3
    if gap_side is not None:
        side = gap_side if mid else -gap_side
    if mid:  # mid-corridor: the route's gap on ``side``, the other >= 0.3 m
        gap = float(rng.uniform(MIN_GAP, MIN_GAP + room - 0.3))
        lateral_obstacle = side * (width / 2 - gap - half_across)
        lateral_route = side * (width / 2 - gap / 2)
    else:  # against the wall on ``side`` (0.01 m off it), the route through the gap beside it
        lateral_obstacle = side * (width / 2 - 0.01 - half_across)
        lateral_route = -side * (half_across + 0.005)
    x, y = at + lateral_obstacle * normal
    if shape["type"] == "cylinder":
        obstacle = Obstacle("cylinder", (float(x), float(y)), height, radius=shape["radius"])
    else:
        obstacle = Obstacle("box", (float(x), float(y)), height, size=shape["size"], yaw=shape["yaw"])
    return obstacle, lateral_route


# -- walls ----------------------------------------------------------------------------------------
def _walls(layout: Layout) -> list[Wall]:
    """Both walls of every leg (their centre lines offset by half the width plus half a wall), cut
    where a dead end opens, each dead end's two side walls and end wall, and an open route's end wall."""
    centre, width, height, t = layout.centre, layout.width, layout.wall_height, WALL_THICKNESS
    n = len(centre)
    offset = width / 2 + t / 2
    sides = {1.0: _offset(centre, offset), -1.0: _offset(centre, -offset)}
    walls = []
    for i in range(n):
        a, b = centre[i], centre[(i + 1) % n]
        d = (b - a) / np.linalg.norm(b - a)
        for side, poly in sides.items():
            start, end = poly[i], poly[(i + 1) % n]
            pieces, from_ = [], start
            for e in sorted((e for e in layout.dead_ends if e.leg == i and e.side == side), key=lambda e: e.along):
                half = e.width / 2 + t / 2  # out to the dead end's side walls' centre lines
                foot = start + (e.along - float(np.dot(start - a, d))) * d
                pieces.append((from_, foot - half * d))
                from_ = foot + half * d
            pieces.append((from_, end))
            walls += [_wall(p, q, height) for p, q in pieces]
    for e in layout.dead_ends:
        walls += _dead_end_walls(centre, width, e, height)
    if layout.cut is not None:
        walls.append(_wall(*layout.cut, height))
    return walls


def _dead_end_walls(centre: np.ndarray, width: float, end: DeadEnd, height: float) -> list[Wall]:
    t = WALL_THICKNESS
    a, b = centre[end.leg], centre[(end.leg + 1) % len(centre)]
    d = (b - a) / np.linalg.norm(b - a)
    normal = end.side * np.array([-d[1], d[0]])
    foot = a + end.along * d
    near, far = foot + normal * (width / 2 + t / 2), foot + normal * (width / 2 + end.depth + t / 2)
    half = end.width / 2 + t / 2
    return [_wall(near - half * d, far - half * d, height), _wall(near + half * d, far + half * d, height),
            _wall(far - half * d, far + half * d, height)]


def _wall(p: np.ndarray, q: np.ndarray, height: float) -> Wall:
    return Wall((float(p[0]), float(p[1])), (float(q[0]), float(q[1])), WALL_THICKNESS, height)


def _offset(poly: np.ndarray, distance: float) -> np.ndarray:
    """The closed polyline offset by ``distance`` to the left of its legs (negative: to the right)."""
    n = len(poly)
    lines = []
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        d = (b - a) / np.linalg.norm(b - a)
        lines.append((a + distance * np.array([-d[1], d[0]]), d))
    out = []
    for i in range(n):
        (p1, d1), (p2, d2) = lines[i - 1], lines[i]
        t = _cross(p2 - p1, d2) / _cross(d1, d2)  # where p1 + t d1 meets the line p2 + s d2
        out.append(p1 + t * d1)
    return np.asarray(out)


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _segment_gap(p1, q1, p2, q2) -> float:
    """Shortest distance between segments p1-q1 and p2-q2 (0 where they cross)."""
    def point_segment(p, a, b):
        ab = b - a
        t = min(1.0, max(0.0, float(np.dot(p - a, ab) / np.dot(ab, ab))))
        return float(np.linalg.norm(p - (a + t * ab)))

    p1, q1, p2, q2 = map(np.asarray, (p1, q1, p2, q2))
    r, s = q1 - p1, q2 - p2
    denom = _cross(r, s)
    if denom != 0:
        t, u = _cross(p2 - p1, s) / denom, _cross(p2 - p1, r) / denom
        if 0 <= t <= 1 and 0 <= u <= 1:
            return 0.0
    return min(point_segment(p1, p2, q2), point_segment(q1, p2, q2), point_segment(p2, p1, q1),
               point_segment(q2, p1, q1))
