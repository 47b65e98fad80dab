"""The gymnasium env against the paper's episode rules, and the TorchRL wrappers around it."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torchrl_explore  # noqa: F401  (registers the ids)
from conftest import box_room
from torchrl_explore.envs import BUILTIN_IDS, FORWARD, LEFT, RIGHT, CorridorEnv, make_gym_env
from torchrl_explore.envs.corridor_env import EnvConfig, clearance_reading
from torchrl_explore.teleop import Expert
from torchrl_explore.worlds import Route, load_world


@pytest.mark.parametrize("env_id", sorted(BUILTIN_IDS))
def test_registered_ids_pass_gymnasium_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert obs["depth"].shape == (120, 160) and obs["depth"].dtype == np.float32
    assert set(info) == {"pose", "min_depth", "cause", "distance", "progress", "laps", "route_s"}
    env.close()


@pytest.mark.parametrize("env_id", sorted(BUILTIN_IDS))
def test_torchrl_gymenv_specs(env_id):
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(env_id, categorical_action_encoding=True)
    check_env_specs(env)
    env.close()


def test_torchrl_parallel_env_two_workers():
    from torchrl.envs import GymEnv, ParallelEnv
    from torchrl.envs.utils import check_env_specs

    # Both picklable forms that make a spawned worker import the package (and so register the ids).
    for factory in (functools.partial(make_gym_env, "straight_corridor"),
                    functools.partial(GymEnv, "torchrl_explore:torchrl_explore/StraightCorridor-v0",
                                      categorical_action_encoding=True)):
        env = ParallelEnv(2, factory)
        try:
            check_env_specs(env)
            rollout = env.rollout(5, break_when_any_done=False)
            assert rollout["next", "depth"].shape == (2, 5, 120, 160)
        finally:
            env.close()


def test_generic_id_loads_any_world_file(write_world):
    path = write_world(box_room(size=6.0))
    env = gym.make("torchrl_explore/Corridor-v0", world=str(path))
    assert env.unwrapped.world.name == "room"
    env.reset(seed=0)
    env.close()


def test_forward_only_reaches_straight_corridor_end_in_25_to_35_steps():
    env = CorridorEnv("straight_corridor")
    env.reset(seed=0)
    rewards = []
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(FORWARD)
        rewards.append(reward)
        if terminated or truncated:
            break
    env.close()
    assert terminated and not truncated and info["cause"] == "min_depth"
    assert 25 <= len(rewards) <= 35
    assert rewards[-1] == -50 and set(rewards[:-1]) == {1.0}
    assert sum(rewards) == pytest.approx(len(rewards) - 1 - 50)  # the paper's score: about -20


def test_circular_route_length_and_expert_laps_without_crash():
    env = CorridorEnv("circular_corridor", max_episode_steps=300)
    route = Route.of(env.world)
    step_len = env.robot_config.linear_speed * env.sim.sim_config.control_period
    assert 110 <= route.length / step_len <= 150
    info = _expert_drive(env, seed=0, steps=300)
    env.close()
    assert info["cause"] == "time_limit"
    assert info["laps"] >= 2 and info["distance"] > 1.9 * route.length


def _expert_drive(env: CorridorEnv, seed: int, steps: int) -> dict:
    """Let the expert drive one episode of up to ``steps`` steps; it must not crash. Returns the last info."""
    _, info = env.reset(seed=seed)
    expert = Expert(env.world)
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(expert.act(info["pose"]))
        assert not terminated, (env.world.description, info)
        if truncated:
            break
    return info


def test_complex_world_expert_avoids_obstacles():
    env = CorridorEnv("complex_world", max_episode_steps=250)
    info = _expert_drive(env, seed=0, steps=250)
    env.close()
    assert info["laps"] >= 1


def test_cannot_keep_turning_in_the_1_8_m_corridors():
    """Only there: in the 2.4 m obstacle world a constant turn can circle for ever (test_goals.py)."""
    for world in ("straight_corridor", "circular_corridor"):
        env = CorridorEnv(world)
        env.reset(seed=0)
        for step in range(60):
            _, reward, terminated, _, info = env.step(LEFT)
            if terminated:
                break
        env.close()
        assert terminated and reward == -50 and step < 20, (world, info)


def test_obstacle_contact_and_stuck_causes(write_world):
    room = box_room(size=8.0)
    room["obstacles"] = [{"type": "box", "center": [0.9, 0.0], "size": [0.3, 2.0], "height": 0.3}]
    env = CorridorEnv(str(write_world(room)), min_depth=0.0)  # the depth rule off: the body must feel it
    env.reset(seed=0)
    for _ in range(20):
        *_, terminated, _, info = env.step(FORWARD)
        if terminated:
            break
    assert info["cause"] == "obstacle_contact"
    env.close()
    env = CorridorEnv(str(write_world(box_room(size=8.0), "open.json")), stuck_distance=10.0)
    env.reset(seed=0)
    causes = [env.step(FORWARD)[4]["cause"] for _ in range(env.config.stuck_steps)]
    assert causes == [None] * (env.config.stuck_steps - 1) + ["stuck"]
    env.close()


def test_truncation_is_not_termination():
    env = CorridorEnv("circular_corridor", max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        _, reward, terminated, truncated, info = env.step(FORWARD)
    assert truncated and not terminated and reward == 1.0 and info["cause"] == "time_limit"
    env.close()


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    frames, poses = [obs["depth"]], [info["pose"]]
    for a in actions:
        obs, *_, info = env.step(a)
        frames.append(obs["depth"])
        poses.append(info["pose"])
    return np.stack(frames), np.stack(poses)


def test_same_seed_same_trajectory_and_frames():
    actions = [1, 1, 0, 1, 2, 2, 1, 1, 0, 1] * 2
    a = CorridorEnv("circular_corridor", start="jitter")
    b = CorridorEnv("circular_corridor", start="jitter")
    fa, pa = _rollout(a, 7, actions)
    _rollout(a, 3, actions[::-1])  # a different episode in between must not leak into the next
    fa2, pa2 = _rollout(a, 7, actions)
    fb, pb = _rollout(b, 7, actions)
    for frames, poses in ((fa2, pa2), (fb, pb)):
        assert np.array_equal(frames, fa) and np.array_equal(poses, pa)
    a.close()
    b.close()


@pytest.mark.parametrize("mode", ["jitter", "route"])
def test_random_starts_differ_by_seed_and_keep_clear(mode):
    env = CorridorEnv("complex_world", start=mode)
    starts = [env.reset(seed=s)[1]["pose"] for s in range(6)]
    assert len({tuple(np.round(p, 6)) for p in starts}) == 6
    world = load_world("complex_world")
    from torchrl_explore.worlds import clearance

    assert all(clearance(world, p[:2]) >= env.config.start_clearance for p in starts)
    if mode == "route":  # spread along the route, not bunched near the fixed start
        s = [env.route.project(p[:2]).s for p in starts]
        assert max(s) - min(s) > env.route.length / 4
    env.close()


def test_reset_pose_option_and_bad_arguments():
    env = CorridorEnv("circular_corridor")
    _, info = env.reset(options={"pose": (1.0, 0.0, math.pi / 2)})
    assert info["pose"][:2] == pytest.approx([1.0, 0.0], abs=1e-3)
    with pytest.raises(ValueError, match="action must be"):
        env.step(3)
    env.close()
    with pytest.raises(TypeError, match="unexpected keyword argument 'colour'"):
        CorridorEnv("circular_corridor", colour="red")
    with pytest.raises(ValueError, match="start must be one of"):
        CorridorEnv("circular_corridor", start="anywhere")
    for bad in ({"start_ahead": -0.1}, {"start_clearance": math.nan}):
        with pytest.raises(ValueError, match="start_clearance and start_ahead are metres"):
            EnvConfig(**bad)


def test_rgb_array_render_and_human_without_display(monkeypatch):
    env = gym.make("torchrl_explore/ComplexWorld-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(FORWARD)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 10  # a map, not a blank canvas
    env.close()
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="needs a display"):
        CorridorEnv("straight_corridor", render_mode="human")


def test_episode_state_resumes_bit_for_bit_in_a_fresh_env():
    actions = [1, 0, 1, 1, 2, 1, 0, 0, 1, 2] * 3
    a = CorridorEnv("complex_world", start="jitter")
    a.reset(seed=5)
    for act in actions[:12]:
        a.step(act)
    state = a.get_state()
    rest = [a.step(act) for act in actions[12:]]
    a.close()
    b = CorridorEnv("complex_world", start="jitter")
    b.reset(seed=99)
    b.step(0)  # another history first
    b.restore_on_next_reset(state)
    _, info = b.reset()
    assert info["pose"] == pytest.approx(state["episode"]["trail"][-1] + [info["pose"][2]])
    again = [b.step(act) for act in actions[12:]]
    for (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) in zip(rest, again):
        assert np.array_equal(o1["depth"], o2["depth"]) and (r1, te1, tr1) == (r2, te2, tr2)
        assert np.array_equal(i1["pose"], i2["pose"]) and i1["distance"] == i2["distance"]
    assert a.np_random.random() == b.np_random.random()  # the RNG continues where it was
    b.close()


def test_progress_reward_pays_for_route_progress_only():
    env = CorridorEnv("circular_corridor", reward="progress")
    env.reset(seed=0)
    _, forward_reward, *_ = env.step(FORWARD)
    assert 0.8 < forward_reward <= 1.05  # a straight step along the route
    env.reset(seed=0)
    env.step(LEFT)
    _, turn_reward, *_ = env.step(LEFT)
    assert turn_reward < forward_reward
    env.close()
    with pytest.raises(ValueError, match="reward must be one of"):
        CorridorEnv("circular_corridor", reward="distance")


def test_bounded_progress_reward_is_the_progress_reward_clipped_at_one_step():
    """The expert's centre line pays bursts of several steps at the ring's bends under the
    progress reward; the bounded one pays the same steps, each cut to one straight step's pay."""
    rewards = {}
    for reward in ("progress", "bounded_progress"):
        env = CorridorEnv("circular_corridor", reward=reward, max_episode_steps=120)
        _, info = env.reset(seed=0)
        expert, rewards[reward] = Expert(env.world), []
        for _ in range(120):
            _, r, terminated, truncated, info = env.step(expert.act(info["pose"]))
            rewards[reward].append(r)
            assert not terminated
        env.close()
    assert max(rewards["progress"]) > 2 and max(rewards["bounded_progress"]) == pytest.approx(1.0)
    assert rewards["bounded_progress"] == pytest.approx([min(max(r, -1.0), 1.0) for r in rewards["progress"]])


def test_clearance_penalty_grows_as_the_end_wall_comes_near():
    """Driving straight at the straight corridor's end wall, a move pays +1 while the wall is
    beyond ``clearance_depth``, then less in proportion to how far inside it the robot is, down
    to 1 - ``clearance_penalty`` at 0.6 m; the crash itself is -50 as before. The floor, 0.74 m
    away in every frame's bottom row, costs nothing."""
    env = CorridorEnv("straight_corridor", clearance_penalty=0.5, clearance_depth=1.5)
    obs, info = env.reset(seed=0)
    assert info["min_depth"] < 0.75 < clearance_reading(obs["depth"])  # the floor, then the side walls
    steps, terminated = [], False
    while not terminated:
        obs, r, terminated, _, info = env.step(FORWARD)
        steps.append((r, clearance_reading(obs["depth"])))
    env.close()
    *moves, (crash, _) = steps
    assert crash == -50
    near = [(r, d) for r, d in moves if d < 1.5]
    assert len(near) >= 3 and all(r == 1.0 for r, d in moves if d >= 1.5)
    assert [r for r, _ in near] == pytest.approx([1 - 0.5 * (1.5 - d) / 0.9 for _, d in near])
    assert [r for r, _ in near] == sorted(r for r, _ in near)[::-1] and near[-1][0] < 0.7
    for bad in ({"clearance_penalty": -1.0}, {"clearance_depth": 0.5}):
        with pytest.raises(ValueError, match="clearance_depth above min_depth"):
            CorridorEnv("straight_corridor", **bad)


def test_reversal_penalty_is_taken_from_a_turn_the_other_way_only():
    """``reversal_penalty``: left after right and right after left pay that much less than the
    same moves without it; the first turn, a turn after forward and a turn the same way again
    pay as before."""
    moves = [LEFT, RIGHT, RIGHT, LEFT, FORWARD, RIGHT, FORWARD, LEFT]

    def rewards(**rules):
        env = CorridorEnv("circular_corridor", reward="progress", **rules)
        env.reset(seed=0)
        paid = [env.step(a)[1] for a in moves]
        env.close()
        return paid

    plain, penalised = rewards(), rewards(reversal_penalty=0.4)
    assert [p - q for p, q in zip(plain, penalised)] == pytest.approx([0, 0.4, 0, 0.4, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="reversal_penalty must be >= 0"):
        CorridorEnv("straight_corridor", reversal_penalty=-0.1)


def test_random_worlds_change_every_episode_and_the_expert_gets_round():
    env = CorridorEnv("random", max_episode_steps=200)
    names = set()
    for seed in range(3):
        _expert_drive(env, seed=seed, steps=200)
        names.add(env.world.description)
    env.close()
    assert len(names) == 3


def test_open_routes_cut_that_share_of_the_random_worlds():
    def worlds(**options):
        env = CorridorEnv("random", **options)
        drawn = []
        for seed in range(6):
            env.reset(seed=seed)
            drawn.append(env.world)
        env.close()
        return drawn

    rings, opened, half = worlds(), worlds(open_routes=1.0), worlds(open_routes=0.5)
    assert all(w.loop for w in rings) and not any(w.loop for w in opened)
    assert 0 < sum(not w.loop for w in half) < 6
    assert [w.walls for w in worlds()] == [w.walls for w in rings]  # seeded
    with pytest.raises(ValueError, match="open_routes is a share"):
        CorridorEnv("random", open_routes=-0.1)


def test_a_negative_route_end_margin_or_one_without_its_end_is_refused():
    """``route_end_margin`` is metres short of the route's end (NaN compares False and is refused
    too), and without ``end_at_route_end`` it would change nothing."""
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="route_end_margin is metres short"):
            CorridorEnv("straight_corridor", end_at_route_end=True, route_end_margin=bad)
    with pytest.raises(ValueError, match="set end_at_route_end=True with it"):
        CorridorEnv("straight_corridor", route_end_margin=0.3)


@pytest.mark.parametrize("share, kind", [("corner_obstacles", {"corner_obstacle": True}), ("tight_bends", {"tight": True}),
                                         ("obstacle_runs", {"obstacle_run": True})])
def test_a_share_option_draws_that_kind_of_random_world(share, kind):
    """corner_obstacles: one more obstacle past a corner; tight_bends: a tight ring; obstacle_runs:
    a slalom."""
    from torchrl_explore.worlds.generate import random_world

    env = CorridorEnv("random", **{share: 1.0})
    for seed in range(3):
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)  # what the env drew: the share's draw, then the world
        assert rng.random() < 1.0
        assert env.world.to_dict() == random_world(rng, **kind).to_dict()
    env.close()
    for bad in (1.5, -1):
        with pytest.raises(ValueError, match=f"{share} is a share"):
            CorridorEnv("random", **{share: bad})


def test_a_list_of_worlds_draws_one_per_episode():
    env = CorridorEnv(["straight_corridor", "circular_corridor"])
    seen = set()
    for seed in range(8):
        env.reset(seed=seed)
        seen.add(env.world.name)
    assert seen == {"straight_corridor", "circular_corridor"}
    env.close()
    with pytest.raises(ValueError, match="at least one world"):
        CorridorEnv([])


@pytest.mark.parametrize("path", sorted((Path(__file__).parents[1] / "data" / "worlds").glob("*.json")), ids=lambda p: p.stem)
def test_held_out_worlds_load_and_the_expert_laps_them(path):
    """The worlds of the generalisation matrix (README, Results) are valid and drivable."""
    env = CorridorEnv(str(path), max_episode_steps=400)
    info = _expert_drive(env, seed=0, steps=400)
    env.close()
    assert info["laps"] >= 1, (path.stem, info)


def test_a_frame_with_nan_pixels_still_ends_the_episode_by_the_min_depth_rule(monkeypatch):
    env = CorridorEnv("straight_corridor")
    try:
        for frame, nearest in [(np.full((120, 160), 0.3, np.float32), 0.3), (np.full((120, 160), np.nan, np.float32), None)]:
            frame[5, 7] = np.nan  # one pixel without a reading (the whole frame in the second case)
            env.reset(seed=0)
            monkeypatch.setattr(env.sim, "depth", lambda frame=frame: frame)
            _, reward, terminated, _, info = env.step(FORWARD)
            assert terminated and info["cause"] == "min_depth" and reward == -50
            if nearest is None:
                assert math.isnan(info["min_depth"])  # no reading at all: blind, so it counts as too near
            else:
                assert info["min_depth"] == pytest.approx(nearest)  # the nearest valid reading
    finally:
        env.close()
