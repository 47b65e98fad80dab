"""The batched env: TorchRL contracts, the pybullet env's rules, starts, worlds, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from conftest import box_room
from torchrl_explore.batched import CAUSES, BatchedCorridorEnv, PackError, pack_worlds
from torchrl_explore.envs import REACHED_END, CorridorEnv
from torchrl_explore.envs.corridor_env import clearance_reading
from torchrl_explore.teleop import Expert
from torchrl_explore.worlds import Obstacle, Route, World, load_world
from torchrl_explore.worlds import clearance as world_clearance


def test_specs_rollout_and_world_list(write_world):
    from torchrl.envs.utils import check_env_specs

    path = write_world(box_room(size=5.0))
    env = BatchedCorridorEnv(["complex_world", str(path), "random"], num_envs=5, start="route", random_pool=4)
    check_env_specs(env)
    rollout = env.rollout(12, break_when_any_done=False)
    assert rollout["next", "depth"].shape == (5, 12, 120, 160) and rollout["next", "depth"].dtype == torch.float32
    assert rollout["next", "info", "pose"].shape == (5, 12, 3)
    assert env.world_names[:2] == ["complex_world", "room"] and len(env.world_names) == 6
    assert set(rollout["next", "info", "cause"].unique().tolist()) <= set(range(len(CAUSES)))


def test_perception_transform_and_collector():
    from torchrl.collectors import Collector
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from torchrl_explore.transforms import make_perception_transform

    env = TransformedEnv(BatchedCorridorEnv("circular_corridor", num_envs=3, start="jitter"),
                         make_perception_transform(del_keys=True))
    check_env_specs(env)
    assert env.reset()["features"].shape == (3, 64, 15, 20)
    collector = Collector(env, None, frames_per_batch=30, total_frames=60)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2 and batches[0]["next", "features"].shape == (3, 10, 64, 15, 20)


def test_sub_envs_reset_on_their_own():
    """step_and_maybe_reset: a robot that crashes starts again; the others drive on."""
    env = BatchedCorridorEnv("straight_corridor", num_envs=2)
    td = env.reset(TensorDict({"start_pose": torch.tensor([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])}, [2]))
    forward = torch.ones(2, dtype=torch.long)
    ends = {}
    for step in range(1, 32):
        td["action"] = forward
        out, td = env.step_and_maybe_reset(td)
        for i in torch.nonzero(out["next", "done"][:, 0])[:, 0].tolist():
            ends.setdefault(i, (step, CAUSES[out["next", "info", "cause"][i]]))
    assert ends[1] == (15, "min_depth")  # 2 m further along: it meets the end wall first,
    assert ends[0] == (30, "min_depth")  # the other drives on to it undisturbed
    # the first restarted at the world's start (0, 0) after step 15 and drove 16 steps: ~2 m
    assert td["info", "pose"][1, 0].item() == pytest.approx(16 * 0.1267, abs=0.02)


def test_partial_reset_keeps_the_others():
    env = BatchedCorridorEnv("circular_corridor", num_envs=3, start="route")
    td = env.reset()
    td["action"] = torch.ones(3, dtype=torch.long)
    moved = env.step(td)["next"]
    again = moved.clone()
    again["_reset"] = torch.tensor([[False], [True], [False]])
    again = env.reset(again)
    assert torch.equal(again["info", "pose"][[0, 2]], moved["info", "pose"][[0, 2]])
    assert torch.equal(again["depth"][[0, 2]], moved["depth"][[0, 2]])
    assert not torch.equal(again["info", "pose"][1], moved["info", "pose"][1])
    assert again["info", "distance"][1] == 0 and moved["info", "distance"][0] > 0.1


def test_start_modes():
    world = load_world("complex_world")
    fixed = BatchedCorridorEnv(world, num_envs=8).reset()["info", "pose"]
    assert torch.allclose(fixed, torch.tensor(world.start_poses[0]).expand(8, 3))
    jitter = BatchedCorridorEnv(world, num_envs=64, start="jitter").reset()["info", "pose"] - torch.tensor(world.start_poses[0])
    assert (jitter[:, :2].abs() <= 0.15 + 1e-6).all() and (jitter[:, 2].abs() <= 0.25 + 1e-6).all()
    assert jitter.std(0).min() > 0.05
    route = BatchedCorridorEnv(world, num_envs=64, start="route").reset()["info", "pose"]
    assert all(world_clearance(world, tuple(p[:2])) >= 0.45 - 1e-4 for p in route.tolist())
    assert route[:, 0].max() - route[:, 0].min() > 5.0  # all along the loop


def _starts(backend: str, n: int, **config) -> list[tuple[float, float, float]]:
    """``n`` route starts of the straight corridor (an open route: its last metre faces the end wall)."""
    if backend == "batched":
        return BatchedCorridorEnv("straight_corridor", num_envs=n, seed=0, start="route", **config).reset()[
            "info", "pose"].tolist()
    env = CorridorEnv("straight_corridor", start="route", **config)
    try:
        return [tuple(env.reset(seed=s)[1]["pose"]) for s in range(n)]
    finally:
        env.close()


@pytest.mark.parametrize("backend", ["pybullet", "batched"])
def test_random_starts_facing_a_wall_are_drawn_again(backend):
    """Every route start keeps 0.45 m from the walls along 0.6 m of its heading: no episode begins
    facing the end wall nearer than the robot can turn away from it. With ``start_ahead=0`` (only
    the start point counts) some do, so the rule is what keeps them off."""
    world = load_world("straight_corridor")

    def facing(starts):
        return sum(min(world_clearance(world, (x + d * math.cos(yaw), y + d * math.sin(yaw)))
                       for d in np.linspace(0, 0.6, 7)) < 0.45 - 1e-4 for x, y, yaw in starts)

    assert facing(_starts(backend, 96)) == 0
    assert facing(_starts(backend, 96, start_ahead=0.0)) >= 3


def test_seeded_and_deterministic():
    def run(seed):
        env = BatchedCorridorEnv(["complex_world", "random"], num_envs=4, start="route", random_pool=6, seed=seed)
        env.set_seed(seed)
        td = env.reset()
        actions = torch.tensor([[1, 0, 2, 1], [0, 0, 1, 2], [1, 1, 1, 1]] * 4)
        frames = []
        for a in actions:
            td["action"] = a
            out, td = env.step_and_maybe_reset(td)
            frames.append(out["next"])
        return torch.stack(frames)

    a, b = run(3), run(3)
    assert torch.equal(a["depth"], b["depth"]) and torch.equal(a["info", "pose"], b["info", "pose"])
    assert not torch.equal(a["info", "pose"], run(4)["info", "pose"])


def test_running_episodes_resume_bit_for_bit_in_a_fresh_env():
    """``get_state`` mid-run, ``restore_on_next_reset`` on a new env (as a resumed run's collector
    builds it): its first reset gives the saved frames, and every step after, resets included
    (the generator, the crash flags), is the first env's."""
    def make():
        return BatchedCorridorEnv(["complex_world", "random"], num_envs=4, start="route", random_pool=6,
                                  seed=3, hard_worlds=0.5, no_progress_steps=6)

    actions = torch.tensor([[1, 0, 2, 1], [0, 0, 1, 2], [1, 1, 1, 1]] * 6)
    a = make()
    td = a.reset()
    for action in actions[:7]:
        td["action"] = action
        _, td = a.step_and_maybe_reset(td)
    a.crashed[:] = False
    a.crashed[-1] = True  # what hard_worlds draws from: the flags go on too
    state = a.get_state()
    b = make()
    b.set_seed(99)  # another generator, as a new run's
    b.restore_on_next_reset(state)
    td_b = b.reset()
    assert torch.equal(td_b["depth"], td["depth"]) and torch.equal(td_b["info", "pose"], td["info", "pose"])
    ended = 0
    for action in actions[7:]:
        td["action"], td_b["action"] = action, action
        out_a, td = a.step_and_maybe_reset(td)
        out_b, td_b = b.step_and_maybe_reset(td_b)
        assert torch.equal(out_a["next", "depth"], out_b["next", "depth"])
        assert torch.equal(td["info", "pose"], td_b["info", "pose"]) and torch.equal(td["info", "world"], td_b["info", "world"])
        ended += int(out_a["next", "done"].sum())
    assert ended > 0 and torch.equal(a.crashed, b.crashed)  # new episodes were drawn alike
    with pytest.raises(ValueError, match="saved episodes are of 4 robots in 7 worlds; this env has 2 in 7"):
        BatchedCorridorEnv(["complex_world", "random"], num_envs=2, random_pool=6).restore_on_next_reset(state)
    with pytest.raises(ValueError, match="saved episodes are of an env on cuda; this env is on cpu"):
        make().restore_on_next_reset({**state, "device": "cuda"})


def test_random_worlds_come_from_the_generator_pool():
    env = BatchedCorridorEnv("random", num_envs=16, random_pool=5, start="route")
    worlds = set()
    for _ in range(4):
        worlds |= set(env.reset()["info", "world"].tolist())
    assert len(worlds) >= 4 and max(worlds) < 5
    assert all(name.startswith("random-") for name in env.world_names)


def test_hard_worlds_replays_the_pool_worlds_whose_last_episode_crashed():
    """hard_worlds=1 starts every pool episode in a world flagged as crashed (every world is, until
    an episode has run there); an episode that survives clears its world's flag, a crash sets it."""
    env = BatchedCorridorEnv("random", num_envs=16, random_pool=5, start="route", hard_worlds=1.0,
                             max_episode_steps=2)
    assert env.crashed.all()
    env.crashed[:] = False
    env.crashed[3] = True
    td = env.reset()
    assert set(td["info", "world"].tolist()) == {3}
    for _ in range(2):  # forward to the time limit: every episode survives
        td["action"] = torch.ones(16, dtype=torch.long)
        td = env.step(td)["next"]
    assert td["truncated"].all() and not td["terminated"].any()
    assert not env.crashed.any()
    assert len(set(env.reset()["info", "world"].tolist())) >= 3  # no world flagged: the uniform draw

    crashing = BatchedCorridorEnv("random", num_envs=4, random_pool=5, start="route", hard_worlds=0.5,
                                  no_progress_steps=1)
    crashing.crashed[:] = False
    td = crashing.reset()
    td["action"] = torch.zeros(4, dtype=torch.long)  # one turn step gains no 0.25 m of new ground
    out = crashing.step(td)["next"]
    assert out["terminated"].all()
    assert set(torch.nonzero(crashing.crashed)[:, 0].tolist()) == set(td["info", "world"].tolist())


def test_hard_worlds_must_be_a_share_and_goes_with_the_batched_backend():
    from torchrl_explore.control.collection import Scale
    from torchrl_explore.control.train_env import TrainEnv

    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="hard_worlds is a share of episodes, from 0 to 1"):
            BatchedCorridorEnv("random", random_pool=2, hard_worlds=bad)
        with pytest.raises(ValueError, match="--hard-worlds is a share of episodes, from 0 to 1"):
            Scale(backend="batched", envs=2, hard_worlds=bad)
    with pytest.raises(ValueError, match="--hard-worlds go with --backend batched"):
        Scale(hard_worlds=0.5)
    made = TrainEnv("random", None, {}, backend="batched", envs=2, random_pool=2, hard_worlds=0.5).simulator()
    assert made.hard_worlds == 0.5


def test_the_random_pool_is_the_seeds_own_and_never_a_generate_seeds_world():
    """``worlds generate --seed k`` stays unseen: no pool (any seed) holds its world."""
    import numpy as np

    from torchrl_explore.control.train_env import TrainEnv
    from torchrl_explore.worlds.generate import random_world

    def pool(seed):
        return [w.to_dict()["walls"] for w in BatchedCorridorEnv("random", random_pool=3, seed=seed).worlds]

    generated = [random_world(np.random.default_rng(k)).to_dict()["walls"] for k in range(3)]
    assert pool(0) == pool(0) and pool(0) != pool(1)
    assert not any(walls in generated for walls in pool(0) + pool(1) + pool(2))
    made = TrainEnv("random", None, {}, backend="batched", envs=2, seed=1, random_pool=3).simulator()
    assert [w.to_dict()["walls"] for w in made.worlds] == pool(1)  # the run's seed and pool size


def _replay_pybullet_poses(world, steps: int, seed: int, options=None, **rules):
    """The pybullet env driven by the expert (reset with ``options``), and the batched env fed
    the same poses each step."""
    ref = CorridorEnv(world, **rules)
    _, info = ref.reset(seed=seed, options=options)
    expert = Expert(ref.world)
    ours = BatchedCorridorEnv(world, num_envs=1, **rules)
    ours.reset(TensorDict({"start_pose": torch.tensor([info["pose"]], dtype=torch.float32)}, [1]))
    rows = []
    try:
        for step in range(steps):
            action = expert.act(info["pose"]) if step % 7 else 0  # the expert, with a left turn now and then
            _, reward, terminated, truncated, info = ref.step(action)
            pose = torch.tensor([info["pose"]], dtype=torch.float32)
            out = ours._advance(pose, torch.tensor([action]))
            rows.append((reward, terminated, truncated, info, out))
            if terminated or truncated:
                break
    finally:
        ref.close()
    return rows


@pytest.mark.parametrize("rules", [
    {"reward": "paper", "max_episode_steps": 60},
    {"reward": "progress", "start": "route", "no_progress_steps": 12, "max_episode_steps": 200,
     "end_at_route_end": True},  # a loop has no end: the option changes nothing there
    {"reward": "bounded_progress", "start": "route", "max_episode_steps": 120},
    {"reward": "progress", "clearance_penalty": 0.5, "clearance_depth": 1.5, "max_episode_steps": 120},
    {"reward": "progress", "reversal_penalty": 0.4, "max_episode_steps": 120},
])
def test_rules_are_the_pybullet_envs(rules):
    """Given the pybullet robot's poses, the batched env's rewards, ends and info are the pybullet env's."""
    rows = _replay_pybullet_poses("circular_corridor", 200, seed=2, **rules)
    assert len(rows) > 30
    for reward, terminated, truncated, info, out in rows:
        assert out["reward"].item() == pytest.approx(reward, abs=2e-3)
        assert out["terminated"].item() == terminated and out["truncated"].item() == truncated
        cause = CAUSES[out["info", "cause"].item()]
        assert cause == (info["cause"] or "")
        for key in ("progress", "distance", "route_s"):
            assert out["info", key].item() == pytest.approx(info[key], abs=2e-3), key
        assert out["info", "laps"].item() == info["laps"]
        assert out["info", "min_depth"].item() == pytest.approx(info["min_depth"], abs=0.01)
    if rules.get("clearance_penalty"):  # the expert's corners come near the walls: the penalty is taken
        near = [clearance_reading(out["depth"][0].numpy()) for *_, out in rows]
        assert sum(d < rules["clearance_depth"] for d in near) >= 5
    if rules.get("reversal_penalty"):  # the expert's right after each injected left: the penalty is taken
        plain = _replay_pybullet_poses("circular_corridor", 200, seed=2, reward="progress", max_episode_steps=120)
        taken = [p[0] - r[0] for p, r in zip(plain, rows)]
        assert sum(t == pytest.approx(0.4) for t in taken) >= 3
        assert all(t == pytest.approx(0.4) or t == pytest.approx(0.0) for t in taken)


@pytest.mark.parametrize("reward, margin", [("paper", None), ("progress", None), ("progress", 0.2)])
def test_an_open_route_driven_to_its_end_ends_there_without_the_crash_reward(reward, margin):
    """``end_at_route_end``: both backends end the straight corridor's episode where 90% of its
    route is driven, or with ``route_end_margin`` 0.2 m short of its end (a step further: 90% of
    its 3.8 m is 0.38 m short), with the step's own reward; without it, at the end wall with -50."""
    rows = _replay_pybullet_poses("straight_corridor", 100, seed=0, reward=reward, end_at_route_end=True,
                                  route_end_margin=margin)
    *driving, (last_reward, terminated, _, info, out) = rows
    assert not any(row[1] or row[2] or row[4]["done"].item() for row in driving) and len(driving) > 20
    assert terminated and info["cause"] == "reached_end" and CAUSES[out["info", "cause"].item()] == "reached_end"
    assert out["terminated"].item() and 0 < last_reward == pytest.approx(out["reward"].item(), abs=2e-3)
    length = Route.of(load_world("straight_corridor")).length
    line = REACHED_END * length if margin is None else length - margin
    assert line > REACHED_END * length or margin is None
    assert line <= info["progress"] < line + 0.2
    *_, (crash_reward, _, _, crash_info, crash_out) = _replay_pybullet_poses("straight_corridor", 100, seed=0, reward=reward)
    assert crash_info["cause"] == "min_depth" and crash_reward == crash_out["reward"].item() == -50
    assert crash_info["progress"] > info["progress"]


def test_an_open_route_started_part_way_along_reaches_its_end():
    """From a route start half-way along, the end is where the robot stands past 90% of the route,
    not after 90% of the route's length more: both backends end there, and the episode counts as
    having reached the end."""
    from torchrl_explore.control.evaluation import route_fraction

    half = {"route_fraction": 0.5, "yaw_offset": 0.0}
    *_, (_, terminated, _, info, out) = _replay_pybullet_poses("straight_corridor", 100, seed=0, options=half,
                                                               end_at_route_end=True)
    assert terminated and info["cause"] == "reached_end" and CAUSES[out["info", "cause"].item()] == "reached_end"
    length = Route.of(load_world("straight_corridor")).length
    assert info["progress"] < 0.5 * length  # driven: what was left, not 90% of the route
    assert route_fraction(False, info["progress"], info["route_s"], length) >= REACHED_END
    assert route_fraction(True, info["progress"], info["route_s"], length) < REACHED_END  # a loop counts laps


def _ends(world, pose, actions) -> tuple[tuple, tuple]:
    """(step, cause) where each backend's episode ends on the same commands from the same pose."""
    ref = CorridorEnv(world, max_episode_steps=2000)
    ref.reset(options={"pose": pose})
    ours = BatchedCorridorEnv(world, num_envs=1, max_episode_steps=2000)
    ours.reset(TensorDict({"start_pose": torch.tensor([pose], dtype=torch.float32)}, [1]))
    found = [None, None]
    try:
        for step, action in enumerate(actions, 1):
            if found[0] is None:
                _, _, terminated, truncated, info = ref.step(action)
                if terminated or truncated:
                    found[0] = (step, info["cause"])
            if found[1] is None:
                out = ours.step(TensorDict({"action": torch.tensor([action])}, [1]))["next"]
                if out["done"].item():
                    found[1] = (step, CAUSES[out["info", "cause"].item()])
            if None not in found:
                break
    finally:
        ref.close()
    return tuple(found)


def test_scripted_trajectories_end_alike():
    """The same commands: the same cause at the same step on both backends."""
    world = load_world("circular_corridor")
    ref = CorridorEnv(world)
    _, info = ref.reset(seed=0)
    expert, lap = Expert(world), []
    for _ in range(120):  # most of a lap by the expert, then straight on into the wall
        lap.append(expert.act(info["pose"]))
        _, _, _, _, info = ref.step(lap[-1])
    ref.close()
    cases = [
        ("straight_corridor", (0.0, 0.0, 0.0), [1] * 40, (30, "min_depth")),
        ("circular_corridor", world.start_poses[0], lap + [1] * 60, (139, "min_depth")),
        ("straight_corridor", (1.0, -0.9 + 0.176 + 0.01, 0.0), [2, 2], (1, "wall_contact")),  # 1 cm from a wall, turning in
        ("complex_world", (2.2, -0.3 + 0.176 + 0.01, 0.0), [2, 2], (1, "obstacle_contact")),  # beside a box
    ]
    for name, pose, actions, expected in cases:
        pybullet, batched = _ends(name, pose, actions)
        print(name, "pybullet", pybullet, "batched", batched)
        assert pybullet == batched == expected


def test_bad_input_gets_one_clear_error():
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1, got 0"):
        BatchedCorridorEnv(num_envs=0)
    with pytest.raises(ValueError, match="num_envs"):
        BatchedCorridorEnv(num_envs=2.5)
    with pytest.raises(ValueError, match="'tpu'"):
        BatchedCorridorEnv(device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="'cuda' is not available"):
            BatchedCorridorEnv(device="cuda")
    else:
        with pytest.raises(ValueError, match="'cuda:99' is not available"):
            BatchedCorridorEnv(device="cuda:99")
    world = load_world("complex_world")
    cone = World("coned", world.walls, world.start_poses, world.route, True,
                 (Obstacle("cone", (1.0, 1.0), 0.5, radius=0.2),), source="coned.json")
    with pytest.raises(PackError, match=r"coned.json: key 'obstacles\[0\].type': 'cone' is not 'box' or 'cylinder'"):
        BatchedCorridorEnv(cone)
    nan_wall = World("nan", (world.walls[0].__class__((0.0, math.nan), (1.0, 0.0)),), world.start_poses, world.route,
                     source="nan.json")
    with pytest.raises(PackError, match=r"nan.json: key 'walls\[0\]': value nan is not a finite number"):
        pack_worlds([nan_wall])
    env = BatchedCorridorEnv(num_envs=2)
    td = env.reset()
    td["action"] = torch.tensor([1, 3])
    with pytest.raises(ValueError, match=r"actions must be 0 \(left\), 1 \(forward\) or 2 \(right\), got \[1, 3\]"):
        env.step(td)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_env_steps_on_the_gpu():
    env = BatchedCorridorEnv(["complex_world", "random"], num_envs=64, device="cuda", start="route")
    rollout = env.rollout(20, break_when_any_done=False)
    assert rollout["next", "depth"].device.type == "cuda"
    cpu = BatchedCorridorEnv("complex_world", num_envs=4, start="route")
    gpu = BatchedCorridorEnv("complex_world", num_envs=4, start="route", device="cuda")
    pose = cpu.reset()["info", "pose"]
    a = cpu.reset(TensorDict({"start_pose": pose}, [4]))
    b = gpu.reset(TensorDict({"start_pose": pose.cuda()}, [4], device="cuda"))
    assert np.allclose(a["depth"].numpy(), b["depth"].cpu().numpy(), atol=1e-4)


def test_perception_maps_each_frame_once_on_partial_resets():
    """A robot's restart runs the CNN on its frame only; every step's maps are the CNN's of its frames."""
    from torchrl.envs import TransformedEnv

    from torchrl_explore.transforms import make_perception_transform

    perception = make_perception_transform()
    net = perception[-1].model
    seen = []
    original = net.features
    net.features = lambda x: (seen.append(x.shape[0]), original(x))[1]
    env = TransformedEnv(BatchedCorridorEnv("straight_corridor", num_envs=3), perception)
    td = env.reset()
    expected = [3]
    for step in range(40):  # the third robot turns left once, so it meets the side wall first
        td["action"] = torch.tensor([1, 1, 0 if step == 0 else 1])
        out, td = env.step_and_maybe_reset(td)
        expected.append(3)
        restarted = int(out["next", "done"].sum())
        if restarted:
            expected.append(restarted)
        assert torch.allclose(out["next", "features"], original(out["next", "depth"]), atol=1e-5)
        assert torch.allclose(td["features"], original(td["depth"]), atol=1e-5)  # the restarted ones' too
    assert 0 < min(expected) < 3  # a partial reset happened
    assert seen == expected


def test_greedy_episodes_on_the_batched_backend(capsys):
    """``evaluate``'s episodes, all at once: a shipped policy drives, each episode is scored alone;
    a progress bar over the steps on request, none by default."""
    from torchrl_explore.batched.evaluation import greedy_outputs, run_batched_episodes
    from torchrl_explore.control.evaluation import GreedyPolicy
    from torchrl_explore.control.run_folder import load_policy
    from torchrl_explore.control.shipped import policy_path

    perception, actor, _ = load_policy(policy_path("circular_corridor"))
    policy = GreedyPolicy(perception, actor)
    frames = BatchedCorridorEnv("circular_corridor", num_envs=4, start="route").reset()["depth"]
    assert greedy_outputs(policy, frames)["action"].tolist() == [policy(f.numpy()) for f in frames]  # one by one alike
    capsys.readouterr()
    episodes = run_batched_episodes(policy, "circular_corridor", episodes=3, max_steps=60, seed=1, progress=True)
    assert "evaluate circular_corridor" in capsys.readouterr().err
    quiet = run_batched_episodes(policy, "circular_corridor", episodes=3, max_steps=60, seed=1)
    assert "evaluate" not in capsys.readouterr().err
    assert [e.summary() for e in quiet] == [e.summary() for e in episodes]  # the bar changes nothing
    assert len(episodes) == 3
    for e in episodes:
        assert e.cause in CAUSES[1:] and 1 <= e.steps <= 60 and len(e.trajectory) == e.steps + 1
        assert e.score == (e.steps if e.cause == "time_limit" else e.steps - 1 - 50)  # the paper's reward
        assert e.loop and e.route_fraction == pytest.approx(e.progress / 16.4, rel=0.05)
    assert any(e.cause == "time_limit" for e in episodes)  # the shipped policy drives 60 steps at least once


def test_bench_batched_smoke():
    """bench_batched.py runs and reports both backends and their ratio (tiny sizes)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_batched.py"
    done = subprocess.run([sys.executable, str(bench), "--worlds", "straight_corridor", "--sizes", "1", "64",
                           "--threads", "1", "--budget", "64", "--pybullet-steps", "4", "--rounds", "1",
                           "--skip", "world_size", "memory", "open3d"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    row = json.loads(done.stdout)["worlds"]["straight_corridor"]["1"]
    assert row["pybullet"]["env_steps_per_s"] > 0 and row["batched"]["64"]["render_fps"] > 0
    assert row["ratio_at_64"]["env"] > 1 and "thread(s)" in done.stderr.splitlines()[-1]


def test_expert_labels_are_the_numpy_experts():
    """``expert=True``: every frame's ("info", "expert") is the teleop expert's command for the
    pose, narrow gaps (the finer dead band) included."""
    from torchrl_explore.batched import progress
    from torchrl_explore.batched.expert import _in_gap, expert_actions
    from torchrl_explore.teleop import ExpertConfig

    # a pool where 5 of 24 worlds have gaps under 1.05 m
    env = BatchedCorridorEnv(["circular_corridor", "straight_corridor", "random", "random"], num_envs=128,
                             start="route", jitter_yaw=0.6, random_pool=24, expert=True, seed=0)
    assert "expert" not in BatchedCorridorEnv("straight_corridor").observation_spec["info"].keys()
    td = env.reset()
    td = env.rand_step(td)["next"]
    pose, world = td["info", "pose"], td["info", "world"]
    numpy_experts = [Expert(w) for w in env.worlds]
    want = [numpy_experts[w].act(p.double().numpy()) for p, w in zip(pose, world.tolist())]
    assert td["info", "expert"].tolist() == want
    s = td["info", "route_s"]
    assert torch.equal(s, progress.project(env.packed, world, pose[:, :2]))  # what the env hands expert_actions
    assert torch.equal(expert_actions(env.packed, world, pose, s), td["info", "expert"])
    gaps = _in_gap(env.packed, world, s, ExpertConfig())
    assert gaps.tolist() == [numpy_experts[w]._in_gap(p.double().numpy()) for p, w in zip(pose, world.tolist())]
    assert 0 < int(gaps.sum()) < len(gaps) and len(set(want)) == 3  # both dead bands, all three commands


def test_wide_corner_labels_are_the_numpy_experts():
    """``ExpertConfig(wide_corners=...)``: the batched labels follow the numpy expert's outer-side
    rule too, and it changes the command before bends (the robots stand where the rule acts)."""
    from torchrl_explore.batched.expert import expert_actions
    from torchrl_explore.teleop import ExpertConfig

    wide = ExpertConfig(wide_corners=1.0)
    env = BatchedCorridorEnv(["circular_corridor", "random", "random"], num_envs=256, start="route",
                             jitter_yaw=0.6, random_pool=24, expert=wide, seed=1)
    td = env.rand_step(env.reset())["next"]
    pose, world, s = td["info", "pose"], td["info", "world"], td["info", "route_s"]
    numpy_wide = [Expert(w, wide) for w in env.worlds]
    assert td["info", "expert"].tolist() == [numpy_wide[w].act(p.double().numpy()) for p, w in zip(pose, world.tolist())]
    centre = expert_actions(env.packed, world, pose, s)
    changed = int((centre != td["info", "expert"]).sum())
    assert 5 < changed < len(pose) // 4  # some robots are before a bend; most are not


def test_wide_corner_expert_drives_bends_on_their_outer_side():
    """Driven by its own labels, the wide-corner expert stands further out before a bend than the
    centre line's, and crashes no more."""
    from torchrl_explore.batched import progress
    from torchrl_explore.teleop import ExpertConfig

    def drive(rule):
        env = BatchedCorridorEnv("random", num_envs=32, start="route", jitter_yaw=0.3, random_pool=16, seed=2,
                                 expert=rule)
        td, outside, crashes = env.reset(), [], 0
        for _ in range(150):
            i, s, p = td["info", "world"], td["info", "route_s"], td["info", "pose"]
            here, ahead = progress.point_at(env.packed, i, s), progress.point_at(env.packed, i, s + 0.8)
            turn = torch.remainder(ahead[:, 2] - here[:, 2] + math.pi, 2 * math.pi) - math.pi
            left = torch.cos(here[:, 2]) * (p[:, 1] - here[:, 1]) - torch.sin(here[:, 2]) * (p[:, 0] - here[:, 0])
            bend = turn.abs() > 0.8
            outside += (-torch.sign(turn[bend]) * left[bend]).tolist()  # + = towards the bend's outer side
            td["action"] = td["info", "expert"]
            out, td = env.step_and_maybe_reset(td)
            crashes += sum(CAUSES[c] in ("min_depth", "wall_contact", "obstacle_contact")
                           for c in out["next", "info", "cause"][out["next", "done"].reshape(-1)].tolist())
        return sum(outside) / len(outside), crashes

    centre_side, centre_crashes = drive(ExpertConfig())
    wide_side, wide_crashes = drive(ExpertConfig(wide_corners=1.0))
    assert wide_side > centre_side + 0.1
    assert wide_crashes <= centre_crashes + 1


def test_expert_config_refuses_a_wide_corner_share_outside_0_1():
    from torchrl_explore.control import preset
    from torchrl_explore.teleop import ExpertConfig

    with pytest.raises(ValueError, match="wide_corners is a share"):
        ExpertConfig(wide_corners=1.5)
    with pytest.raises(ValueError, match="needs expert_margin > 0"):
        preset("explorer", expert_margin=0.0, expert_wide_corners=0.5)
