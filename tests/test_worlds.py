"""World files: every built-in loads, any documented file loads, every malformed case is named."""

from __future__ import annotations

import copy
import json
import math

import pytest

from torchrl_explore.worlds import Route, WorldError, builtin_worlds, load_world, parse_world

GOOD = {
    "name": "mine",
    "walls": [{"from": [0, -1], "to": [6, -1], "thickness": 0.1, "height": 1.0}, {"from": [0, 1], "to": [6, 1]}],
    "obstacles": [
        {"type": "box", "center": [4, 0.5], "size": [0.4, 0.4], "yaw": 0.3, "height": 0.5},
        {"type": "cylinder", "center": [5, -0.5], "radius": 0.2, "height": 0.5},
    ],
    "start_poses": [[1.0, 0.0, 0.0]],
    "route": [[1, 0], [5.5, 0]],
    "loop": False,
}


def test_builtins_listed_and_load():
    assert builtin_worlds() == ["circular_corridor", "complex_world", "straight_corridor"]
    for name in builtin_worlds():
        world = load_world(name)
        assert world.name == name
        assert world.walls and world.start_poses and len(world.route) >= 2
    assert load_world("complex_world").obstacles and load_world("circular_corridor").loop


def test_user_file_round_trips(write_world):
    world = load_world(write_world(GOOD))
    assert [o.type for o in world.obstacles] == ["box", "cylinder"]
    assert world.walls[1].thickness == 0.1 and world.walls[1].height == 1.0  # defaults
    again = parse_world(json.loads(json.dumps(world.to_dict())))
    assert again == world


def test_unknown_key_warns(write_world):
    data = dict(GOOD, colour="blue")
    with pytest.warns(UserWarning, match="colour"):
        load_world(write_world(data))


def _mutate(path, value):
    """Copy of GOOD with the item at ``path`` (a key tuple) set to ``value`` (None deletes it)."""
    data = copy.deepcopy(GOOD)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is None:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    "path, value, key, problem",
    [
        (("walls",), None, "walls", "missing"),
        (("route",), None, "route", "missing"),
        (("start_poses",), None, "start_poses", "missing"),
        (("walls",), "a wall", "walls", "must be a list"),
        (("walls", 0, "from"), [0, "x"], "walls[0].from[1]", "must be a number"),
        (("walls", 0, "to"), [0, -1], "walls[0]", "zero length"),
        (("walls", 0, "thickness"), -0.1, "walls[0].thickness", "> 0"),
        (("walls", 1, "to"), [6, float("nan")], "walls[1].to[1]", "finite"),
        (("obstacles", 0, "type"), "sphere", "obstacles[0].type", "'box' or 'cylinder'"),
        (("obstacles", 1, "radius"), None, "obstacles[1].radius", "missing"),
        (("start_poses", 0), [0.0, -1.0, 0.0], "start_poses[0]", "inside or within"),
        (("start_poses", 0), [1.0, 0.0], "start_poses[0]", "list of 3 numbers"),
        (("route",), [[1, 0]], "route", "at least 2"),
        (("route", 1), [1, 0], "route[1]", "zero-length"),
        (("loop",), "yes", "loop", "true or false"),
        (("name",), "", "name", "non-empty"),
        # far from the origin the renderer's float32 turns depth into garbage (min depth -1e6 at 1e6 m)
        (("walls", 0, "from"), [1e6, -1], "walls[0].from[0]", "within 1000 m of the origin"),
        (("route", 1), [5.5, -2e3], "route[1][1]", "within 1000 m of the origin"),
        (("start_poses", 0), [1e4, 0.0, 0.0], "start_poses[0][0]", "within 1000 m of the origin"),
        (("obstacles", 1, "radius"), 5e3, "obstacles[1].radius", "within 1000 m of the origin"),
    ],
)
def test_malformed_world_names_file_key_problem(write_world, path, value, key, problem):
    file = write_world(_mutate(path, value), name="bad_world.json")
    with pytest.raises(WorldError) as err:
        load_world(file)
    msg = str(err.value)
    assert str(file) in msg and f"'{key}'" in msg and problem in msg


def test_not_json_and_missing_file(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("{ not json")
    with pytest.raises(WorldError, match="broken.json: not valid JSON"):
        load_world(bad)
    with pytest.raises(WorldError, match="no such world file"):
        load_world(tmp_path / "absent.json")
    with pytest.raises(WorldError, match="top level"):
        parse_world([1, 2], source="list.json")


def test_a_deeply_nested_world_file_is_one_world_error(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text('{"name": "deep", "walls": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(WorldError, match=r"deep\.json: not valid JSON \(nested too deeply"):
        load_world(deep)


def test_a_loop_route_that_closes_on_its_first_point_loads_without_the_repeat(write_world):
    from torchrl_explore.envs import CorridorEnv

    ring = load_world("circular_corridor").to_dict()
    ring["route"].append(ring["route"][0])  # the natural way to write a closed ring
    world = load_world(write_world(ring))
    assert world.route == load_world("circular_corridor").route
    assert math.isclose(Route.of(world).length, 16.4)
    env = CorridorEnv(world)
    try:
        env.reset(seed=0)
        for _ in range(3):
            _, _, terminated, _, info = env.step(1)
            assert not terminated and math.isfinite(info["progress"]) and info["progress"] > 0
    finally:
        env.close()
    with pytest.raises(ValueError, match="zero-length segment"):
        Route([[0, 0], [4, 0], [4, 2], [0, 2], [0, 0]], loop=True)


def test_route_projection_progress_and_wrap():
    route = Route([[0, 0], [4, 0], [4, 2], [0, 2]], loop=True)
    assert route.length == pytest.approx(12.0)
    p = route.project((2.0, 0.3))
    assert p.s == pytest.approx(2.0) and p.lateral == pytest.approx(0.3) and p.heading == pytest.approx(0.0)
    assert route.project((2.0, -0.3)).lateral == pytest.approx(-0.3)
    x, y, heading = route.point_at(13.0)  # wraps to s = 1 on the first leg
    assert (x, y) == pytest.approx((1.0, 0.0)) and heading == pytest.approx(0.0)
    assert route.advance(11.5, 0.5) == pytest.approx(1.0)  # across the seam, forwards
    assert route.advance(0.5, 11.5) == pytest.approx(-1.0)
    open_route = Route([[0, 0], [3, 0]], loop=False)
    assert open_route.point_at(10.0)[:2] == pytest.approx((3.0, 0.0))
    assert open_route.advance(2.0, 1.0) == -1.0
    assert math.isclose(Route.of(load_world("circular_corridor")).length, 16.4)


def test_progress_jumps_ahead_inside_a_bend_and_stands_still_outside_it():
    """What the progress reward pays at a bend (EnvConfig.reward): the nearest route point leaps by
    twice the robot's distance inside the corner as it crosses the bisector, and stays at the corner
    while the robot drives round outside it."""
    route = Route([[0, 0], [4, 0], [4, 4]], loop=False)  # a left-hand bend at (4, 0)
    before, after = route.project((3.7 - 1e-6, 0.3)).s, route.project((3.7 + 1e-6, 0.3)).s
    assert before == pytest.approx(3.7) and after == pytest.approx(4.3)
    outside = [route.project(xy).s for xy in ((4.2, -0.3), (4.3, -0.2), (4.3, 0.0))]
    assert outside == pytest.approx([4.0, 4.0, 4.0])


def test_mirror_world_shows_the_robot_the_flip_of_every_frame_and_turns_its_rings_round():
    """The mirror image of a clockwise ring is counter-clockwise, mirroring twice gives the world
    back, and a robot placed at the mirrored pose sees the left-right flip of the original frame."""
    import dataclasses

    import numpy as np
    import torch
    from tensordict import TensorDict

    from torchrl_explore.batched import BatchedCorridorEnv
    from torchrl_explore.worlds import mirror_world
    from torchrl_explore.worlds.generate import turns

    world = load_world("complex_world")
    x, y, yaw = world.start_poses[0]
    world = dataclasses.replace(world, start_poses=((x, y, yaw + 0.5),))  # a view off the axis
    mirrored = mirror_world(world)
    back = mirror_world(mirrored)
    for key in ("walls", "obstacles", "start_poses", "route"):
        np.testing.assert_allclose(np.array(_numbers(back.to_dict()[key])), np.array(_numbers(world.to_dict()[key])),
                                   atol=1e-9)
    assert mirrored.source == f"{world.source} (mirrored)" and back.source.endswith("(mirrored) (mirrored)")
    route, route_m = np.array(world.route), np.array(mirrored.route)
    assert world.loop and np.sign(turns(route).sum()) == -np.sign(turns(route_m).sum())

    def first_frame(w):
        env = BatchedCorridorEnv(w, num_envs=1, start="fixed")
        return env.reset(TensorDict({"start_pose": torch.tensor([w.start_poses[0]])}, [1]))["depth"][0]

    frame, frame_m = first_frame(world), first_frame(mirrored)
    assert (frame - frame_m.flip(-1)).abs().mean() < 0.05  # the flip, to a column of the camera's centre
    assert (frame - frame_m).abs().mean() > 0.2  # and not the same view


def _numbers(value):
    """Every number of a world file's entry, flattened (strings such as an obstacle's type left out)."""
    if isinstance(value, dict):
        return [n for v in value.values() for n in _numbers(v)]
    if isinstance(value, (list, tuple)):
        return [n for v in value for n in _numbers(v)]
    return [float(value)] if isinstance(value, (int, float)) and not isinstance(value, bool) else []
