"""Random worlds: what buildings have (both directions, right-hand corners, widths, corner angles,
dead ends, obstacles anywhere across the corridor, heights), checked over many seeds on the built
world, and that the expert laps them in the pybullet env."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_explore.envs import CorridorEnv
from torchrl_explore.teleop import Expert
from torchrl_explore.worlds import Route, clearance, parse_world
from torchrl_explore.worlds.generate import (
    CORNER_ANGLE,
    CORNER_STRAIGHT,
    HEIGHT,
    MIN_GAP,
    WALL_THICKNESS,
    WIDTH,
    PAST_CORNER,
    RUN_SPACING,
    SOLID_BETWEEN,
    _corner_reach,
    _segment_gap,
    build_world,
    obstacle_past_corner,
    open_route,
    random_layout,
    random_world,
    route_clearance,
    slalom,
    training_pool,
)

SEEDS = range(80)


@pytest.fixture(scope="module")
def drawn():
    """(layout, world) of each seed."""
    return [(layout, build_world(layout)) for layout in (random_layout(np.random.default_rng(s)) for s in SEEDS)]


def test_worlds_are_valid_and_seeded(drawn):
    assert random_world(np.random.default_rng(5)) == drawn[5][1]
    assert len({w.route for _, w in drawn}) == len(drawn)
    for _, world in drawn:
        assert world.loop and parse_world(world.to_dict()) == world
    assert any(world.obstacles for _, world in drawn) and any(not world.obstacles for _, world in drawn)
    plain = random_layout(np.random.default_rng(9), obstacles=False, dead_ends=False)  # seed 9 has both
    assert drawn[9][0].obstacles and drawn[9][0].dead_ends and not plain.obstacles and not plain.dead_ends


def test_both_directions_right_and_left_hand_corners_and_the_angle_range(drawn):
    layouts = [layout for layout, _ in drawn]
    assert {layout.clockwise for layout in layouts} == {True, False}
    # Non-convex rings: corners that turn against the ring's direction, in rings of both directions.
    against = [layout.clockwise for layout in layouts if (np.sign(layout.turns) != np.sign(layout.turns.sum())).any()]
    assert True in against and False in against
    angles = np.concatenate([layout.corner_angles() for layout in layouts])
    assert angles.min() >= CORNER_ANGLE[0] - 1e-6 and angles.max() <= CORNER_ANGLE[1] + 1e-6
    assert angles.min() < 70 and angles.max() > 140  # the whole range is drawn, not just rectangles
    assert any(layout.rectilinear for layout in layouts) and not all(layout.rectilinear for layout in layouts)
    for layout, world in drawn:  # one simple ring (its turns add up to one full turn), its route on the centre line
        assert abs(layout.turns.sum()) == pytest.approx(360.0)
        assert all(Route.of(world).project(c).lateral == pytest.approx(0.0, abs=1e-9) for c in layout.centre)


def test_widths_and_heights_span_their_ranges(drawn):
    widths = [layout.width for layout, _ in drawn]
    assert WIDTH[0] <= min(widths) < 1.6 and 2.4 < max(widths) <= WIDTH[1]
    walls = [w.height for _, world in drawn for w in world.walls]
    things = [o.height for _, world in drawn for o in world.obstacles]
    for heights in (walls, things):
        assert HEIGHT[0] <= min(heights) < 0.6 and 1.7 < max(heights) <= HEIGHT[1]


def test_the_route_keeps_half_the_least_gap_from_everything(drawn):
    """Every passage the route takes, beside obstacles and round corners, is at least 0.9 m wide."""
    for layout, world in drawn:
        assert route_clearance(world) >= MIN_GAP / 2 - 1e-3, world.description


def _free_runs(world, centre, direction, half: float) -> list[float]:
    """Lengths (metres) of the free stretches of the line ``centre`` ± ``half`` ``direction``."""
    step, runs, run = 0.01, [], 0
    for u in np.arange(-half + step / 2, half, step):
        if clearance(world, centre + u * direction) > 0:
            run += 1
        elif run:
            runs, run = runs + [run * step], 0
    return runs + [run * step] if run else runs


def _leg_frame(layout, xy):
    """The foot of ``xy`` on the nearest leg of the centre line, and that leg's left normal."""
    n = len(layout.centre)
    legs = [(layout.centre[i], layout.centre[(i + 1) % n]) for i in range(n)]

    def distance(leg):
        a, b = leg
        t = np.clip(np.dot(xy - a, b - a) / np.dot(b - a, b - a), 0, 1)
        return float(np.linalg.norm(xy - (a + t * (b - a))))

    a, b = min(legs, key=distance)
    d = (b - a) / np.linalg.norm(b - a)
    return a + np.dot(xy - a, d) * d, np.array([-d[1], d[0]])


def test_obstacles_stand_against_either_wall_or_in_mid_corridor(drawn):
    kinds = set()
    for layout, world in drawn:
        for obstacle in world.obstacles:
            xy = np.asarray(obstacle.center)
            foot, normal = _leg_frame(layout, xy)
            # Wall face to wall face; a sliver under 0.1 m (an obstacle set 1 cm off its wall) is no gap.
            runs = [r for r in _free_runs(world, foot, normal, layout.width / 2) if r >= 0.1]
            assert max(runs) >= MIN_GAP - 0.02, (world.description, obstacle, runs)
            kinds.add("mid" if len(runs) == 2 else "left" if np.dot(xy - foot, normal) > 0 else "right")
    assert kinds == {"left", "right", "mid"}


def test_dead_ends_open_off_the_ring_and_end_in_a_wall(drawn):
    from torchrl_explore.worlds.generate import _dead_end_axis

    ends = 0
    for layout, world in drawn:
        for end in layout.dead_ends:
            mouth, far = _dead_end_axis(layout.centre, layout.width, end)
            axis = (far - mouth) / end.depth
            across = np.array([-axis[1], axis[0]])
            # Open: the side corridor's own width is free along it, from the ring's wall line on.
            for u in (0.05, end.depth / 2, end.depth - 0.3):
                assert clearance(world, mouth + u * axis) == pytest.approx(min(end.width / 2, end.depth - u), abs=0.02)
                assert _free_runs(world, mouth + u * axis, across, end.width / 2 + WALL_THICKNESS) == [
                    pytest.approx(end.width, abs=0.02)]
            # Closed: the end wall stands right behind its face.
            assert clearance(world, far + 0.5 * WALL_THICKNESS * axis) < 0
            ends += 1
    assert ends >= 10


def _along_cut_leg(cut) -> np.ndarray:
    """Unit direction of the leg an open route ends on: the cut wall's normal, pointing into it."""
    across = cut.cut[1] - cut.cut[0]
    return np.array([across[1], -across[0]]) / np.linalg.norm(across)


def test_an_open_route_ends_before_a_wall_across_the_corridor_and_keeps_its_passages_free(drawn):
    """Cut where a leg's straight part ends: a wall stands END_SHORT past the route's end across
    the whole corridor, the route starts at the start pose, and every passage on it stays free."""
    from torchrl_explore.worlds.generate import END_SHORT

    first_leg = set()
    for seed, (layout, _) in enumerate(drawn[:40]):
        cut = open_route(layout, np.random.default_rng(seed))
        world = build_world(cut)
        route = Route.of(world)
        assert not world.loop and route.length < Route.of(build_world(layout)).length
        assert route.point_at(0.0)[:2] == pytest.approx(world.start_poses[0][:2])
        d = _along_cut_leg(cut)
        end = np.array(route.point_at(route.length)[:2])
        assert clearance(world, end + (END_SHORT + 0.5 * WALL_THICKNESS) * d) < 0, world.description  # in the wall
        assert clearance(world, end) == pytest.approx(min(END_SHORT, layout.width / 2), abs=0.01)
        assert _free_runs(world, end + 0.5 * d, np.array([-d[1], d[0]]), layout.width / 2 + WALL_THICKNESS) == [
            pytest.approx(layout.width, abs=0.02)], world.description  # the corridor runs up to it, unobstructed
        assert route_clearance(world) >= MIN_GAP / 2 - 1e-3, world.description
        first_leg.add(len(world.route) == 2)
    assert first_leg == {True, False}  # ends on the first leg (a straight dead end) and on later ones


@pytest.mark.parametrize("kind", ["tight", "corner_obstacle"])
def test_an_open_route_ends_past_its_last_step_aside_and_keeps_clear_of_everything(kind):
    """Where the drawn leg cannot take the cut (a tight ring's leg shorter than its corners'
    reach, an obstacle just past a corner near a short leg's end), another leg is cut: the route
    never turns back to its end, nor passes within MIN_GAP / 2 of anything."""
    for seed in range(60):
        rng = np.random.default_rng(seed)
        layout = random_layout(rng, tight=kind == "tight")
        if kind == "corner_obstacle":
            layout = obstacle_past_corner(layout, rng)
        cut = open_route(layout, rng)
        assert cut.cut is not None, seed
        d = _along_cut_leg(cut)
        assert np.dot(cut.route[-1] - cut.route[-2], d) > 0, seed
        assert route_clearance(build_world(cut)) >= MIN_GAP / 2 - 1e-3, seed


def test_a_pool_with_open_routes_holds_the_same_rings_and_that_share_cut():
    rings, mixed = training_pool(4, 60), training_pool(4, 60, open_routes=0.25)
    cut = [not w.loop for w in mixed]
    assert all(r.loop for r in rings) and 8 <= sum(cut) <= 22
    for ring, world, is_cut in zip(rings, mixed, cut):
        walls = world.to_dict()["walls"]
        assert (walls[:-1] if is_cut else walls) == ring.to_dict()["walls"]
    assert training_pool(4, 20, open_routes=0.25) == mixed[:20]
    with pytest.raises(ValueError, match="open_routes is a share"):
        training_pool(4, 2, open_routes=1.5)


def _on_leg(layout, leg: int, xy) -> tuple[float, float] | None:
    """(along, across) of a point in leg ``leg``'s frame, or None where the leg does not hold it."""
    centre, n = layout.centre, len(layout.centre)
    a, b = centre[leg], centre[(leg + 1) % n]
    d = (b - a) / np.linalg.norm(b - a)
    along, across = np.dot(np.asarray(xy) - a, d), np.dot(np.asarray(xy) - a, [-d[1], d[0]])
    return (float(along), float(across)) if 0 <= along <= np.linalg.norm(b - a) and abs(across) < layout.width / 2 else None


def _added_obstacles(drawn, add) -> list:
    """(layout, ``add(layout, rng)``) for each drawn layout that ``add`` gave obstacles to, checked to
    keep the layout's walls and obstacles and the route's 0.45 m."""
    added = []
    for seed, (layout, world) in enumerate(drawn):
        more = add(layout, np.random.default_rng(seed))
        if more is layout:
            continue
        built = build_world(more)
        assert more.obstacles[: len(layout.obstacles)] == layout.obstacles and len(more.obstacles) > len(layout.obstacles)
        assert built.walls == world.walls and route_clearance(built) >= MIN_GAP / 2 - 1e-3, built.description
        added.append((layout, more))
    return added


def test_an_obstacle_past_a_corner_stands_where_the_slots_never_put_one_and_the_route_passes_it(drawn):
    """One more obstacle PAST_CORNER past a corner's bend (not on the start's leg), nearer the
    corner than any slot's obstacle can be; the walls stay, the route keeps its 0.45 m."""
    from torchrl_explore.worlds.generate import SLOT, _corner_reach

    added = _added_obstacles(drawn[:30], obstacle_past_corner)
    for layout, near in added:
        assert len(near.obstacles) == len(layout.obstacles) + 1
        reach = _corner_reach(near.width, near.turns)
        new = near.obstacles[-1].center
        leg = next((i for i in range(1, len(near.centre)) if _on_leg(near, i, new)), None)  # the leg it stands on
        assert leg is not None, f"the new obstacle is on no leg but the first: {build_world(near).description}"
        along = _on_leg(near, leg, new)[0]
        assert reach[leg] + PAST_CORNER[0] - 1e-6 <= along <= reach[leg] + PAST_CORNER[1] + 1e-6
        assert along < reach[leg] + 0.3 + SLOT / 2  # a slot's obstacle stands at least this far
    assert len(added) >= 25


def test_a_pool_with_corner_obstacles_holds_the_same_walls_and_cuts():
    plain, near = training_pool(4, 40, open_routes=0.25), training_pool(4, 40, open_routes=0.25, corner_obstacles=0.5)
    more = [len(b.obstacles) - len(a.obstacles) for a, b in zip(plain, near)]
    assert [a.walls for a in plain] == [b.walls for b in near] and set(more) == {0, 1} and 10 <= sum(more) <= 30
    assert all(a.obstacles == b.obstacles[: len(a.obstacles)] for a, b in zip(plain, near))
    assert training_pool(4, 10, open_routes=0.25, corner_obstacles=0.5) == near[:10]
    with pytest.raises(ValueError, match="corner_obstacles is a share"):
        training_pool(4, 2, corner_obstacles=2.0)


def test_a_slalom_puts_obstacles_in_a_row_on_one_leg_and_the_route_weaves_through_them(drawn):
    """Two or three more obstacles on one leg (not the start's), RUN_SPACING apart, the first
    PAST_CORNER past the bend, the route passing them on alternate sides; the walls stay, the
    route keeps its 0.45 m and reaches every gap in order along the leg."""
    added = _added_obstacles(drawn[:40], slalom)
    for layout, run in added:
        new = run.obstacles[len(layout.obstacles):]
        assert len(new) in (2, 3)
        leg = next(i for i in range(len(run.centre)) if _on_leg(run, i, new[0].center))
        frames = [_on_leg(run, leg, o.center) for o in new]
        assert leg > 0 and None not in frames
        along = np.array([f[0] for f in frames])
        spacing = np.diff(along)
        assert np.allclose(spacing, spacing[0]) and RUN_SPACING[0] - 1e-6 <= spacing[0] <= RUN_SPACING[1] + 1e-6
        reach = _corner_reach(run.width, run.turns)
        assert reach[leg] + PAST_CORNER[0] - 1e-6 <= along[0] <= reach[leg] + PAST_CORNER[1] + 1e-6
        start = next(j for j, p in enumerate(run.route) if np.array_equal(p, run.centre[leg]))
        steps = [_on_leg(run, leg, p) for p in run.route[start + 1: start + 1 + 2 * len(new)]]
        assert None not in steps and np.all(np.diff([s[0] for s in steps]) > 0)  # the gaps, in order along the leg
        for k in range(len(new)):  # the route passes each obstacle on one side, the next on the other
            passing = np.sign(steps[2 * k][1] - frames[k][1])
            assert passing == np.sign(steps[2 * k + 1][1] - frames[k][1])
            if k:
                assert passing == -np.sign(steps[2 * k - 2][1] - frames[k - 1][1])
    assert len(added) >= 20
    tight_ring = random_layout(np.random.default_rng(0), tight=True)
    assert slalom(tight_ring, np.random.default_rng(0)) is tight_ring  # no straight part for one


def test_a_pool_with_obstacle_runs_holds_the_same_walls_and_cuts():
    plain, runs = training_pool(4, 40, open_routes=0.25), training_pool(4, 40, open_routes=0.25, obstacle_runs=0.6)
    more = [len(b.obstacles) - len(a.obstacles) for a, b in zip(plain, runs)]
    assert [a.walls for a in plain] == [b.walls for b in runs] and set(more) <= {0, 2, 3} and sum(m > 0 for m in more) >= 8
    assert all(a.obstacles == b.obstacles[: len(a.obstacles)] for a, b in zip(plain, runs))
    assert training_pool(4, 10, open_routes=0.25, obstacle_runs=0.6) == runs[:10]
    # On an open route the slalom keeps off the leg the route ends on, where the cut knows nothing of it.
    cut, both = training_pool(0, 60, open_routes=1.0), training_pool(0, 60, open_routes=1.0, obstacle_runs=1.0)
    assert sum(len(b.obstacles) > len(a.obstacles) for a, b in zip(cut, both)) >= 10
    assert all(route_clearance(w) >= MIN_GAP / 2 - 1e-3 for w in both)
    with pytest.raises(ValueError, match="obstacle_runs is a share"):
        training_pool(4, 2, obstacle_runs=-0.5)


def _walls_cross(world) -> bool:
    """Whether two walls cross or overlap anywhere but where they meet end to end."""
    ends = [(np.asarray(w.start), np.asarray(w.end)) for w in world.walls]
    for i, (p, q) in enumerate(ends):
        for r, s in ends[i + 1:]:
            if _segment_gap(p, q, r, s) < 1e-9 and min(np.linalg.norm(a - b) for a in (p, q) for b in (r, s)) > 1e-6:
                return True
    return False


@pytest.fixture(scope="module")
def tight():
    """(layout, world) of tight rings, 40 seeds."""
    return [(layout, build_world(layout)) for layout in (random_layout(np.random.default_rng(s), tight=True) for s in range(40))]


def test_tight_rings_hold_steps_and_short_legs_the_usual_rings_never_do(drawn, tight):
    """Tight rings: more corners, legs with no straight wall between their bends, and steps (two
    corners turning opposite ways) whose outer legs are nearer than two walls and their solid; the
    walls never cross, and the route keeps its 0.45 m."""

    def nearest_step(layout) -> float:  # the least gap between legs i and i + 2 across a step
        c, n, turn = layout.centre, len(layout.centre), layout.turns
        return min((_segment_gap(c[i], c[(i + 1) % n], c[(i + 2) % n], c[(i + 3) % n]) for i in range(n)
                    if turn[(i + 1) % n] * turn[(i + 2) % n] < 0), default=np.inf)

    def least_straight(layout) -> float:  # the shortest straight wall between two bends
        c, n = layout.centre, len(layout.centre)
        reach = _corner_reach(layout.width, layout.turns)
        return min(np.linalg.norm(c[(i + 1) % n] - c[i]) - reach[i] - reach[(i + 1) % n] for i in range(n))

    apart = lambda layout: layout.width + 2 * WALL_THICKNESS + SOLID_BETWEEN  # noqa: E731
    for layouts, is_tight in ((drawn, False), (tight, True)):
        for layout, world in layouts:
            assert world.loop and parse_world(world.to_dict()) == world
            assert ("tight" in world.description) == is_tight
            assert route_clearance(world) >= MIN_GAP / 2 - 1e-3, world.description
            assert abs(layout.turns.sum()) == pytest.approx(360.0)
    for layout, world in tight:
        assert not _walls_cross(world), world.description
    usual = [layout for layout, _ in drawn]
    assert all(nearest_step(layout) >= apart(layout) for layout in usual)
    assert min(least_straight(layout) for layout in usual) >= CORNER_STRAIGHT - 1e-6
    layouts = [layout for layout, _ in tight]
    assert sum(nearest_step(layout) < apart(layout) for layout in layouts) >= 20
    assert sum(least_straight(layout) < CORNER_STRAIGHT for layout in layouts) >= 20
    assert max(len(layout.centre) for layout in layouts) == 12
    assert max(len(layout.centre) for layout in usual) <= 8
    assert {layout.rectilinear for layout in layouts} == {True, False}


def test_a_pool_with_tight_bends_holds_the_other_worlds_as_they_were():
    plain, mixed = training_pool(4, 40, open_routes=0.25), training_pool(4, 40, open_routes=0.25, tight_bends=0.5)
    is_tight = ["tight" in w.description for w in mixed]
    assert 10 <= sum(is_tight) <= 30
    assert [a for a, t in zip(plain, is_tight) if not t] == [b for b, t in zip(mixed, is_tight) if not t]
    assert training_pool(4, 10, open_routes=0.25, tight_bends=0.5) == mixed[:10]
    with pytest.raises(ValueError, match="tight_bends is a share"):
        training_pool(4, 2, tight_bends=1.5)


def test_the_expert_laps_a_tight_cross_shaped_ring():
    world = random_world(np.random.default_rng(6), tight=True)
    assert "12 corners (4 turning against the ring)" in world.description
    _expert_lap(world, 6)


def test_the_expert_laps_a_world_with_an_obstacle_past_a_corner():
    world = random_world(np.random.default_rng(7), corner_obstacle=True)
    assert len(world.obstacles) == len(random_world(np.random.default_rng(7)).obstacles) + 1
    _expert_lap(world, 7)


def test_the_expert_weaves_through_a_slalom():
    world = random_world(np.random.default_rng(9), obstacles=False, obstacle_run=True)
    assert len(world.obstacles) >= 2
    _expert_lap(world, 9)


def test_the_expert_drives_an_open_route_to_its_end():
    from torchrl_explore.control.evaluation import REACHED_END

    world = random_world(np.random.default_rng(9), open_end=True)
    env = CorridorEnv(world, max_episode_steps=2000)
    _, info = env.reset(seed=0)
    expert, length = Expert(world), env.route.length
    for _ in range(2000):
        _, _, terminated, _, info = env.step(expert.act(info["pose"]))
        if terminated:
            break
    env.close()
    assert info["progress"] >= REACHED_END * length, (world.description, info)


def _expert_laps(seed: int) -> None:
    _expert_lap(random_world(np.random.default_rng(seed)), seed)


def _expert_lap(world, seed: int) -> None:
    env = CorridorEnv(world, max_episode_steps=2000)
    _, info = env.reset(seed=0)
    expert, length = Expert(world), env.route.length
    for _ in range(2000):
        _, _, terminated, _, info = env.step(expert.act(info["pose"]))
        assert not terminated, (seed, world.description, info)
        if info["progress"] >= length:
            break
    env.close()
    assert info["laps"] == 1, (seed, world.description, info)


@pytest.mark.parametrize("seed", [0, 9, 11, 34])  # a plain, a dead-end, a narrowest-gap and a 1.4 m world with obstacles
def test_expert_laps_generated_worlds(seed):
    _expert_laps(seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(100, 160))
def test_expert_laps_generated_worlds_sweep(seed):
    _expert_laps(seed)
